from dataclasses import replace

import numpy as np
import pytest

from smc_tune.runtime.records import Gains
from smc_tune.sim import SimConfig, simulate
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
    m = simulate([g], ["paper_circle_free", "point_regulation"], config=SimConfig()).metrics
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


def test_tracking_and_smoothness_ratios_are_judged_on_the_free_cases_against_the_reference():
    """max_track_ratio / max_smooth_ratio: on each obstacle-free case, the candidate's ISE (and w's variation
    rate) against the reference controller's on the same case, computed independently here."""
    sp = SearchSpace(BOUNDS)
    cases = ["paper_circle_free", "figure_eight", "paper_circle"]  # the third has obstacles: not compared
    paper = np.array([1.0, 0.5, 1e-6, 0.01])
    slow = np.array([0.3, 0.05, 1e-6, 0.001])  # barely steers: tracks far worse
    m = simulate([paper, slow], cases, config=SimConfig()).metrics
    dur = np.array([90.0, 126.0, 90.0])  # (the scenarios' durations [s])
    want_track = m["ise"][1, :2] / m["ise"][0, :2]
    assert (want_track > 1.5).all()
    spec = CostSpec(max_track_ratio=1.0, epsilon=0.99)
    obj = Objective(sp, cases, spec=spec, reference=paper)
    ev = obj.evaluate_x([paper, slow])
    assert ev.feasible[0] and not ev.feasible[1]
    assert "tracks" in ev.reason[1] and "x the reference's on" in ev.reason[1]
    worst = cases[int(np.argmax(want_track))]
    assert f"{want_track.max():.2f}x the reference's on {worst}" in ev.reason[1]
    # The statistic is the largest ratio over the free cases; the reference itself sits at exactly 1.
    from smc_tune.tuning.objective import judge, reference_metrics

    scs = obj.sim.scenarios
    assert [sc.duration for sc in scs] == list(dur)
    ref = reference_metrics({k: v[:1] for k, v in m.items()}, spec, scs)
    assert np.isnan(ref["cost"][2]) and ref["cost"][0] == m["ise"][0, 0]
    v = judge(m, spec, scs, ref)
    assert v.stats["track_ratio"][0] == 1.0 and v.stats["track_ratio"][1] == pytest.approx(want_track.max())
    # Smoothness: the ratio of w's total variation per second driven, free cases only.
    tv = m["tv_w"][:, :2] / dur[None, :2]
    v2 = judge(m, CostSpec(max_smooth_ratio=1.0, epsilon=0.99), scs, ref)
    assert v2.stats["smooth_ratio"][1] == pytest.approx((tv[1] / tv[0]).max())
    assert bool(v2.feasible[1]) == bool((tv[1] <= tv[0]).all())
    # A spec that compares needs the reference where a case is obstacle-free.
    with pytest.raises(ValueError, match="reference controller"):
        judge(m, spec, scs)
    judge({k: v[:, 2:] for k, v in m.items()}, spec, scs[2:])  # no free case: nothing to compare


def test_the_search_tightens_the_ratios_by_their_own_share():
    spec = CostSpec(max_track_ratio=1.0, max_smooth_ratio=1.2, max_tv_w_rate=0.2, search_tighten=0.1,
                    search_ratio_tighten=0.01, search_margin=0.03, min_clearance=0.02)
    s = spec.for_search()
    assert s.max_track_ratio == pytest.approx(0.99) and s.max_smooth_ratio == pytest.approx(1.188)
    assert s.max_tv_w_rate == pytest.approx(0.18) and s.min_clearance == pytest.approx(0.05)
    assert s.search_ratio_tighten == 0.0 and s.search_tighten == 0.0 and s.needs_reference
    assert not CostSpec().needs_reference


def test_a_search_stops_on_clearance_only_below_its_share_of_the_limit():
    sp = SearchSpace(BOUNDS)
    for share, want in ((1.0, 0.06), (0.5, 0.03), (0.0, None)):
        obj = Objective(sp, ["paper_circle"], spec=CostSpec(min_clearance=0.06, stop_clearance=share))
        got = obj.stop_rule().clearance
        assert got == want if want is None else got == pytest.approx(want)
    with pytest.raises(ValueError, match="stop_clearance must be in"):
        CostSpec(stop_clearance=1.5)


@pytest.mark.parametrize("cost", ["ise", "ise_track"])
def test_racing_never_stops_a_candidate_that_would_have_won(cost):
    # The same candidates scored in full and raced against a bound: every candidate that ends at or below the
    # bound runs to the end with the same score; every raced one ends above it in full; some are raced.
    rng = np.random.default_rng(4)
    sp = SearchSpace(BOUNDS)
    Y = np.log(np.array([[1.0, 0.5, 1e-6, 0.01]])) + rng.normal(0, 0.6, (10, 4))
    Y = sp.project(Y)
    scs = ["paper_circle_free", "figure_eight", "point_regulation"]
    full = Objective(sp, scs, spec=CostSpec(cost=cost), stop_early=True).evaluate(Y)
    bound = float(np.median(full.value))
    raced_obj = Objective(sp, scs, spec=CostSpec(cost=cost, race=True), stop_early=True)
    raced_obj.race_bound = bound
    raced = raced_obj.evaluate(Y)
    was_raced = np.array([r.startswith("raced out") for r in raced.reason])
    assert was_raced.any() and not was_raced.all()
    assert np.all(full.value[was_raced] > bound)
    winners = full.value <= bound
    assert not np.any(was_raced & winners)
    np.testing.assert_array_equal(raced.value[~was_raced], full.value[~was_raced])
    # Raced candidates are ranked by their extrapolated cost: above the bound, never feasible.
    assert np.all(raced.penalized[was_raced] > bound) and not raced.feasible[was_raced].any()
    # Without a bound (no feasible candidate yet) nothing is raced.
    raced_obj.race_bound = None
    assert not any(r.startswith("raced out") for r in raced_obj.evaluate(Y).reason)


def test_racing_is_off_where_it_would_not_be_exact():
    assert CostSpec(race=True, epsilon=0.1).race_rows(20) is None   # contacts allowed
    assert CostSpec(race=True, aggregate="worst").race_rows(5) is None
    assert CostSpec(race=True, weights={"effort": 1.0}).race_rows(5) is None
    assert CostSpec(race=True).race_rows(5) == ("ise_x", "ise_y")
    assert CostSpec(race=False).race_rows(5) is None


def test_the_ratios_over_draws_are_ratios_of_the_means_over_each_worlds_draws():
    """Cases that are draws of one world (same scenario content, same plant: ``draw_groups``) are judged on the
    ratio of their mean cost to the reference's mean over the same draws; another plant is another world.
    Checked against the means computed here, and the constraint counts each world once."""
    from smc_tune.model.family import fixed_cases
    from smc_tune.model.plant import load_profile
    from smc_tune.sim import Simulator
    from smc_tune.tuning.objective import draw_groups, judge, reference_metrics

    burger = load_profile("burger")
    gazebo = replace(load_profile("gazebo"), scan_rolling=True)  # (one scan model per batch; no obstacles here)
    cases = (fixed_cases(["point_regulation"], burger, draws=4)
             + fixed_cases(["point_regulation"], gazebo, draws=2, on="gazebo"))
    scs, plants = [c.scenario for c in cases], [c.plant for c in cases]
    groups = draw_groups(scs, plants)
    assert groups.tolist() == [0, 0, 0, 0, 1, 1]
    assert len({c.key for c in cases[:4]}) == 4 and [c.key for c in cases[4:]] == [c.key for c in cases[:2]]
    assert scs[1].name == "point_regulation #1"
    assert scs[4].name == "point_regulation on gazebo" and cases[4].setup == "gazebo"
    paper, other = np.array([1.0, 0.5, 1e-6, 0.01]), np.array([1.6, 0.4, 1e-6, 0.02])
    sim = Simulator.of_cases(cases, SimConfig())
    m = sim.run(np.array([paper, other])).metrics
    assert np.ptp(m["ise"][0, :4]) > 0  # (the draws differ)
    spec = CostSpec(max_track_ratio=1.0, epsilon=0.99)
    ref = reference_metrics({k: v[:1] for k, v in m.items()}, spec, scs)
    v = judge(m, spec, scs, ref, groups)
    want = [m["ise"][1, g].mean() / m["ise"][0, g].mean() for g in (slice(0, 4), slice(4, 6))]
    assert v.stats["track_ratio"][1] == pytest.approx(max(want), rel=1e-12)
    assert v.stats["track_ratio"][0] == pytest.approx(1.0, rel=1e-12)
    per_draw = judge(m, spec, scs, ref)  # draw by draw: the largest single draw's ratio
    assert per_draw.stats["track_ratio"][1] == pytest.approx((m["ise"][1] / m["ise"][0]).max(), rel=1e-12)
    # The violation counts each world once, whatever its number of draws.
    tight = CostSpec(max_track_ratio=min(want) / 2, epsilon=0.99)
    pen = judge(m, tight, scs, ref, groups).penalized[1] - judge(m, tight, scs, ref, groups).value[1]
    excess = sum(w / (min(want) / 2) - 1.0 for w in want)
    assert pen == pytest.approx(tight.penalty * (1.0 + excess), rel=1e-9)


def test_the_switch_limit_grants_its_allowance_over_the_reference_count():
    """``max_switch_ratio`` with ``switch_allowance`` a: a candidate passes where its w sign switches are at most
    ratio x (the reference's + a) on each free case, counted here from the simulator's ``w_switches``."""
    from smc_tune.tuning.objective import judge, reference_metrics

    cases = ["point_regulation"]
    paper, busy = np.array([1.0, 0.5, 1e-6, 0.01]), np.array([2.4, 1.2, 0.02, 0.03])
    m = simulate([paper, busy], cases, config=SimConfig()).metrics
    sw = m["w_switches"][:, 0]
    assert sw[1] > sw[0]  # (the second switches more: the law near its goal point)
    from smc_tune.model.scenario import load_scenario

    scs = [load_scenario("point_regulation")]
    for allowance in (0.0, float(sw[1] - sw[0]) - 1.0, float(sw[1] - sw[0])):
        spec = CostSpec(max_switch_ratio=1.0, switch_allowance=allowance, epsilon=0.99)
        ref = reference_metrics({k: v[:1] for k, v in m.items()}, spec, scs)
        v = judge(m, spec, scs, ref)
        assert bool(v.feasible[1]) == bool(sw[1] <= sw[0] + allowance)
        dur = scs[0].duration  # (rates per second; a reference with none is floored at 1e-12)
        assert v.stats["switch_ratio"][1] == pytest.approx(sw[1] / dur / max((sw[0] + allowance) / dur, 1e-12),
                                                           rel=1e-9)
        if not v.feasible[1]:
            assert "w reverses" in v.reason[1] and (allowance == 0 or f"+ {allowance:g})" in v.reason[1])
    with pytest.raises(ValueError, match="switch_allowance"):
        CostSpec(switch_allowance=-1.0)


def test_wide_and_looped_detours_are_shares_of_the_sets_detours_and_constraints():
    from smc_tune.tuning.objective import set_statistics

    # Two candidates on three cases (the last obstacle-free): 1 of 4 and 3 of 4 detours wide, by hand.
    n_avoid = np.array([[3.0, 4.0, 0.0], [6.0, 2.0, 0.0]])
    m = {k: np.zeros((2, 3)) for k in ("collided", "diverged", "ise", "min_clearance", "tv_w_rate", "progress",
                                        "chattering_rate", "switch_rate", "ise_track", "extra_path",
                                        "rejoin_time", "time_lost", "contour_ise", "detour_distance")}
    m.update(avoid_per_obstacle=np.array([[1.5, 2.0, np.nan]] * 2),
             detours_per_obstacle=np.array([[1.0, 1.0, np.nan]] * 2), n_avoid=n_avoid, detours=np.array([[2.0, 2.0, 0.0], [2.0, 2.0, 0.0]]),
             detours_wide=np.array([[1.0, 0.0, 0.0], [2.0, 1.0, 0.0]]),
             detours_looped=np.array([[0.0, 0.0, 0.0], [0.0, 1.0, 0.0]]),
             detour_distance=np.array([[0.4, 0.2, 0.0], [0.5, 0.6, 0.0]]))
    st = set_statistics(m, CostSpec())
    np.testing.assert_allclose(st["wide_share"], [0.25, 0.75])
    np.testing.assert_allclose(st["looped_share"], [0.0, 0.25])
    np.testing.assert_allclose(st["detour_distance"], [0.4, 0.6])
    # As constraints, on the simulator: a limit of 0 refuses a rule whose detours go wide.
    sp = SearchSpace({**BOUNDS, "r_o": (0.12, 0.5)})
    x = [1.0, 0.5, 1e-6, 0.01, 0.4]  # R_o = 0.4 m: its detours pass 0.35 m from the path
    ev = Objective(sp, ["paper_circle"]).evaluate_x([x])
    wide = ev.per_scenario["detours_wide"][0, 0] / ev.per_scenario["detours"][0, 0]
    assert ev.feasible[0] and 0 < wide
    strict = Objective(sp, ["paper_circle"], spec=CostSpec(max_wide_share=wide / 2)).evaluate_x([x])
    assert not strict.feasible[0] and "of the detours farther than 0.35 m from the path" in strict.reason[0]
