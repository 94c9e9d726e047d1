"""
# Example 1: the geometry (α_s, α_ℓ, δ_T)

The orbit C: |z| = 1 and the geofence C': |z − 1/2| = √(5/2) of Example 1 (Section II).
The roots of `mobius_roots`, the images of both circles under f_s and f_ℓ, and the barrier
width δ_T (`delta_transformed`, printed in Section VII as 0.1325).

The same numbers are asserted in `tests/test_geometry.py::test_example_1_closed_form`
(λ = 1/2, μ = √(5/2), α_s = 1/2, α_ℓ = 2, f_s(C): |w| = 1/2, f_s(C'): |w| = √(2/5),
δ_T = √(2/5) − 1/2, σ = 1/2; with the large root |w| = 2, √(5/2) and σ = −2).
"""

import math

from mobius_formation import Geometry

small = Geometry.from_circles((0.0, 0.0), 1.0, (0.5, 0.0), math.sqrt(2.5), root="small")
large = Geometry.from_circles((0.0, 0.0), 1.0, (0.5, 0.0), math.sqrt(2.5), root="large")

print(f"lambda = {small.lam:.6f}, mu = {small.mu:.6f}")
print(f"alpha_s = {small.alpha_small:.6f}, alpha_l = {small.alpha_large:.6f}")
print(f"product alpha_s * alpha_l = {small.alpha_small * small.alpha_large:.6f}")
print(f"f_s(C):  |w| = {small.image_orbit_radius:.6f}   (paper: 1/2)")
print(f"f_s(C'): |w| = {small.image_fence_radius:.6f}   (paper: sqrt(2/5) = {math.sqrt(0.4):.6f})")
print(f"f_l(C):  |w| = {large.image_orbit_radius:.6f}   (paper: 2)")
print(f"f_l(C'): |w| = {large.image_fence_radius:.6f}   (paper: sqrt(5/2) = {math.sqrt(2.5):.6f})")
print(f"delta_T (small root) = {small.delta_T:.6f}  -> printed 0.1325: {small.delta_T:.4f}")
print(
    f"sigma: small root {small.sigma:+.3f} (sense kept), large root {large.sigma:+.3f} (reversed)"
)
