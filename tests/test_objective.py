import numpy as np
import pytest

from smc_tune.model.controller import Gains
from smc_tune.sim import simulate
from smc_tune.tuning.objective import CostSpec, Objective, aggregate
from smc_tune.tuning.space import SearchSpace

BOUNDS = {"lambda_p": (0.05, 20.0), "lambda_i": (0.005, 10.0), "lambda_d": (1e-7, 1.0), "k": (1e-4, 0.5)}


def test_aggregates():
    c = np.array([[1.0, 2.0, 3.0, 4.0, 10.0]])
    assert aggregate(c, "mean")[0] == pytest.approx(4.0)
    assert aggregate(c, "worst")[0] == 10.0
    assert aggregate(c, "cvar", 0.6)[0] == pytest.approx(7.0)   # mean of the worst 2 of 5
    assert aggregate(c, "cvar", 0.0)[0] == pytest.approx(4.0)   # alpha = 0: the mean


def test_objective_is_the_simulators_ise_with_weights():
    sp = SearchSpace(BOUNDS)
    g = Gains(1.0, 0.5, 1e-6, 0.01)
    spec = CostSpec(weights={"effort": 0.5, "chattering": 0.1})
    obj = Objective(sp, ["paper_circle_free", "point_regulation"], spec=spec)
    ev = obj.evaluate_x([g.as_array()])
    m = simulate([g], ["paper_circle_free", "point_regulation"]).metrics
    expected = np.mean(m["ise"] + 0.5 * m["effort"] + 0.1 * m["chattering"])
    assert ev.value[0] == pytest.approx(expected, rel=1e-12)
    assert ev.feasible[0] and ev.reason[0] == ""


def test_collisions_are_infeasible_with_a_finite_penalty_and_a_reason():
    sp = SearchSpace(BOUNDS)
    obj = Objective(sp, ["paper_circle"], spec=CostSpec(penalty=500.0))
    ev = obj.evaluate_x([[1.0, 0.5, 1e-6, 0.01]])
    assert not ev.feasible[0]
    assert "collision on paper_circle at 20." in ev.reason[0]
    # The run stopped at the contact: no score, a finite penalty ordered by how much of the run it cut off.
    assert np.isnan(ev.value[0])
    t_col = ev.per_scenario["collision_time"][0, 0]
    assert ev.penalized[0] == pytest.approx(500.0 * (1.0 + 1.0 + (1.0 - t_col / 90.0)))


def test_min_clearance_is_a_hard_constraint():
    sp = SearchSpace({**BOUNDS, "r_o": (0.12, 0.5)})
    x = [1.0, 0.5, 1e-6, 0.01, 0.3]  # R_o = 0.3 m clears the boxes, by a few cm
    clear = Objective(sp, ["paper_circle"]).evaluate_x([x])
    c = clear.per_scenario["min_clearance"][0, 0]
    assert clear.feasible[0] and c > 0
    strict = Objective(sp, ["paper_circle"], spec=CostSpec(min_clearance=c + 0.01)).evaluate_x([x])
    assert not strict.feasible[0] and "clearance" in strict.reason[0]


def test_infeasible_candidates_are_repaired_before_simulation():
    sp = SearchSpace(BOUNDS, 0.05)
    obj = Objective(sp, ["point_regulation"])
    y_bad = sp.to_y([1.0, 1.0, 1.0, 0.01])  # 4 * 1 * 1 > 1
    ev = obj.evaluate([y_bad])
    assert sp.is_feasible(ev.y[0])
    assert ev.penalized[0] > ev.value[0]  # the repair distance is charged


def test_the_search_keeps_inside_the_limits_by_its_margins():
    sp = CostSpec(min_clearance=0.02, search_margin=0.03, max_tv_w_rate=0.12, max_avoid_per_obstacle=3.0,
                  search_tighten=0.1)
    f = sp.for_search()
    assert f.min_clearance == pytest.approx(0.05)
    assert f.max_tv_w_rate == pytest.approx(0.108) and f.max_avoid_per_obstacle == pytest.approx(2.7)
    assert (f.search_margin, f.search_tighten) == (0.0, 0.0)  # applied once
    assert CostSpec(search_tighten=0.5).for_search().max_tv_w_rate is None
    with pytest.raises(ValueError, match="search_tighten"):
        CostSpec(search_tighten=1.0)
