"""The compiled (numba) twin of the closed-loop model: :mod:`.model` holds the only compiled
copy of each formula of the paper, per agent and scalar, and :mod:`.params` the named layout
of the parameter vector that carries a scenario into compiled code.

They sit beside their readable numpy reference (:mod:`mobius_formation.model.control`,
:mod:`mobius_formation.model.dynamics`, :mod:`mobius_formation.model.chart`,
:mod:`mobius_formation.model.lyapunov`), which ``tests/test_engine_model.py`` ties them to over
random states, and serve both the integration engines (:mod:`mobius_formation.sim.engines`) and
the real-time controller (:mod:`mobius_formation.sim.realtime`).
"""
