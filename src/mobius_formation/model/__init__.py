"""The paper's model: geometry and the Mobius map, interaction graphs, the two planes,
the control laws, the closed-loop dynamics, the barrier chart, the Lyapunov functions and the
problem they make; ``compiled/`` is its compiled twin (the same formulas in numba, tied to this
numpy reference by tests).  Pure functions and value types.  May import: numpy, scipy, numba
and nothing else of this package.
"""
