import os
import sys

import matplotlib
import numpy as np
import pytest
from hypothesis import HealthCheck, settings

matplotlib.use("Agg")
# The `geometry` fixture is an immutable value, safe to share across generated inputs.
settings.register_profile(
    "project", suppress_health_check=[HealthCheck.function_scoped_fixture], deadline=None
)
settings.load_profile("project")
sys.path.insert(0, os.path.dirname(__file__))
# The suite asserts which engine auto runs: a cold numba cache must compile, not fall back to
# the reference engines (tests/test_warmup.py tests that fallback explicitly).
os.environ.setdefault("MOBIUS_FORMATION_COLD_START", "compile")

from mobius_formation.model.control import ControlLaw, Gains  # noqa: E402
from mobius_formation.model.geometry import Geometry  # noqa: E402
from mobius_formation.model.graphs import complete, ring  # noqa: E402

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


def make_law(
    geom: Geometry,
    K: float = -0.04,
    n: int = 5,
    graph=None,
    kappa1=0.004,
    kappa2=10.0,
    s_d=0.06,
    delta_S=0.06,
) -> ControlLaw:
    g = graph if graph is not None else ring(n)
    return ControlLaw(geom, Gains(s_d, delta_S, kappa1, kappa2, K), g)


__all__ = [
    "GEOMETRIES",
    "make_law",
    "complete",
    "ring",
    "near_barrier_swarm",
    "near_barrier_problem",
]


def near_barrier_swarm(n=40, ef=0.99):
    """Ring of ``n`` agents (paper-sync gains and geometry) near the synchronised formation,
    except the last one, which starts at ``|E| = ef delta_T`` and later closes in on its
    barrier (to 10^-12.7 by t = 40 s).  Transformed-plane state."""
    from mobius_formation import load_scenario

    base = load_scenario("paper-sync")
    geom, gains = base.geometry, base.gains
    rng = np.random.default_rng(0)
    gam = 0.01 * rng.standard_normal(n)
    E = 1e-3 * geom.delta_T * np.exp(1j * rng.uniform(0, 2 * np.pi, n))
    gam[-1] = 3.0
    E[-1] = ef * geom.delta_T * np.exp(3.5j)
    rho = E - 1j * geom.sigma * np.exp(1j * gam)
    y0 = np.column_stack([rho.real, rho.imag, np.full(n, gains.s_d), gam]).ravel()
    return ControlLaw(geom, gains, ring(n)), y0


def near_barrier_problem(t_final=60.0, samples=61):
    """:func:`near_barrier_swarm` as a physical-frame
    :class:`~mobius_formation.model.problem.Problem`."""
    from mobius_formation import load_scenario
    from mobius_formation.model.planes import normalised_to_physical_state, to_original
    from mobius_formation.model.problem import InitialState

    law, y0 = near_barrier_swarm()
    Y = y0.reshape(-1, 4)
    r, v, th = to_original(law.geometry, Y[:, 0] + 1j * Y[:, 1], Y[:, 2], Y[:, 3])
    x, y, v, th = normalised_to_physical_state(law.geometry, r, v, th)
    return load_scenario("paper-sync").replace(
        graph=law.graph, initial=InitialState(x, y, v, th), t_final=t_final, samples=samples
    )
