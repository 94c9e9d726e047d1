import os
import sys

import matplotlib
import numpy as np
import pytest
from hypothesis import HealthCheck, settings

matplotlib.use("Agg")
# The `geometry` fixture is an immutable value, safe to share across generated inputs.
settings.register_profile("project", suppress_health_check=[HealthCheck.function_scoped_fixture],
                          deadline=None)
settings.load_profile("project")
sys.path.insert(0, os.path.dirname(__file__))

from mobius_formation.control import ControlLaw, Gains  # noqa: E402
from mobius_formation.geometry import Geometry  # noqa: E402
from mobius_formation.graphs import complete, ring  # noqa: E402

#: Geometries covering every case the package supports: (orbit centre, r_d, fence centre, R,
#: root, direction).
GEOMETRIES = {
    "paper": ((0.0, 0.0), 1.0, (0.5, 0.0), float(np.sqrt(2.5)), "small", "ccw"),
    "paper-large": ((0.0, 0.0), 1.0, (0.5, 0.0), float(np.sqrt(2.5)), "large", "ccw"),
    "paper-cw": ((0.0, 0.0), 1.0, (0.5, 0.0), float(np.sqrt(2.5)), "small", "cw"),
    "shifted-rotated": ((2.0, -1.0), 1.5, (1.4, -1.8), 2.6, "small", "ccw"),
    "lambda-negative": ((0.0, 0.0), 1.0, (-0.4, 0.0), 1.7, "small", "ccw"),
    "keep-out": ((0.0, 0.0), 1.0, (0.2, 0.1), 0.45, "small", "ccw"),
    "keep-out-large-cw": ((1.0, 1.0), 2.0, (1.3, 1.0), 0.9, "large", "cw"),
    "concentric": ((0.0, 0.0), 1.0, (0.0, 0.0), 1.4, "small", "ccw"),
}


@pytest.fixture(params=sorted(GEOMETRIES))
def geometry(request) -> Geometry:
    return Geometry.from_circles(*GEOMETRIES[request.param])


def make_law(geom: Geometry, K: float = -0.04, n: int = 5, graph=None, kappa1=0.004,
             kappa2=10.0, s_d=0.06, delta_S=0.06) -> ControlLaw:
    g = graph if graph is not None else ring(n)
    return ControlLaw(geom, Gains(s_d, delta_S, kappa1, kappa2, K), g)


__all__ = ["GEOMETRIES", "make_law", "complete", "ring"]
