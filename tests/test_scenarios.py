import math

import numpy as np
import pytest

from smc_tune.errors import InputError
from smc_tune.model.scenario import list_scenarios, load_scenario, scenario_from_dict
from smc_tune.sim import SimConfig, simulate
from smc_tune.tuning.baseline import paper_gains


def test_shipped_scenarios_load():
    names = list_scenarios()
    for required in ("paper_circle", "paper_circle_free", "figure_eight", "line_obstacle",
                     "point_regulation", "random_obstacles"):
        assert required in names
        assert load_scenario(required).name == required


def test_paper_circle_reference_and_start():
    sc = load_scenario("paper_circle")
    hd, vd = sc.reference_at(np.array([0.0, 5 * np.pi]))
    np.testing.assert_allclose(hd[:, 0], [1.0, 0.5])
    np.testing.assert_allclose(hd[:, 1], [0.5, 1.0], atol=1e-12)  # a quarter turn at t = 5 pi s
    np.testing.assert_allclose(vd[:, 0], [0.0, 0.05], atol=1e-12)
    # x-error at the start is 0.9 m with a = 0.1 (Fig. 7).
    assert hd[0, 0] - (sc.start.x + 0.1) == pytest.approx(0.9)


def test_schema_rejects_unknown_keys_and_bad_values(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nduration: 10\nreference: {kind: circle, radius: 0.5}\ncolour: red\n")
    with pytest.raises(InputError, match=r"bad.yaml:4: colour: unknown key"):
        load_scenario(bad)
    bad.write_text("name: x\nduration: 10\nreference: {kind: circle, radius: -0.5}\n")
    with pytest.raises(InputError, match=r"reference.radius"):
        load_scenario(bad)
    bad.write_text("name: x\nduration: 10\nreference: {kind: spiral}\n")
    with pytest.raises(InputError, match=r"reference"):
        load_scenario(bad)
    bad.write_text("name: x\nduration: 10\nreference: {kind: point, position: [0, 0]}\n"
                   "obstacles:\n  - {kind: box, center: [1, 0], size: [0.1, 0]}\n")
    with pytest.raises(InputError, match=r"obstacles.0.size"):
        load_scenario(bad)
    with pytest.raises(InputError, match="file not found"):
        load_scenario(tmp_path / "missing.yaml")
    with pytest.raises(InputError, match="unknown scenario"):
        load_scenario("no_such_scenario")


def test_random_obstacles_come_from_the_seed():
    d = {"name": "r", "duration": 90, "reference": {"kind": "circle", "center": [0.5, 0.5], "radius": 0.5},
         "random_obstacles": {"count": 3, "seed": 11}}
    a = scenario_from_dict(d).obstacle_list()
    b = scenario_from_dict(d).obstacle_list()
    c = scenario_from_dict({**d, "random_obstacles": {"count": 3, "seed": 12}}).obstacle_list()
    assert a == b and a != c and len(a) == 3


@pytest.fixture(scope="module")
def paper_run():
    # The paper's reading: the ideal plant (the default of SimConfig).
    return simulate([paper_gains()], ["paper_circle", "paper_circle_free"], traces=True, config=SimConfig())


def test_paper_obstacles_are_met_when_the_paper_says(paper_run):
    sc = load_scenario("paper_circle")
    # The reference passes each box at its polar angle / omega: 19-31 s and 57-66 s in the paper.
    times = sorted(math.atan2(b.center[1] - 0.5, b.center[0] - 0.5) % (2 * math.pi) / 0.1
                   for b in sc.obstacle_list())
    assert 19 < times[0] < 22 and 57 < times[1] < 62
    tr = paper_run.traces
    t, mode = tr["t"][0, 0], tr["mode"][0, 0]
    starts = t[np.flatnonzero(np.diff(mode) > 0.5) + 1]
    assert np.any((starts > 18) & (starts < 22))   # the rule meets obstacle 1 when the paper says


def test_paper_gains_track_like_section_4(paper_run):
    tr = paper_run.traces
    t = tr["t"][0, 0]
    e = np.hypot(tr["ex"][0, 0], tr["ey"][0, 0])
    assert abs(tr["ex"][0, 0][0]) == pytest.approx(0.9)        # Fig. 7: x-error starts at 0.9 m
    aligned = (t >= 9) & (t < 19)
    assert e[aligned].max() < 0.05                             # section 5: within 0.05 m
    w = tr["w"][0, 0][aligned]
    assert 0.1 <= np.median(w) <= 0.15                         # Fig. 6: 0.1-0.15 rad/s
    # Without the boxes the law keeps the tracked point within 0.05 m of the circle.
    e_free = np.hypot(tr["ex"][0, 1], tr["ey"][0, 1])
    assert e_free[t >= 9].max() < 0.05


def test_a_contact_stops_the_robot_where_it_touched(paper_run):
    m = paper_run.row(0, 0)
    tr = paper_run.traces
    t = tr["t"][0, 0]
    after = t > m["collision_time"]
    assert np.all(tr["x"][0, 0][after] == m["collision_x"]) and np.all(tr["y"][0, 0][after] == m["collision_y"])
    assert np.isnan(m["ise"]) and np.isnan(m["chattering"])  # a contact, not a tracking score


def test_the_literal_rule_collides_in_the_faithful_model(paper_run):
    # A finding, kept visible: with the LDS-01's 0.12 m blind zone and R_o = 0.15 m the
    # literal rule turns too slowly and the footprint touches the first box at ~20-22 s.
    m = paper_run.row(0, 0)
    assert m["collided"] == 1.0
    assert 19.5 < m["collision_time"] < 22.5
    assert m["min_clearance"] < 0


@pytest.mark.parametrize("name", list_scenarios())
def test_every_shipped_scenario_starts_off_its_reference_and_tests_the_law(name):
    sc = load_scenario(name)
    hd, _ = sc.reference_at(0.0)
    a = 0.1
    e0 = math.hypot(hd[0] - (sc.start.x + a * math.cos(sc.start.psi)), hd[1] - (sc.start.y + a * math.sin(sc.start.psi)))
    assert e0 >= 0.25
    m = simulate([paper_gains()], [sc], config=SimConfig()).row()
    # The initial error alone, decaying at the law's rate li/lp = 0.5 1/s, costs about e0^2 / (2 * 0.5).
    assert m["collided"] == 1.0 or m["ise"] > 0.3 * e0 ** 2


@pytest.mark.parametrize("name,ok", [("x" * 97, False), ("a/b", False), ("tab\there", False), ("my_path", True),
                                     ("circle_boxes[1:0]", True)])
def test_a_scenario_name_is_a_file_name_of_bounded_length(name, ok):
    """Names become file names (traces, bags): no separator or control character, 96 characters at most (a
    family member adds its "[seed:index]" to a family name of 64)."""
    from smc_tune.errors import InputError
    from smc_tune.model.scenario import load_scenario, scenario_from_dict

    d = dict(load_scenario("paper_circle").model_dump(mode="json"), name=name)
    if ok:
        assert scenario_from_dict(d).name == name
    else:
        with pytest.raises(InputError, match="name"):
            scenario_from_dict(d)
