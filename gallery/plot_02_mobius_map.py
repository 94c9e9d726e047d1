"""
# The Möbius-map figure (Fig. `fig_mobius_mapping`)

How the three regions of the z-plane of Example 1 — inside C, between C and C′, outside
C′ — map under the small root α_s (inside/outside kept) and the large root α_ℓ (reversed),
with a polar grid and its images, the poles −1/α (sent to ∞) and f(∞) = 1.

Checked in `tests/test_geometry.py::test_circles_map_to_concentric_circles` (both circles map
to circles centred at 0, for random geometries and both roots) and
`tests/test_geometry.py::test_permitted_region_maps_to_permitted_side`.
"""

import math

import matplotlib.pyplot as plt
import numpy as np

from mobius_formation import Geometry
from mobius_formation.plotting import fig_mobius_mapping

geom = Geometry.from_circles((0.0, 0.0), 1.0, (0.5, 0.0), math.sqrt(2.5))
fig = plt.figure(fig_mobius_mapping(geom, npix=300))

# the images of C and C' are concentric circles: |f(z)| is constant on each
t = np.linspace(0, 2 * np.pi, 7)
print("|f_s| on C :", np.round(np.abs(geom.f(np.exp(1j * t))), 12))
print("|f_s| on C':", np.round(np.abs(geom.f(0.5 + math.sqrt(2.5) * np.exp(1j * t))), 12))
print(f"pole -1/alpha_s = {geom.pole.real:.3f} (outside C', so the permitted disc stays bounded)")
