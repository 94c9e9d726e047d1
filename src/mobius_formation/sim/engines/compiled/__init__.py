"""The compiled (numba) parts of the engines that are not the model: :mod:`.slots` the
integrator-state slots and the drivers' argument groups, :mod:`.linalg` the small dense,
4x4-block and banded LU factorisations.  The compiled model itself (formulas and parameter
layout) is :mod:`mobius_formation.model.compiled`.
"""
