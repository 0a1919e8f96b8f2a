"""Families, chance constraints, CVaR, the validation gate, and re-checking from the command line."""

import math
from dataclasses import replace

import numpy as np
import pytest
import yaml
from hypothesis import example, given, settings
from hypothesis import strategies as st

from smc_tune.errors import InputError
from smc_tune.model.family import FamilySpec, case_key, draw_cases, draw_member
from smc_tune.model.geometry import footprint_clearance
from smc_tune.model.plant import load_profile
from smc_tune.model.robot import RobotConfig
from smc_tune.model.scenario import load_scenario
from smc_tune.runtime.ops import NP
from smc_tune.study import load_study
from smc_tune.tuning.objective import CostSpec, aggregate, judge, quantile

FAM = {"base": "paper_circle",
       "obstacles": {"count": [2, 3], "kind": "mixed", "size": [0.08, 0.14], "lateral": [-0.05, 0.05],
                     "min_gap": 0.3, "clear_of_start": 0.3},
       "start": {"x": [-0.05, 0.05], "y": [-0.05, 0.05], "psi": [-0.3, 0.3]},
       "plant": {"cmd_latency": [0.02, 0.06], "lag_tau": {"normal": [0.05, 0.01], "clip": [0.02, 0.09]},
                 "limits": {"choice": ["spec", "firmware"]}}}
BURGER = load_profile("burger")


def _radius(o):
    return math.hypot(*o.size) / 2 if o.kind == "box" else o.radius


def test_same_seed_same_draws_and_members_do_not_depend_on_the_set_size():
    fam = FamilySpec.model_validate(FAM)
    a = draw_cases(fam, 5, 7, BURGER)
    b = draw_cases(fam, 9, 7, BURGER)[:5]
    assert [c.scenario.model_dump() for c in a] == [c.scenario.model_dump() for c in b]
    assert [c.plant for c in a] == [c.plant for c in b] and [c.key for c in a] == [c.key for c in b]
    assert draw_member(fam, 7, 3, BURGER).scenario.model_dump() == a[3].scenario.model_dump()


def test_disjoint_seeds_give_disjoint_sets():
    fam = FamilySpec.model_validate(FAM)
    sets = [draw_cases(fam, 40, s, BURGER) for s in (1, 2, 3)]
    layouts = [{tuple(np.round(o.center, 9)) for c in cs for o in c.scenario.obstacle_list()} for cs in sets]
    keys = [{c.key for c in cs} for cs in sets]
    for i in range(3):
        for j in range(i + 1, 3):
            assert not layouts[i] & layouts[j] and not keys[i] & keys[j]
    # The plant varies within its ranges, the unvaried fields keep the profile's values.
    lat = np.array([c.plant.cmd_latency for c in sets[0]])
    assert 0.02 <= lat.min() < lat.max() <= 0.06 and lat.std() > 0.005
    assert {c.plant.limits for c in sets[0]} == {"spec", "firmware"}
    assert all(0.02 <= c.plant.lag_tau <= 0.09 and c.plant.odom_rate == BURGER.odom_rate for c in sets[0])


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), index=st.integers(0, 1000))
@example(seed=1917, index=211)  # (found by hypothesis: a box kept clear of the base start, not the drawn one)
def test_a_layout_never_overlaps_the_start_pose_or_another_obstacle(seed, index):
    fam = FamilySpec.model_validate(FAM)
    sc = draw_member(fam, seed, index, BURGER).scenario
    obs = sc.obstacle_list()
    assert 2 <= len(obs) <= 3
    rb = RobotConfig()
    c, s = math.cos(sc.start.psi), math.sin(sc.start.psi)
    for o in obs:
        # The robot's footprint at its start keeps clear of every obstacle (exact footprint distance) ...
        d = footprint_clearance(NP, _fp(rb), sc.start.x, sc.start.y, c, s, _as_params(o), o.kind, rb.footprint)
        reach = math.hypot(abs(rb.rect_offset) + rb.length / 2, rb.width / 2)  # axle to the farthest corner
        assert d > 0.3 - reach - 1e-9 and d > 0
    for i, a in enumerate(obs):
        for b in obs[i + 1:]:
            gap = math.dist(a.center, b.center) - _radius(a) - _radius(b)
            assert gap >= 0.3 - 1e-9


def _fp(rb):
    from types import SimpleNamespace

    return SimpleNamespace(radius=rb.radius, hl=rb.length / 2, hw=rb.width / 2, off=rb.rect_offset,
                           rb=math.hypot(rb.length / 2, rb.width / 2))


def _as_params(o):
    from types import SimpleNamespace

    if o.kind == "box":
        return SimpleNamespace(cx=o.center[0], cy=o.center[1], hx=o.size[0] / 2, hy=o.size[1] / 2,
                               c=math.cos(o.yaw), s=math.sin(o.yaw), rb=math.hypot(*o.size) / 2)
    return SimpleNamespace(cx=o.center[0], cy=o.center[1], r=o.radius)


def test_obstacles_sit_on_the_reference_within_the_lateral_range():
    fam = FamilySpec.model_validate({"base": "paper_circle", "obstacles": {"count": [3, 3],
                                                                          "lateral": [0.02, 0.04]}})
    for cs in draw_cases(fam, 10, 3, BURGER):
        for o in cs.scenario.obstacle_list():
            r = math.dist(o.center, (0.5, 0.5))  # the circle of radius 0.5 about (0.5, 0.5)
            assert 0.5 - 0.04 - 1e-9 <= r <= 0.5 - 0.02 + 1e-9  # left normal of a ccw circle: inwards


def test_a_family_that_cannot_be_placed_is_an_input_error():
    fam = FamilySpec.model_validate({"base": "paper_circle", "obstacles": {"count": [12, 12], "min_gap": 0.5}})
    with pytest.raises(InputError, match="could not place 12 obstacles"):
        draw_member(fam, 0, 0, BURGER)


def test_structural_plant_fields_cannot_vary():
    with pytest.raises(ValueError, match="scan_rolling cannot vary"):
        FamilySpec.model_validate({"base": "paper_circle", "plant": {"scan_rolling": {"choice": [0.0, 1.0]}}})


def test_case_keys_are_in_range_and_spread():
    keys = {case_key(s, i) for s in range(5) for i in range(200)}
    assert len(keys) == 1000 and max(keys) < 2**26


# -- objectives over a set ------------------------------------------------------------------

def _metrics(collided, ise=None, clear=None):
    collided = np.asarray(collided, dtype=float)[None, :]
    M = collided.shape[1]
    ise = np.ones((1, M)) if ise is None else np.asarray(ise, dtype=float)[None, :]
    clear = np.full((1, M), 0.1) if clear is None else np.asarray(clear, dtype=float)[None, :]
    nan = np.full((1, M), np.nan)
    return {"ise": np.where(collided > 0.5, np.nan, ise), "collided": collided, "diverged": np.zeros((1, M)),
            "collision_time": np.where(collided > 0.5, 30.0, nan), "collision_x": np.zeros((1, M)),
            "collision_y": np.zeros((1, M)), "divergence_time": nan, "min_clearance": clear,
            "tv_w": np.full((1, M), 9.0), "chattering": np.full((1, M), 18.0), "n_avoid": np.full((1, M), 4.0),
            "w_switches": np.full((1, M), 30.0), "ise_track": np.where(collided > 0.5, np.nan, ise),
            "extra_path": np.zeros((1, M)), "rejoin_time": np.zeros((1, M)), "time_lost": np.zeros((1, M)),
            "progress": np.ones((1, M)), "contour_ise": np.where(collided > 0.5, np.nan, ise),
            "detours": np.full((1, M), 2.0), "detours_wide": np.zeros((1, M)), "detours_looped": np.zeros((1, M)),
            "detour_distance": np.full((1, M), 0.2)}


@pytest.mark.parametrize("N", [10, 16, 50])
def test_chance_constraint_one_contact_in_n(N):
    scs = [load_scenario("paper_circle")] * N
    m = _metrics([1.0] + [0.0] * (N - 1))
    assert not judge(m, CostSpec(epsilon=0.0), scs).feasible[0]
    assert not judge(m, CostSpec(epsilon=0.999 / N), scs).feasible[0]
    v = judge(m, CostSpec(epsilon=1.0 / N), scs)
    assert v.feasible[0] and v.value[0] == 1.0  # the mean over the collision-free cases
    assert judge(_metrics([1.0, 1.0] + [0.0] * (N - 2)), CostSpec(epsilon=1.0 / N), scs).reason[0].startswith(
        f"contact in 2/{N} cases (allowed 1")


def test_clearance_quantile_and_smoothness_constraints():
    scs = [load_scenario("paper_circle")] * 20
    clear = np.linspace(0.0, 0.19, 20)  # 0.00, 0.01, ..., 0.19
    m = _metrics([0.0] * 20, clear=clear)
    # The 0.1-quantile (inverted cdf) of 20 values is the 2nd smallest: 0.01.
    assert quantile(clear, 0.1) == pytest.approx(0.01)
    assert judge(m, CostSpec(min_clearance=0.01, clearance_quantile=0.1), scs).feasible[0]
    assert not judge(m, CostSpec(min_clearance=0.011, clearance_quantile=0.1), scs).feasible[0]
    # tv_w 9 rad/s over 90 s = 0.1 rad/s per s; 4 episodes over 2 boxes = 2 per obstacle.
    v = judge(m, CostSpec(max_tv_w_rate=0.1001, max_avoid_per_obstacle=2.0), scs)
    assert v.feasible[0] and v.stats["tv_w_rate"][0] == pytest.approx(0.1)
    assert v.stats["avoid_per_obstacle"][0] == pytest.approx(2.0)
    v = judge(m, CostSpec(max_tv_w_rate=0.09, max_avoid_per_obstacle=1.5), scs)
    assert not v.feasible[0] and "w varies" in v.reason[0] and "episodes per obstacle" in v.reason[0]


def test_cvar_matches_its_closed_form():
    # On the sample 1..100, CVaR_alpha is the mean of the worst (1 - alpha) share: 91..100 -> 95.5 at 0.9.
    x = np.arange(1.0, 101.0)[None, :]
    rng = np.random.default_rng(0)
    x = x[:, rng.permutation(100)]
    for alpha in (0.5, 0.8, 0.9, 0.95, 0.99):
        k = round((1 - alpha) * 100)
        assert aggregate(x, "cvar", alpha)[0] == pytest.approx((100 + (100 - k + 1)) / 2)
    assert aggregate(x, "worst")[0] == 100 and aggregate(x, "mean")[0] == 50.5
    # NaN (a contact) is left out of every aggregate.
    y = np.array([[1.0, np.nan, 3.0]])
    assert aggregate(y, "mean")[0] == 2.0 and aggregate(y, "worst")[0] == 3.0


# -- the study's sets --------------------------------------------------------------------

def _study(tmp_path, **patch):
    data = {"name": "fam", "seed": 0, "n_jobs": 1,
            "families": {"boxes": FAM},
            "sets": {"train": {"family": "boxes", "n": 3, "seed": 1},
                     "validation": {"family": "boxes", "n": 4, "seed": 2},
                     "test": [{"family": "boxes", "n": 5, "seed": 3}, {"scenarios": ["paper_circle_free"]}]},
            "optimizers": [{"method": "cma-es", "budget": 6, "options": {"popsize": 6}}]}
    data.update(patch)
    p = tmp_path / "s.yaml"
    p.write_text(yaml.safe_dump(data, sort_keys=False))
    return p


def test_study_sets_are_drawn_from_their_own_seeds(tmp_path):
    st_ = load_study(_study(tmp_path))
    sizes = {k: [len(cs) for _, cs in v] for k, v in st_.sets.items()}
    assert sizes == {"train": [3], "validation": [4], "test": [5, 1]}
    names = {k: {c.scenario.name for _, cs in v for c in cs} for k, v in st_.sets.items()}
    assert names["train"] == {f"boxes[1:{i}]" for i in range(3)}
    assert not names["train"] & names["validation"] and not names["validation"] & names["test"]


def test_a_seed_shared_by_two_sets_is_refused_with_its_line(tmp_path):
    p = _study(tmp_path, sets={"train": {"family": "boxes", "n": 3, "seed": 1},
                               "test": {"family": "boxes", "n": 5, "seed": 1}})
    with pytest.raises(InputError, match=r"s.yaml:\d+: sets.test.0.seed: seed 1 of family boxes is also used by "
                                         r"the train set"):
        load_study(p)
    p = _study(tmp_path, sets={"train": {"family": "nope", "n": 3, "seed": 1}})
    with pytest.raises(InputError, match="unknown family 'nope'"):
        load_study(p)


# -- a search stops a candidate's rollouts once it is infeasible ------------------------------

@pytest.mark.parametrize("engine", ["numpy", "casadi"])
def test_stop_after_contacts_leaves_feasible_rows_alone_and_is_batch_independent(engine):
    from smc_tune.sim import SimConfig, Simulator

    cfg = SimConfig(plant=load_profile("ideal"))  # 10 Hz physics: a 500-step chunk is 50 s
    scs = ["paper_circle", "paper_circle_free", "point_regulation"]
    sim = Simulator(scs, cfg, engine=engine, n_threads=1)
    paper = [1.0, 0.5, 1e-6, 0.01]
    other = [0.7, 0.3, 1e-5, 0.02]
    full = sim.run([paper, other]).metrics
    cut = sim.run([paper, other], stop_after_contacts=0).metrics
    assert full["collided"][0].tolist() == [1.0, 0.0, 0.0]  # the paper's gains touch box 1 at ~20.7 s
    # Its other cases end at the first chunk boundary after the contact (50 s), not at 90 s ...
    assert cut["stopped"][0].tolist() == [0.0, 1.0, 1.0]
    assert cut["ise"][0, 1] < full["ise"][0, 1]
    # ... and the contact itself is unchanged.
    assert cut["collision_time"][0, 0] == full["collision_time"][0, 0]
    # A row with no contact is untouched, whatever it is batched with.
    if full["collided"][1].max() < 0.5:
        assert cut["stopped"][1].tolist() == [0.0, 0.0, 0.0]
        alone = sim.run([other], stop_after_contacts=0).metrics
        for k in ("ise", "min_clearance", "chattering"):
            assert np.array_equal(cut[k][1], full[k][1]) and np.array_equal(alone[k][0], full[k][1])
    # One contact allowed: nothing is stopped.
    assert sim.run([paper], stop_after_contacts=1).metrics["stopped"].sum() == 0


@given(st.lists(st.floats(-1.0, 1.0), min_size=1, max_size=60), st.sampled_from([0.0, 0.05, 0.1, 0.25, 0.5]))
@settings(max_examples=60, deadline=None)
def test_the_order_statistic_is_the_one_the_quantile_takes(values, q):
    from smc_tune.tuning.objective import _order_statistic

    k = _order_statistic(len(values), q)
    assert quantile(values, q) == sorted(values)[k - 1]


def _stop_rule_runs(engine, spec):
    """Three candidates on three cases, run whole and with the search's stop rule."""
    from smc_tune.sim import SimConfig
    from smc_tune.tuning.objective import Objective
    from smc_tune.tuning.space import SearchSpace

    cfg = SimConfig(plant=load_profile("ideal"))  # 10 Hz physics: a 500-step chunk is 50 s
    space = SearchSpace({"lambda_p": (0.05, 20.0), "lambda_i": (0.005, 10.0), "lambda_d": (1e-7, 1.0),
                         "k": (1e-4, 0.5)})
    X = np.array([[1.0, 0.5, 1e-6, 0.01], [0.7, 0.3, 1e-5, 0.02], [3.0, 0.5, 1e-4, 0.02]])
    scs = ["paper_circle", "line_obstacle", "paper_circle_free"]
    whole = Objective(space, scs, cfg, spec, engine=engine, n_threads=1).evaluate_x(X)
    cut_obj = Objective(space, scs, cfg, spec, engine=engine, n_threads=1, stop_early=True)
    return whole, cut_obj.evaluate_x(X), cut_obj


@pytest.mark.parametrize("engine", ["numpy", "casadi"])
def test_the_stop_rule_ends_only_candidates_that_are_infeasible_anyway(engine):
    # Contacts allowed (epsilon 1/3), so that the clearance and smoothness tests do the deciding.
    spec = CostSpec(epsilon=0.34, min_clearance=0.12, clearance_quantile=0.0, max_tv_w_rate=0.05,
                    max_avoid_per_obstacle=2.0)
    whole, cut, obj = _stop_rule_runs(engine, spec)
    stopped = cut.per_scenario["stopped"] > 0.5
    assert stopped.any(), "the case is meant to exercise the rule"
    for b in range(3):
        if stopped[b].any():
            # A stopped candidate is infeasible in the whole run as well, and stays infeasible.
            assert not whole.feasible[b] and not cut.feasible[b] and cut.reason[b]
        else:
            assert cut.feasible[b] == whole.feasible[b] and cut.value[b] == whole.value[b]
            for k in ("ise", "min_clearance", "tv_w", "n_avoid"):
                assert np.array_equal(cut.per_scenario[k][b], whole.per_scenario[k][b])
    # What decided it is read from quantities that only grow or shrink: the partial values bound the whole.
    m_cut, m_whole = cut.per_scenario, whole.per_scenario
    ok = np.isfinite(m_whole["tv_w"])  # (a case with a contact has no tracking metrics)
    assert ok.any() and np.all(m_cut["tv_w"][ok] <= m_whole["tv_w"][ok] + 1e-12)
    assert np.all(m_cut["n_avoid"] <= m_whole["n_avoid"])
    assert np.all(m_cut["min_clearance"] >= m_whole["min_clearance"] - 1e-12)
    rule = obj.stop_rule()
    assert (rule.allowed, rule.clearance, rule.below, rule.tv_w_rate) == (1, 0.12, 1, 0.05)


def test_the_clearance_test_counts_the_order_statistic_and_the_contacts_still_allowed():
    from smc_tune.sim import StopRule
    from smc_tune.sim.layout import Layout, Structure

    L = Layout(Structure(n_box=1, n_circle=0, sig="sign", invalid="ignore", avoidance=True, footprint="rect",
                         arc_terms=5))
    Z = np.zeros((L.n_state, 4))
    Z[L.si["clear_min"]] = [0.01, 0.5, 0.02, 0.5]  # one candidate, four cases: two came within 5 cm
    rule = StopRule(allowed=0, clearance=0.05, below=2)
    assert rule.decided(L, Z, 4).tolist() == [True]
    assert StopRule(allowed=0, clearance=0.05, below=3).decided(L, Z, 4).tolist() == [False]
    # One contact still allowed: a close case might end in that contact and leave the sample.
    assert StopRule(allowed=1, clearance=0.05, below=2).decided(L, Z, 4).tolist() == [False]
    Z[L.si["collided"], 1] = 1.0  # ... once it is used up, the two close cases decide it
    assert StopRule(allowed=1, clearance=0.05, below=2).decided(L, Z, 4).tolist() == [True]


def test_a_simulator_of_cases_runs_what_their_scenarios_plants_and_keys_give():
    """``Simulator.of_cases`` is the explicit constructor with the cases unzipped (``case_columns``): the same
    metrics to the bit."""
    from smc_tune.model.family import case_columns
    from smc_tune.sim import Simulator

    spec = FamilySpec(base="paper_circle", plant={"cmd_latency": [0.02, 0.05]},
                      start={"x": [-0.03, 0.03], "y": [0.0, 0.0], "psi": [0.0, 0.0]})
    cases = draw_cases(spec, 3, 3, load_profile("burger"), "f")
    cols = case_columns(cases)
    assert [c.key for c in cases] == cols["keys"] and len(set(cols["keys"])) == 3
    g = np.array([[1.0, 0.5, 1e-6, 0.01]])
    a = Simulator.of_cases(cases, seed=5).run(g).metrics["ise"]
    b = Simulator(cols["scenarios"], seed=5, plants=cols["plants"], keys=cols["keys"]).run(g).metrics["ise"]
    np.testing.assert_array_equal(a, b)


def test_a_scenarios_random_key_is_its_content_so_a_rename_changes_no_number(tmp_path):
    """``scenario_key`` hashes what a scenario is (not its name, description or file): the same path under
    another name gives the same key and the same ISE on the burger plant; another path another key."""
    from smc_tune.model.scenario import scenario_key
    from smc_tune.sim import SimConfig, simulate

    data = yaml.safe_load(open("studies/scenarios/line_free.yaml"))
    a, b = dict(data), dict(data, name="renamed", description="the same line under another name")
    pa, pb = tmp_path / "a.yaml", tmp_path / "sub" / "b.yaml"
    pb.parent.mkdir()
    pa.write_text(yaml.safe_dump(a))
    pb.write_text(yaml.safe_dump(b))
    sa, sb = load_scenario(str(pa)), load_scenario(str(pb))
    assert scenario_key(sa) == scenario_key(sb)
    g = np.array([[1.0, 0.5, 1e-6, 0.01]])
    cfg = SimConfig(plant=load_profile("burger"))
    ia, ib = (simulate(g, [s], config=cfg).metrics["ise"][0, 0] for s in (sa, sb))
    assert ia == ib
    moved = load_scenario(str(pa)).model_copy(update={"duration": sa.duration - 1.0})
    assert scenario_key(moved) != scenario_key(sa)


def test_a_part_runs_its_scenarios_on_its_own_profile_and_draws(tmp_path):
    """``draws: n`` gives n cases of each scenario, keyed ``draw_keys``; ``profile: P`` runs the part on P's
    plant (with the study's plant changes) and names the set-up in its label and case names."""
    from smc_tune.model.family import draw_keys

    p = _study(tmp_path, sets={"train": [{"family": "boxes", "n": 2, "seed": 1},
                                         {"scenarios": ["point_regulation"], "draws": 3},
                                         {"scenarios": ["point_regulation"], "profile": "gazebo", "draws": 2}]})
    st_ = load_study(p)
    (_, fam), (l1, burger), (l2, gz) = st_.sets["train"]
    assert l1 == "point_regulation" and l2 == "point_regulation on gazebo"
    assert [c.key for c in burger] == draw_keys(burger[0].scenario, 3) == [c.key for c in gz] + [burger[2].key]
    # (gazebo's snapshot scans take the study's rolling ones: a free case's LiDAR sees nothing)
    gazebo = replace(load_profile("gazebo"), scan_rolling=True)
    assert all(c.plant == st_.spec.plant() for c in burger) and all(c.plant == gazebo for c in gz)
    assert [c.scenario.name for c in gz] == ["point_regulation on gazebo", "point_regulation on gazebo #1"]
    bad = _study(tmp_path, sets={"train": {"scenarios": ["point_regulation"], "profile": "nope"}})
    with pytest.raises(InputError, match=r"sets.train.0.profile"):
        load_study(bad)
    layouts = _study(tmp_path, sets={"train": {"family": "boxes", "n": 2, "seed": 1, "profile": "gazebo"}})
    with pytest.raises(InputError, match=r"sets.train.0.profile: gazebo has snapshot scans .* obstacle-free"):
        load_study(layouts)
