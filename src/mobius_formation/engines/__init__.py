"""Integrators.  ``radau``: barrier-safe scipy Radau IIA with the analytic Jacobian (the
reference)."""

from .radau import BarrierRadau

__all__ = ["BarrierRadau"]
