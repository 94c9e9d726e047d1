"""The compiled (numba) side of the engines.

:mod:`.params` names the parameter vector, :mod:`.slots` the integrator-state slots,
:mod:`.model` holds the only compiled copy of each formula of the paper (checked against the
numpy reference :mod:`mobius_formation.control`, :mod:`mobius_formation.dynamics`,
:mod:`mobius_formation.chart` in ``tests/test_engine_model.py``), :mod:`.linalg` the small
dense, 4x4-block and banded LU factorisations.
"""
