"""The near-concentric trap: centre offsets from 1e-14 to 1e-6 of the orbit radius.

Above ``CONCENTRIC_TOL`` (1e-12) the small root ``alpha ~ lambda/(mu^2 - 1)`` replaces the
identity map and the transformed-plane gains then mean speeds ``~1/alpha`` times larger:
``s_d = 0.06`` is ~6e7 m/s at an offset of 1e-9 m.  `check` must refuse those (naming
``control.s_d`` and the geometry), `run` must refuse exactly the same files, and offsets at or
below the tolerance run as concentric circles.
"""

from __future__ import annotations

import math

import pytest
from typer.testing import CliRunner

from mobius_formation import check_feasibility, load_scenario
from mobius_formation.analysis.feasibility import ORBIT_RATE_MAX, orbit_speed_range
from mobius_formation.cli.core import app
from mobius_formation.model.geometry import CONCENTRIC_TOL

runner = CliRunner()
MU = 1.4

TEMPLATE = """
name = "near-concentric"
[geometry]
orbit_center = [0.0, 0.0]
orbit_radius = 1.0
fence_center = [{offset!r}, 0.0]
fence_radius = {mu!r}
[graph]
kind = "ring"
[control]
pattern = "synchronization"
s_d = 0.06
delta_S = 0.06
kappa1 = 0.004
kappa2 = 10.0
K = -0.04
[agents]
random = {{ count = 5, seed = 1 }}
[simulation]
t_final = 2.0
samples = 5
"""

OFFSETS = [10.0**-k for k in range(14, 5, -1)]  # 1e-14 ... 1e-6


def _file(tmp_path, offset):
    f = tmp_path / f"nc-{offset:g}.toml"
    f.write_text(TEMPLATE.format(offset=offset, mu=MU))
    return f


@pytest.mark.parametrize("offset", OFFSETS)
def test_check_and_run_agree_across_the_concentric_tolerance(tmp_path, offset):
    f = _file(tmp_path, offset)
    p = load_scenario(f)
    rep = check_feasibility(p)
    # independent oracle: the small root of lambda a^2 + (lambda^2 - mu^2 + 1) a + lambda = 0
    # is lambda/(mu^2 - 1) to first order, and v = r_d s_d (1 + a)^2 / (a (1 - a^2)) at most
    if offset <= CONCENTRIC_TOL:
        assert p.geometry.concentric
        assert orbit_speed_range(p) == pytest.approx((0.06, 0.06))
        assert rep.ok, rep.violations
    else:
        a = offset / (MU * MU - 1.0)
        assert p.geometry.alpha == pytest.approx(a, rel=1e-6)
        vmax = 0.06 * (1 + a) ** 2 / (a * (1 - a * a))
        assert orbit_speed_range(p)[1] == pytest.approx(vmax, rel=1e-6)
        assert vmax > ORBIT_RATE_MAX
        assert not rep.ok
        (v,) = [v for v in rep.violations if v.startswith("control.s_d:")]
        assert "geometry.fence_center" in v and f"{vmax:.3g}" in v
    c = runner.invoke(app, ["check", str(f)])
    r = runner.invoke(app, ["run", str(f), "--out", str(tmp_path / "o"), "--no-progress"])
    assert c.exit_code == (0 if rep.ok else 1), c.output
    assert r.exit_code == c.exit_code, r.output
    if not rep.ok:
        assert "control.s_d" in c.output and "control.s_d" in r.output


def test_speed_bound_is_continuous_in_the_offset():
    """Far from concentric the bound does not bite, and the implied speed falls smoothly as
    the offset grows (no jump except the documented one at CONCENTRIC_TOL)."""
    import tomllib

    from mobius_formation.config.scenario import scenario_from_dict, to_problem

    rates = []
    for offset in (1e-3, 1e-2, 0.1, 0.3):
        d = tomllib.loads(TEMPLATE.format(offset=offset, mu=MU))
        p = to_problem(scenario_from_dict(d))
        rates.append(orbit_speed_range(p)[1])
    assert all(a > b for a, b in zip(rates, rates[1:], strict=False))
    assert rates[-1] < ORBIT_RATE_MAX and math.isfinite(rates[0])


BAND = 1e-6


@pytest.mark.parametrize("offset", [1e-11, 1e-9, 1e-7])
def test_a_concentric_band_treats_near_offsets_as_concentric_conservatively(tmp_path, offset):
    """``geometry.concentric_tol``: offsets inside the band use the identity map with the
    boundary shrunk by the offset (closed form ``delta_T = mu - lambda - 1``), the gains then
    mean ``r_d s_d`` m/s, ``check`` says so in a warning, and a run stays inside the TRUE
    fence (its clearance measured from the physical circle, not the shrunk one)."""
    text = TEMPLATE.format(offset=offset, mu=MU).replace(
        "fence_radius", f"concentric_tol = {BAND!r}\nfence_radius"
    )
    f = tmp_path / "band.toml"
    f.write_text(text)
    p = load_scenario(f)
    g = p.geometry
    assert g.concentric and g.concentric_offset == pytest.approx(offset, rel=1e-12)
    assert g.delta_T == pytest.approx(MU - offset - 1.0, rel=1e-12)
    assert orbit_speed_range(p) == pytest.approx((0.06, 0.06))
    rep = check_feasibility(p)
    assert rep.ok, rep.violations
    assert any(w.startswith("geometry.concentric_tol:") and "shrunk" in w for w in rep.warnings)
    from mobius_formation import simulate

    res = simulate(p, progress=False)
    assert res.success
    true_clear = MU - abs(res.x + 1j * res.y - complex(offset, 0.0))  # true C' (r_d = 1)
    assert true_clear.min() > 0


def test_offsets_beyond_the_band_keep_the_moebius_map(tmp_path):
    text = TEMPLATE.format(offset=1e-3, mu=MU).replace(
        "fence_radius", f"concentric_tol = {BAND!r}\nfence_radius"
    )
    f = tmp_path / "beyond.toml"
    f.write_text(text)
    g = load_scenario(f).geometry
    assert not g.concentric and g.alpha == pytest.approx(1e-3 / (MU * MU - 1.0), rel=1e-3)


@pytest.mark.parametrize("bad", [-1e-9, 0.5])
def test_concentric_tol_out_of_range_names_the_field(tmp_path, bad):
    from mobius_formation.config.scenario import ScenarioError

    text = TEMPLATE.format(offset=1e-9, mu=MU).replace(
        "fence_radius", f"concentric_tol = {bad!r}\nfence_radius"
    )
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(ScenarioError, match="geometry.concentric_tol"):
        load_scenario(f)
