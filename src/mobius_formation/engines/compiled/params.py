"""Moved to :mod:`mobius_formation.compiled.params`; re-exported here for the kernel modules
that still import it from ``engines.compiled`` (remove once they import it from there)."""

from ...compiled.params import *  # noqa: F403
from ...compiled.params import (  # noqa: F401
    P_ALPHA,
    P_CENTER_X,
    P_CENTER_Y,
    P_CONCENTRIC,
    P_DELTA_S,
    P_DELTA_T,
    P_ORBIT_RADIUS,
    P_PHI0,
    P_PLANE,
    P_SIGMA,
)
