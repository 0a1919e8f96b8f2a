import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from smc_tune.runtime.records import Gains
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
        SearchSpace({**WIDE, "gamma": (0.0, 1.0)})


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
