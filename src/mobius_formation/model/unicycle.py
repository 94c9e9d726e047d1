"""The unicycle between two commands: the exact arc at constant forward speed and turn rate
(what a velocity-controlled robot does over one control period), used by the sampled-data
loop and the simulated robots."""

from __future__ import annotations

import numpy as np

__all__ = ["arc_step"]


def arc_step(x, y, yaw, v, w, h):
    """Exact unicycle motion over ``h`` [s] at constant ``v`` [m/s], ``w`` [rad/s]."""
    x, y, yaw, v, w = (np.asarray(a, dtype=float) for a in (x, y, yaw, v, w))
    dth = w * h
    small = np.abs(dth) < 1e-9
    # sinc-like factors, stable for w -> 0
    with np.errstate(divide="ignore", invalid="ignore"):
        a = np.where(small, h * (1 - dth**2 / 6), np.sin(dth) / np.where(small, 1.0, w))
        b = np.where(small, h * dth / 2, (1 - np.cos(dth)) / np.where(small, 1.0, w))
    c, s = np.cos(yaw), np.sin(yaw)
    return x + v * (a * c - b * s), y + v * (a * s + b * c), yaw + dth
