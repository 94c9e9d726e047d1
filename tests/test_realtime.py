import numpy as np

from mobius_formation import load_scenario
from mobius_formation.model.control import Controller
from mobius_formation.model.graphs import ring
from mobius_formation.model.problem import random_feasible_state
from mobius_formation.sim.realtime import RealtimeController


def test_matches_reference_controller():
    p = load_scenario("paper-sync")
    g = ring(100)
    st = random_feasible_state(p.geometry, p.gains, 100, seed=1)
    rt = RealtimeController(p.geometry, p.gains, g)
    u, w = np.empty(100), np.empty(100)
    assert rt.compute(st.x, st.y, st.v, st.theta, u, w)
    ur, wr = Controller(p.geometry, p.gains, g)(st.x, st.y, st.v, st.theta)
    np.testing.assert_allclose(u, ur, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(w, wr, rtol=1e-12, atol=1e-14)


def test_paper_states_and_outside_flag():
    p = load_scenario("paper-sync")
    s = p.initial
    rt = RealtimeController(p.geometry, p.gains, p.graph)
    u, w = rt(s.x, s.y, s.v, s.theta)
    ur, wr = Controller(p.geometry, p.gains, p.graph)(s.x, s.y, s.v, s.theta)
    np.testing.assert_allclose(u, ur, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(w, wr, rtol=1e-12, atol=1e-14)
    assert rt.inside
    rt(s.x * 10, s.y, s.v, s.theta)
    assert not rt.inside
