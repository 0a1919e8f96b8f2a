"""The avoidance rule's variants and the collision geometry (issue: the literal rule collides)."""

import math
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from smc_tune.model.geometry import Box, footprint_clearance
from smc_tune.runtime.controller import SMCController
from smc_tune.runtime.ops import NP
from smc_tune.runtime.records import AvoidanceSettings, ControllerSettings

FP = SimpleNamespace(radius=0.105, hl=0.069, hw=0.089, off=-0.032)


def _box_ns(b: Box):
    return SimpleNamespace(cx=b.center[0], cy=b.center[1], hx=b.size[0] / 2, hy=b.size[1] / 2,
                           c=math.cos(b.yaw), s=math.sin(b.yaw))


def _robot_corners(x, y, psi):
    c, s = math.cos(psi), math.sin(psi)
    cx, cy = x + FP.off * c, y + FP.off * s
    return np.array([[cx + a * FP.hl * c - b * FP.hw * s, cy + a * FP.hl * s + b * FP.hw * c]
                     for a, b in ((1, 1), (-1, 1), (-1, -1), (1, -1))])


def _seg_dist(p, a, b):
    ab, ap = b - a, p - a
    t = np.clip(ap @ ab / (ab @ ab), 0.0, 1.0)
    return float(np.linalg.norm(ap - t * ab))


def _polygon_distance(P, Q):
    """Independent reference: min over all vertex-edge pairs (valid for separated convex polygons)."""
    d = math.inf
    for A, B in ((P, Q), (Q, P)):
        for p in A:
            for i in range(len(B)):
                d = min(d, _seg_dist(p, B[i], B[(i + 1) % len(B)]))
    return d


def _separated(P, Q):
    """Separating-axis test for convex polygons."""
    for poly in (P, Q):
        for i in range(len(poly)):
            e = poly[(i + 1) % len(poly)] - poly[i]
            n = np.array([-e[1], e[0]])
            if (P @ n).max() < (Q @ n).min() or (Q @ n).max() < (P @ n).min():
                return True
    return False


@pytest.mark.parametrize("psi,box,expected", [
    (0.0, Box((0.3, 0.0)), 0.3 - 0.05 - (0.069 - 0.032)),             # face to face
    (0.0, Box((0.3, 0.0), yaw=math.pi / 4), 0.3 - 0.05 * math.sqrt(2) - 0.037),  # corner to face
    (math.pi / 2, Box((0.3, 0.0)), 0.3 - 0.05 - 0.089),               # robot turned: its side
    (0.0, Box((0.3, 0.3)), math.hypot(0.25 - 0.037, 0.25 - 0.089)),   # corner to corner
    (0.0, Box((0.06, 0.0)), -(0.037 - 0.01)),                         # overlap: depth of a corner
])
def test_rectangle_footprint_against_boxes(psi, box, expected):
    d = footprint_clearance(NP, FP, 0.0, 0.0, math.cos(psi), math.sin(psi), _box_ns(box), "box", "rect")
    assert d == pytest.approx(expected, abs=1e-12)


@given(bx=st.floats(-0.6, 0.6), by=st.floats(-0.6, 0.6), yaw=st.floats(0, math.pi),
       psi=st.floats(-math.pi, math.pi), w=st.floats(0.02, 0.5), h=st.floats(0.02, 0.5))
@settings(max_examples=300, deadline=None)
def test_rectangle_clearance_matches_a_brute_force_reference(bx, by, yaw, psi, w, h):
    box = Box((bx, by), (w, h), yaw)
    R = _robot_corners(0.0, 0.0, psi)
    Q = box.corners()
    d = footprint_clearance(NP, FP, 0.0, 0.0, math.cos(psi), math.sin(psi), _box_ns(box), "box", "rect")
    if _separated(R, Q):
        assert d == pytest.approx(_polygon_distance(R, Q), abs=1e-12)
    else:
        # Overlapping: negative unless the rectangles cross without a vertex inside the
        # other (impossible at the first contact, which always is vertex to edge).
        corner_inside = any(np.all(np.abs((q - box.center) @ np.array(
            [[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]])) < np.array([w, h]) / 2)
            for q in R)
        assume(corner_inside or d <= 0)
        assert d <= 1e-12


def test_circle_footprint_against_a_box_and_a_circle():
    d = footprint_clearance(NP, FP, 0, 0, 1.0, 0.0, _box_ns(Box((0.3, 0.0))), "box", "circle")
    assert d == pytest.approx(0.3 - 0.05 - 0.105)
    circ = SimpleNamespace(cx=0.0, cy=0.5, r=0.1)
    assert footprint_clearance(NP, FP, 0, 0, 1.0, 0.0, circ, "circle", "circle") == pytest.approx(0.295)
    assert footprint_clearance(NP, FP, 0, 0, 1.0, 0.0, circ, "circle", "rect") == pytest.approx(0.5 - 0.089 - 0.1)


# -- switching against hand-built scans ------------------------------------------------------

def _scan(**beams):
    r = np.zeros(360)
    for deg, val in beams.items():
        r[int(deg.strip("b"))] = val
    return r


def _controller(**av):
    return SMCController([1.0, 0.5, 0.0, 0.0],
                         ControllerSettings(avoidance=AvoidanceSettings(**av)),
                         reference=lambda t: ((1.0, 0.0), (0.0, 0.0)))


def _run(ctrl, scans, dt=0.1):
    out = []
    for k, sc in enumerate(scans):
        u, w = ctrl.step(k * dt, (0.0, 0.0, 0.0), sc)
        out.append((ctrl.avoiding, u, w))
    return out


def test_literal_rule_follows_r_o_exactly():
    out = _run(_controller(), [_scan(b0=0.151), _scan(b0=0.149), _scan(b0=0.151)])
    assert [o[0] for o in out] == [False, True, False]
    assert out[1][1:] == pytest.approx((0.05, 0.5))


def test_hysteresis_holds_until_the_release_distance():
    out = _run(_controller(release=0.3),
               [_scan(b0=0.14), _scan(b0=0.2), _scan(b0=0.29), _scan(b0=0.31), _scan(b0=0.2)])
    assert [o[0] for o in out] == [True, True, True, False, False]


def test_hold_time_keeps_the_episode_going():
    clear = _scan(b0=1.0)
    out = _run(_controller(hold_time=0.25), [_scan(b0=0.1 + 0.03), clear, clear, clear, clear])
    # Entered at t = 0; held at 0.1 and 0.2 s (t_in < 0.25), released at 0.3 s.
    assert [o[0] for o in out] == [True, True, True, False, False]


def test_turn_away_follows_the_obstacle_side():
    left = _run(_controller(turn="away"), [_scan(b30=0.13)])[0]   # obstacle on the left
    right = _run(_controller(turn="away"), [_scan(b330=0.13)])[0]  # on the right
    assert left[0] and right[0]
    assert left[2] == pytest.approx(-0.5) and right[2] == pytest.approx(0.5)
    # The literal rule always turns left.
    assert _run(_controller(), [_scan(b330=0.13)])[0][2] == pytest.approx(0.5)
    # Chosen at the start of an episode and held.
    seq = _run(_controller(turn="away"), [_scan(b30=0.13), _scan(b330=0.13)])
    assert seq[1][2] == pytest.approx(-0.5)


def test_invalid_returns_as_the_setting_says():
    blind = _scan(b0=0.0, b1=0.5)  # beam 0 too close: published as 0.0
    ign = _run(_controller(invalid="ignore"), [blind])[0]
    close = _run(_controller(invalid="too_close"), [blind])[0]
    assert not ign[0] and close[0]
    # A scan with no returns at all: 'too_close' avoids forever, 'ignore' never.
    empty = np.zeros(360)
    assert not _run(_controller(), [empty])[0][0]
    assert _run(_controller(invalid="too_close"), [empty])[0][0]


def test_sector_width_is_a_setting():
    side = _scan(b80=0.1 + 0.02)
    assert _run(_controller(), [side])[0][0]
    assert not _run(_controller(sector_deg=120), [side])[0][0]


def test_rule_parameters_can_vary_per_rollout():
    from smc_tune.sim import SimConfig, simulate

    G = np.tile([1.0, 0.5, 1e-6, 0.01], (2, 1))
    r = simulate(G, ["paper_circle"], overrides={"r_o": [0.15, 0.3]}, config=SimConfig())
    assert r.metrics["collided"][0, 0] == 1.0   # the literal rule: contact with box 1
    assert r.metrics["collided"][1, 0] == 0.0   # R_o = 0.3 m clears both boxes
    assert r.metrics["min_clearance"][1, 0] > 0
    from smc_tune.errors import InputError
    with pytest.raises(InputError, match="unknown tunable"):
        simulate(G, ["paper_circle"], overrides={"colour": [1, 2]}, config=SimConfig())


def test_tuned_rule_keeps_a_positive_clearance_from_both_boxes():
    # Tuning the rule beside the gains (CMA-ES, a small budget) gives a collision-free paper run.
    from smc_tune.sim import SimConfig, simulate
    from smc_tune.tuning.objective import CostSpec, Objective
    from smc_tune.tuning.optimize import minimize
    from smc_tune.tuning.space import SearchSpace

    sp = SearchSpace({"lambda_p": (0.05, 20.0), "lambda_i": (0.005, 10.0), "lambda_d": (1e-7, 1.0),
                      "k": (1e-4, 0.5), "r_o": (0.12, 0.5), "w_avoid": (0.2, 2.84)}, 0.05)
    obj = Objective(sp, ["paper_circle"], spec=CostSpec(min_clearance=0.01))
    y0 = np.r_[np.log([1.0, 0.5, 1e-6, 0.01]), sp.to_y([1, 1, 1, 1, 0.15, 0.5])[4:]]
    res = minimize(obj, y0, "cma-es", budget=300, seed=0, options={"popsize": 10})
    assert res.feasible
    x = res.x
    r = simulate([[x["lambda_p"], x["lambda_i"], x["lambda_d"], x["k"]]], ["paper_circle"],
                 overrides={"r_o": [x["r_o"]], "w_avoid": [x["w_avoid"]]}, engine="numpy", traces=True, config=SimConfig())
    assert r.metrics["collided"][0, 0] == 0.0
    # Both boxes: the clearance to each, from the traces of the footprint.
    from smc_tune.model.scenario import load_scenario
    boxes = load_scenario("paper_circle").obstacle_list()
    tr = {k: v[0, 0] for k, v in r.traces.items()}
    for b in boxes:
        d = [footprint_clearance(NP, FP, tr["x"][i], tr["y"][i], tr["c"][i], tr["s"][i], _box_ns(b), "box",
                                 "rect") for i in range(len(tr["t"]))]
        assert min(d) > 0.0


# -- the barrier filter (style: filter) -----------------------------------------------------------------------

def _filter(d, bearing=0, gamma=1.0, r_o=0.3, turn="left", v_ref=(0.15, 0.0)):
    """One step of the filter, the robot at the origin heading +x, the reference 1 m ahead and moving at
    ``v_ref``, one return at ``d`` and ``bearing`` [deg]; ``(u, w, avoiding, the law's unfiltered (u, w))``."""
    av = dict(style="filter", r_o=r_o, release=1.0, gamma=gamma, turn=turn, sector_deg=360.0)
    ref = lambda t: ((1.0, 0.0), v_ref)  # noqa: E731
    ctrl = SMCController([1.0, 0.5, 0.0, 0.0], ControllerSettings(avoidance=AvoidanceSettings(**av)), reference=ref)
    free = SMCController([1.0, 0.5, 0.0, 0.0], ControllerSettings(avoidance=AvoidanceSettings(enabled=False)),
                         reference=ref)
    scan = _scan(**{f"b{bearing % 360}": d})
    u, w = ctrl.step(0.0, (0.0, 0.0, 0.0), scan)
    return u, w, ctrl.avoiding, free.step(0.0, (0.0, 0.0, 0.0), scan)


@pytest.mark.parametrize("d", [0.35, 0.5, 0.8])
def test_the_filter_lets_the_tracked_point_close_no_faster_than_the_barrier_allows(d):
    # Straight at a return dead ahead the law asks 0.15 + 0.5 * 0.9 m/s of the tracked point (clipped to 0.22 on u);
    # the filter allows gamma (d - R_o) towards it and gives the rest to a slide to the left: v_y = a w.
    u, w, on, (u0, w0) = _filter(d)
    allowed = 1.0 * (d - 0.3)
    asked = 0.15 + 0.5 * 0.9
    assert on and u == pytest.approx(min(allowed, 0.22)) and w0 == pytest.approx(0.0)
    assert w == pytest.approx(min((asked - allowed) / 0.1, 2.84))


def test_the_filter_leaves_the_law_alone_where_the_barrier_is_not_reached():
    u, w, on, (u0, w0) = _filter(1.5)  # beyond the release distance, its horizon
    assert not on and (u, w) == pytest.approx((u0, w0))
    u, w, on, (u0, w0) = _filter(0.6, bearing=180)  # behind the robot: the law moves away from it
    assert not on and (u, w) == pytest.approx((u0, w0))


def test_the_filter_slides_away_from_the_side_of_the_return():
    assert _filter(0.5, bearing=10, turn="away")[1] < 0 < _filter(0.5, bearing=-10, turn="away")[1]
    assert _filter(0.5, bearing=10, turn="left")[1] > 0


def test_a_pause_in_the_filters_action_shorter_than_hold_time_is_the_same_episode():
    av = AvoidanceSettings(style="filter", r_o=0.3, release=1.0, gamma=1.0, sector_deg=360.0, hold_time=0.25)
    ctrl = SMCController([1.0, 0.5, 0.0, 0.0], ControllerSettings(avoidance=av),
                         reference=lambda t: ((1.0, 0.0), (0.15, 0.0)))
    out = _run(ctrl, [_scan(b0=0.35)] + [_scan(b0=1.5)] * 4)
    # It acts at t = 0; the return is past the release distance from 0.1 s; the episode holds at 0.1 and 0.2 s.
    assert [o[0] for o in out] == [True, True, True, False, False]


# -- the detour (style: detour) -------------------------------------------------------------------------------

def _detour_step(q, turn="left", offset=0.05, feat=(9.9, 0.0, 0.0), v=(0.1, 0.0), e=(0.0, 0.0)):
    """One control period of the law with a remembered return at ``q`` (relative to the reference), the robot
    heading +x with its tracked point ``e`` behind the reference, the reference moving at ``v``; the keep-out
    disk's radius r_o + offset = 0.2 m; the new memory."""
    from smc_tune.runtime.law import law_memory, law_params, law_update
    from smc_tune.runtime.ops import NP
    from smc_tune.runtime.records import Gains

    s = ControllerSettings(avoidance=AvoidanceSettings(style="detour", r_o=0.15, release=0.3, offset=offset,
                                                        offset_time=0.01, turn=turn))
    mem = law_memory()
    mem.update(have=np.float64(1.0), orx=np.float64(q[0]), ory=np.float64(q[1]))
    P = law_params(Gains(1.0, 0.5, 1e-6, 0.01), s)
    _, _, new, _ = law_update(NP, P, mem, e, v, (1.0, 0.0), 0.1, feat)
    return new


@pytest.mark.parametrize("ahead", [0.0, 0.05, 0.15, 0.19])
def test_the_detour_moves_the_reference_to_the_keep_out_disks_edge(ahead):
    # The return `ahead` m ahead of the reference on the path; after one period (the reference 1 cm on) the moved
    # reference is on the disk's edge beside the path: sqrt(R^2 - along^2) to the left (lag 1: offset_time < T).
    new = _detour_step((ahead + 0.01, 0.0))
    along = ahead
    assert new["ofx"] == pytest.approx(0.0, abs=1e-12)
    assert new["ofy"] == pytest.approx(np.sqrt(0.2 ** 2 - along ** 2), rel=1e-9)
    assert new["mode"] == 1.0 and new["orx"] == pytest.approx(ahead)


def test_the_detour_leaves_the_reference_alone_outside_the_disk_and_before_any_return():
    assert _detour_step((0.26, 0.0))["ofy"] == 0.0          # 25 cm ahead: outside a 20 cm disk
    assert _detour_step((-0.30, 0.0))["ofy"] == 0.0         # passed
    from smc_tune.runtime.law import law_memory
    assert law_memory()["have"] == 0.0                      # nothing seen yet: no disk at all


def test_the_detour_goes_away_from_the_side_of_the_path_the_return_is_on():
    # A return 3 cm left of the path: away goes right, by what puts the reference on the disk's edge
    # (lateral -3 cm from the centre, so the edge is sqrt(R^2 - along^2) - 0.03 m to the right of the path).
    right = _detour_step((0.06, 0.03), turn="away")
    assert right["turn_dir"] == -1.0
    assert right["ofy"] == pytest.approx(-(np.sqrt(0.2 ** 2 - 0.05 ** 2) - 0.03), rel=1e-9)
    left = _detour_step((0.06, 0.03), turn="left")
    assert left["ofy"] == pytest.approx(np.sqrt(0.2 ** 2 - 0.05 ** 2) + 0.03, rel=1e-9)


def test_a_return_seen_within_release_is_remembered_relative_to_the_reference():
    # Seen at 0.25 m dead ahead of the robot (whose tracked point is a = 0.1 m ahead, on the reference): 0.15 m
    # ahead of the reference.
    new = _detour_step((0.0, 0.0), feat=(0.25, 0.0, 0.0))
    assert (new["orx"], new["ory"]) == pytest.approx((0.15, 0.0))


def test_from_afar_the_detour_tracks_the_disks_tangent_point():
    # The tracked point 1 m behind the reference on the path, the remembered return 0.5 m ahead of the tracked
    # point: the line of sight crosses the disk (radius 0.2), so the target is the tangent point seen from h:
    # at sqrt(0.5^2 - 0.2^2) along the direction turned left by asin(0.2 / 0.5).  The move is target - e.
    new = _detour_step((-0.5 + 0.01, 0.0), e=(1.0, 0.0))
    tl, a = np.sqrt(0.5 ** 2 - 0.2 ** 2), np.arcsin(0.2 / 0.5)
    assert new["ofx"] == pytest.approx(tl * np.cos(a) - 1.0, rel=1e-9)
    assert new["ofy"] == pytest.approx(tl * np.sin(a), rel=1e-9)
    assert new["mode"] == 1.0
    # Away from the return's side: it lies 2 cm left of the line of sight, so the robot passes it on the right.
    right = _detour_step((-0.5 + 0.01, 0.02), e=(1.0, 0.0), turn="away")
    assert right["turn_dir"] == -1.0 and right["ofy"] < 0.0
