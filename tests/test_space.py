import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from smc_tune.runtime.records import Gains, discrete_margin
from smc_tune.tuning.space import SearchSpace

WIDE = {"lambda_p": (1e-3, 1e3), "lambda_i": (1e-3, 1e3), "lambda_d": (1e-9, 1e3), "k": (1e-4, 1.0)}


def test_feasible_points_are_unchanged():
    sp = SearchSpace(WIDE, 0.05)
    y = sp.to_y(Gains(1.0, 0.5, 0.01, 0.1))
    np.testing.assert_array_equal(sp.project(y), y)


@given(lp=st.floats(-2, 2), li=st.floats(-2, 2), ld=st.floats(-2, 2), lk=st.floats(-3, -1),
       delta=st.sampled_from([0.0, 0.05, 0.3]))
@settings(max_examples=60, deadline=None)
def test_projection_onto_the_root_half_space_matches_its_closed_form(lp, li, ld, lk, delta):
    # With the bounds inactive the feasible set is the half-space a.y <= b, a = (-2, 1, 1, 0):
    # the projection is y - max(0, a.y - b) a / |a|^2.
    sp = SearchSpace(WIDE, delta)
    y = np.array([lp, li, ld, lk])
    a = np.array([-2.0, 1.0, 1.0, 0.0])
    b = math.log((1 - delta) / 4)
    expected = y - max(0.0, a @ y - b) * a / (a @ a)
    got = sp.project(y)
    np.testing.assert_allclose(got, expected, atol=1e-6)
    assert sp.root_constraint(got) <= 1e-9
    x = sp.to_x(got)
    assert x[0] ** 2 >= 4 * x[1] * x[2] * (1 - delta) - 1e-9


def test_projection_with_active_bounds_matches_scipy():
    from scipy.optimize import minimize as sp_min

    b = {"lambda_p": (0.5, 2.0), "lambda_i": (0.1, 5.0), "lambda_d": (0.01, 1.0), "k": (1e-3, 0.5)}
    sp = SearchSpace(b, 0.1)
    rng = np.random.default_rng(0)
    for _ in range(10):
        y = rng.uniform(sp.lower - 1, sp.upper + 1)
        got = sp.project(y)
        cons = [{"type": "ineq", "fun": lambda v: -sp.root_constraint(v)}]
        ref = sp_min(lambda v: np.sum((v - y) ** 2), np.clip(y, sp.lower, sp.upper), method="SLSQP",
                     bounds=list(zip(sp.lower, sp.upper)), constraints=cons, options={"ftol": 1e-12}).x
        np.testing.assert_allclose(got, ref, atol=1e-5)
        assert sp.is_feasible(got, tol=1e-9)


def test_the_root_condition_is_not_convex_in_the_gains():
    # Why the projection is done in log-gains: in the gains the set is not convex.
    sp = SearchSpace(WIDE, 0.0)
    a, b = np.array([1.0, 4.0, 1e-6, 0.1]), np.array([1.0, 1e-6, 4.0, 0.1])
    mid = (a + b) / 2
    assert sp.root_margin(a) > 0 and sp.root_margin(b) > 0 and sp.root_margin(mid) < 0


def test_bad_bounds_are_named():
    with pytest.raises(ValueError, match="lambda_d"):
        SearchSpace({**WIDE, "lambda_d": (1.0, 0.1)})
    with pytest.raises(ValueError, match="lower bound must be > 0"):
        SearchSpace({**WIDE, "k": (0.0, 1.0)})
    with pytest.raises(ValueError, match="unknown search parameter"):
        SearchSpace({**WIDE, "omega": (0.0, 1.0)})


def test_rule_settings_are_scaled_to_the_unit_interval():
    sp = SearchSpace({**WIDE, "r_o": (0.12, 0.52)})
    y = sp.to_y([1.0, 0.5, 0.01, 0.1, 0.32])
    assert y[4] == pytest.approx(0.5)
    np.testing.assert_allclose(sp.to_x(y), [1.0, 0.5, 0.01, 0.1, 0.32])


def test_release_is_never_below_r_o():
    sp = SearchSpace({**WIDE, "r_o": (0.12, 0.5), "release": (0.12, 0.6)})
    x = sp.to_x(np.r_[np.log([1.0, 0.5, 0.01, 0.1]), 0.9, 0.0])
    assert x[5] == pytest.approx(x[4]) and x[4] == pytest.approx(0.12 + 0.9 * 0.38)


def test_a_categorical_coordinate_rounds_to_the_index_of_a_choice():
    from smc_tune.tuning.space import Candidate

    s = SearchSpace({**WIDE, "r_o": (0.12, 0.5)}, categorical=("turn",))
    assert s.names[-1] == "turn" and s.categorical_indices == [5] and s.dim == 6
    assert (s.lower[-1], s.upper[-1]) == (0.0, 1.0)
    y = np.zeros((5, 6))
    y[:, -1] = [-0.2, 0.49, 0.5, 0.9, 1.3]
    assert s.to_x(y)[:, -1].tolist() == [0.0, 0.0, 1.0, 1.0, 1.0]
    assert s.rule_of({"lambda_p": 1.0, "r_o": 0.2, "turn": 1.0}) == {"r_o": 0.2, "turn": "away"}
    c = Candidate(Gains(1.0, 0.5, 1e-6, 0.02), {"r_o": 0.2, "turn": "left"})
    assert s.to_y(c)[-1] == 0.0 and s.candidate(s.to_y(c)).rule == {"r_o": 0.2, "turn": "left"}
    with pytest.raises(ValueError, match="unknown categorical"):
        SearchSpace(WIDE, categorical=("colour",))


def test_a_mixed_space_takes_the_choices_its_variants_take_and_the_simulator_reads_the_global_index():
    from smc_tune.tuning.space import CATEGORIES, SearchSpace

    b = {"lambda_p": (0.05, 20.0), "lambda_i": (0.005, 10.0), "lambda_d": (1e-7, 1.0), "k": (1e-4, 0.5),
         "r_o": (0.12, 0.5)}
    sp = SearchSpace(b, categorical={"turn": ("left", "away"), "wait": ("off", "during")})
    assert sp.choices["wait"] == ("off", "during") and sp.bounds["wait"] == (0.0, 1.0)
    # Local index 1 of wait is "during", the simulator's index 2 (CATEGORIES' order).
    assert sp.sim_values("wait", np.array([0.0, 1.0])).tolist() == [0.0, float(CATEGORIES["wait"].index("during"))]
    assert sp.sim_values("r_o", np.array([0.3])).tolist() == [0.3]
    c = sp.candidate(np.array([0.0, 0.0, -5.0, -3.0, 0.5, 1.0, 1.0]))
    assert c.rule["turn"] == "away" and c.rule["wait"] == "during"
    with pytest.raises(ValueError, match="at least two"):
        SearchSpace(b, categorical={"wait": ("off",)})


def test_mixed_categories_are_what_the_variants_differ_in():
    from smc_tune.study.schema import VariantSpec, mixed_categories

    vs = [VariantSpec(name="a", turn="left", wait="off", reverse=False),
          VariantSpec(name="b", turn="away", wait="after", reverse=False)]
    assert mixed_categories(vs) == {"turn": ("left", "away"), "wait": ("off", "after")}
    assert mixed_categories(vs[:1]) == {}


def _loop_radius(lp, li, ld, T):
    """Largest root modulus of one axis of the law's sampled loop on a lag-free plant, from its recursion
    e[n+1] = e[n] - T (ki e[n] + kd (e[n] - 2 e[n-1] + e[n-2]) / T^2), as the companion matrix's eigenvalues."""
    ki, kd = li / lp, ld / lp
    c = kd / T
    A = np.array([[1 - T * ki - c, 2 * c, -c], [1, 0, 0], [0, 1, 0]])
    return np.abs(np.linalg.eigvals(A)).max()


@given(lp=st.floats(0.2, 5.0), li=st.floats(0.01, 3.0), ld=st.floats(1e-6, 0.3), T=st.sampled_from([0.05, 0.1, 0.2]))
@settings(max_examples=200, deadline=None)
def test_the_discrete_margin_is_the_sampled_loop_stability_boundary(lp, li, ld, T):
    # Jury's test, checked against the recursion's eigenvalues: stable exactly when the margin is positive.
    m = discrete_margin(lp, li, ld, T)
    if abs(m) > 1e-6 and T * li / lp < 2:
        assert (m > 0) == (_loop_radius(lp, li, ld, T) < 1)


def test_the_discrete_margin_predicts_chattering_on_the_ideal_plant():
    # Across the boundary lambda_d = (2 T lp - T^2 li) / 4 the ideal plant's w starts flipping every period.
    from smc_tune.sim import SimConfig, simulate

    lp, li, T = 1.4387, 0.8999, 0.1
    edge = (2 * T * lp - T**2 * li) / 4
    res = simulate([(lp, li, 0.8 * edge, 0.0029), (lp, li, 1.1 * edge, 0.0029)], ["figure_eight"], SimConfig(),
                   engine="numpy")
    sw = res.metrics["w_switches"][:, 0]
    assert discrete_margin(lp, li, 0.8 * edge, T) > 0 > discrete_margin(lp, li, 1.1 * edge, T)
    assert sw[0] <= 10 and sw[1] > 500  # 1,000 control periods


@given(y=st.lists(st.floats(-4, 3), min_size=4, max_size=4), d=st.sampled_from([0.0, 0.3, 0.5]))
@settings(max_examples=40, deadline=None)
def test_projection_under_the_discrete_condition_meets_the_kkt_conditions(y, d):
    # The problem is convex, so the KKT conditions at the answer prove it the projection: 2 (z - y) is minus a
    # non-negative combination of the active constraints' gradients (the root condition's, the sampled loop's
    # log-sum-exp, the bounds'), found by non-negative least squares.
    from scipy.optimize import nnls

    T = 0.1
    sp = SearchSpace(WIDE, 0.05, discrete=(T, d))
    y = np.asarray(y)
    z = sp.project(y)
    assert sp.is_feasible(z, tol=1e-9)
    x = sp.to_x(z)
    assert discrete_margin(x[0], x[1], x[2], T) >= d - 1e-7
    a, b = z[2] + math.log(4.0), z[1] + 2 * math.log(T)
    w2, w1 = np.exp(a - np.logaddexp(a, b)), np.exp(b - np.logaddexp(a, b))
    grads = []
    if sp.root_constraint(z) > -1e-6:
        grads.append([-2.0, 1.0, 1.0, 0.0])
    if sp.discrete_constraint(z) > -1e-6:
        grads.append([-1.0, w1, w2, 0.0])
    for j in range(4):
        if z[j] <= sp.lower[j] + 1e-9:
            grads.append(-np.eye(4)[j])
        if z[j] >= sp.upper[j] - 1e-9:
            grads.append(np.eye(4)[j])
    if not grads:
        np.testing.assert_allclose(z, y, atol=1e-12)
        return
    _, residual = nnls(np.array(grads).T, -2 * (z - y))
    # (The exponential cone is solved to 1e-9 in the gap: the stationarity residual is within 1e-4 of the step.)
    assert residual <= 1e-4 * max(1.0, np.linalg.norm(z - y))


def test_a_bad_discrete_setting_is_named():
    with pytest.raises(ValueError, match="discrete"):
        SearchSpace(WIDE, 0.05, discrete=(0.0, 0.3))


@given(lp=st.floats(0.2, 5.0), li=st.floats(0.01, 3.0), ld=st.floats(1e-6, 0.3))
@settings(max_examples=100, deadline=None)
def test_stable_rates_are_where_the_discrete_margin_is_zero(lp, li, ld):
    if lp**2 <= 4 * li * ld * 1.001:
        return
    lo, hi = Gains(lp, li, ld, 0.0).stable_rates()
    assert discrete_margin(lp, li, ld, 1 / lo) == pytest.approx(0, abs=1e-9)
    assert discrete_margin(lp, li, ld, 1 / hi) == pytest.approx(0, abs=1e-9)
    assert discrete_margin(lp, li, ld, 2 / (lo + hi) if math.isfinite(hi) else 1.0 / (2 * lo)) > 0


def test_the_controller_warns_at_a_rate_where_its_gains_chatter_without_lag():
    from smc_tune.runtime.controller import SMCController
    from smc_tune.runtime.records import ControllerSettings

    lagged = (1.4387, 0.8999, 0.0929, 0.0029)  # stable on the robot only through its wheel lag
    assert "outside 0.327-7.42 Hz" in SMCController(lagged).rate_warning
    assert SMCController(lagged, ControllerSettings(control_rate=5.0)).rate_warning is None
    assert SMCController((1.0, 0.5, 1e-6, 0.01)).rate_warning is None
