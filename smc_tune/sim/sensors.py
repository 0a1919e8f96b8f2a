"""The sensors of the closed loop: message queues, odometry and the LiDAR's beams on the physics grid.

:func:`sensor_events` is the first part of a physics step (:mod:`.step`):
odometry is published on its period into its queue (arriving ``odom_latency``
later); the LiDAR takes the beams of this step (``scan_rolling``) or a
snapshot at a scan instant, and a finished scan is queued (arriving
``scan_latency`` later) unless it is dropped.  The helpers here (queues,
obstacle slots, the path view) are shared with the controller and the plant.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np

from ..model import rng
from ..model.lidar import (
    beam_features,
    beam_range,
    box_features,
    circle_features,
    combine_features,
    finish_features,
    sensor_pose,
    step_beams,
)
from ..runtime import pathref
from ..runtime.ops import NP
from ..runtime.records import BIG_RANGE
from .layout import BOX_FIELDS, CIRCLE_FIELDS, EPS_T, ODOM_PAYLOAD, SCAN_ACC, SCAN_PAYLOAD, Structure

__all__ = ["sensor_events"]


def obstacle_slots(S: Structure):
    """``(kind, index)`` of every obstacle slot, boxes first."""
    return [("box", i) for i in range(S.n_box)] + [("circle", i) for i in range(S.n_circle)]


def obstacle(P, kind, i):
    return P.boxes[i] if kind == "box" else P.circles[i]


def obstacle_radius(ops, ob, kind):
    return ob.rb if kind == "box" else ob.r


def step_counter(ops, c, n):
    """A counter of physics steps that wraps at ``n``: ``(c + 1) mod n`` and whether it wrapped."""
    c1 = c + 1.0
    wrap = c1 > n - 0.5
    return ops.where(wrap, 0.0, c1), wrap


def path_view(P, S: Structure):
    """The path numbers of a case (:mod:`smc_tune.runtime.pathref`), as the kernel's parameters."""
    return pathref.numbers(lambda n: getattr(P, f"pth_{n}"), S.path)


def with_path(ops, P, S: Structure, hd: list, vd: list | None, u, run_rate, at=None):
    """The closed form's ``hd`` (and ``vd``) replaced by the path's at parameter ``u`` where the case has one
    (``at``: :func:`~smc_tune.runtime.pathref.local` at ``u``, when the caller has it)."""
    pos, der, k = pathref.local(ops, path_view(P, S), u) if at is None else at
    on = P.is_path > 0.5
    hd = [ops.where(on, pos[0], hd[0]), ops.where(on, pos[1], hd[1])]
    if vd is not None:
        k = k * run_rate
        vd = [ops.where(on, der[0] * k, vd[0]), ops.where(on, der[1] * k, vd[1])]
    return hd, vd


def time_of(ops, P, st):
    return st["kp"] * P.dtp


def odometry_pose(st, S):
    if S.odometry:
        return st["xo"], st["yo"], st["co"], st["so"]
    return st["x"], st["y"], st["c"], st["s"]


def queue_push(ops, st: dict, new: dict, prefix: str, payload, values, t_arrive, q: int, when) -> None:
    """Shift a message into a queue (slot 0 newest) where ``when`` holds (``None``: always)."""

    def pick(a, b):
        return a if when is None else ops.where(when, a, b)

    for i in range(q - 1, 0, -1):
        for f in (*payload, "t"):
            new[f"{prefix}{f}{i}"] = pick(st[f"{prefix}{f}{i - 1}"], st[f"{prefix}{f}{i}"])
    for f, v in zip((*payload, "t"), (*values, t_arrive)):
        new[f"{prefix}{f}0"] = pick(v, st[f"{prefix}{f}0"])


def queue_in_order(ops, st: dict, prefix: str, t_arrive):
    """A message's arrival held back to its predecessor's (slot 0): a link that delivers in order."""
    return ops.fmax(t_arrive, st[f"{prefix}t0"])


def queue_newest(ops, st: dict, prefix: str, payload, q: int, t):
    """The newest message of a queue that has arrived by ``t`` (the oldest slot if none has)."""
    out = [st[f"{prefix}{f}{q - 1}"] for f in payload]
    for i in range(q - 2, -1, -1):
        arrived = st[f"{prefix}t{i}"] <= t + EPS_T
        out = [ops.where(arrived, st[f"{prefix}{f}{i}"], o) for f, o in zip(payload, out)]
    return out


# ---------------------------------------------------------------------------
# 1. Sensors
# ---------------------------------------------------------------------------

def scan_timing(ops, P, st):
    """``(step in rotation, rotation number)`` of the current physics step."""
    return st["ks"], st["rr"]


def rolling_window(ops, P, st):
    """The front-sector window of the beams taken in this physics step: ``L`` for the features.

    Beam ``j`` of a rotation is taken at ``j / n_beams`` of it; the beams of
    step ``i`` are ``ceil(i bps) .. ceil((i + 1) bps) - 1``.  Their bearings,
    ``j inc`` counter-clockwise from the heading, are clipped to the sector
    ``[-half, half]`` (a window never holds beams on both sides of the rear gap).
    """
    i, _ = scan_timing(ops, P, st)
    j0, j1 = step_beams(ops, i, P.bps)
    A, B = j0 * P.l_inc, j1 * P.l_inc
    front = A <= P.l_half
    back = B >= 360.0 - P.l_half
    lo = ops.where(front, A, ops.fmax(A, 360.0 - P.l_half) - 360.0)
    hi = ops.where(front, ops.fmin(B, P.l_half), B - 360.0)
    valid = ops.or_(front, back)
    return SimpleNamespace(inc=P.l_inc, lo=lo, hi=hi, valid=valid, rmin=P.l_rmin, rmax=P.l_rmax,
                           n_sector=P.l_nsector, j0=j0, j1=j1)


def snapshot_window(P, w):
    lo, hi = w
    return SimpleNamespace(inc=P.l_inc, lo=lo, hi=hi, valid=1.0, rmin=P.l_rmin, rmax=P.l_rmax,
                           n_sector=P.l_nsector)


def scan_now(ops, P, st, S):
    """Whether this physics step takes beams: every step when rolling, the scan instants otherwise."""
    if S.rolling:
        return st["kp"] >= 0.0
    return st["ks"] < 0.5


def obstacle_seen(ops, P, st, kind, i):
    """False only if no point of the obstacle is within the release distance of the sensor (plus noise).

    Then every beam that hits it reads farther than ``max(R_o, release)`` and
    the obstacle cannot change a decision of the ('ignore') rule.
    """
    sx, sy = sensor_pose(st["x"], st["y"], st["c"], st["s"], P.lidar_off)
    ob = obstacle(P, kind, i)
    dx, dy = sx - ob.cx, sy - ob.cy
    reach = ops.fmax(P.r_o, P.release) + obstacle_radius(ops, ob, kind) + P.reach_noise + 1e-6
    return dx * dx + dy * dy <= reach * reach


def in_wedge(ops, P, st, kind, i):
    """False only if no point of the obstacle lies in the wedge of this step's beams (rolling scans).

    The wedge runs from ``(wa_c, wa_s)`` (heading frame, carried in the state
    and turned by a constant each step) through its width; an obstacle whose
    bounding circle is beyond either edge cannot be hit by a beam of the step.
    """
    sx, sy = sensor_pose(st["x"], st["y"], st["c"], st["s"], P.lidar_off)
    ob = obstacle(P, kind, i)
    c, s = st["c"], st["s"]
    dx, dy = ob.cx - sx, ob.cy - sy
    vx, vy = c * dx + s * dy, -s * dx + c * dy
    ax, ay = st["wa_c"], st["wa_s"]
    bx, by = ax * P.wwid_c - ay * P.wwid_s, ay * P.wwid_c + ax * P.wwid_s
    rho = obstacle_radius(ops, ob, kind) + 1e-6
    return ops.and_(ax * vy - ay * vx >= -rho, vx * by - vy * bx >= -rho)


def obstacle_window_features(ops, P, st, S, kind, i, w=None):
    """Exact features ``(d, theta, blind, count)`` of one obstacle in this step's window (geometric query)."""
    sx, sy = sensor_pose(st["x"], st["y"], st["c"], st["s"], P.lidar_off)
    ob = obstacle(P, kind, i)
    L = rolling_window(ops, P, st) if S.rolling else snapshot_window(P, w)
    fn = box_features if kind == "box" else circle_features
    return fn(ops, sx, sy, st["c"], st["s"], ob, L)


FAR_FEATURES = (BIG_RANGE, 0.0, 0.0, 0.0)


def carry_names(S: Structure) -> tuple:
    """What one beam of :func:`raycast_beam` reads and passes on, in order."""
    names = ["d", "th", "b", "n", "dx", "dy", "j", "j1", "sx", "sy", "g", "sigma", "rmin", "rmax", "half", "inc",
             "rot_c", "rot_s", "n_beams"]
    for q, (kind, _) in enumerate(obstacle_slots(S)):
        names += [f"seen{q}"] + [f"o{q}_{f}" for f in (BOX_FIELDS if kind == "box" else CIRCLE_FIELDS)]
    return tuple(names)


def raycast_start(ops, P, st, S: Structure, seen, w=None) -> list:
    """The carry of the first beam of this step's window (see :func:`raycast_beam`)."""
    if S.rolling:
        L = rolling_window(ops, P, st)
        j0, j1 = L.j0, L.j1
    else:
        inc = S.beam_inc
        j0 = float(math.ceil(w[0] / inc - 1e-9))
        j1 = float(math.floor(w[1] / inc + 1e-9))
    sx, sy = sensor_pose(st["x"], st["y"], st["c"], st["s"], P.lidar_off)
    c, s = st["c"], st["s"]
    first = j0 * P.l_inc * (math.pi / 180.0)
    c0, s0 = ops.cos(first), ops.sin(first)
    _, r_no = scan_timing(ops, P, st)
    inc_rad = S.beam_inc * math.pi / 180.0
    v = {"d": BIG_RANGE, "th": 0.0, "b": 0.0, "n": 0.0, "dx": c * c0 - s * s0, "dy": s * c0 + c * s0,
         "j": j0, "j1": j1, "sx": sx, "sy": sy, "g": rng.mix(ops, P.h_noise, ops.fmax(r_no, 0.0), 13.0),
         "sigma": P.sigma, "rmin": P.l_rmin, "rmax": P.l_rmax, "half": P.l_half, "inc": P.l_inc,
         "rot_c": math.cos(inc_rad), "rot_s": math.sin(inc_rad), "n_beams": round(360.0 / S.beam_inc)}
    for q, (kind, i) in enumerate(obstacle_slots(S)):
        ob = obstacle(P, kind, i)
        v[f"seen{q}"] = ops.as_float(seen[q])
        for f in (BOX_FIELDS if kind == "box" else CIRCLE_FIELDS):
            v[f"o{q}_{f}"] = getattr(ob, f)
    return [v[n] for n in carry_names(S)]


def _beams(ops, v: dict, dx, dy, j, S: Structure):
    """Features ``(d, theta, blind, count)`` of beams along ``(dx, dy)`` with indices ``j`` in this step's
    window (scalars, or arrays of beams that broadcast with the carry ``v``): each the nearest hit over the
    obstacles flagged as seen, plus its range noise keyed on (seed, rollout key, scan, beam index)."""
    r = None
    for q, (kind, _) in enumerate(obstacle_slots(S)):
        fields = BOX_FIELDS[:6] if kind == "box" else CIRCLE_FIELDS
        ob = SimpleNamespace(**{f: v[f"o{q}_{f}"] for f in fields})
        rq = ops.where(v[f"seen{q}"] > 0.5, beam_range(ops, v["sx"], v["sy"], dx, dy, ob, kind), BIG_RANGE)
        r = rq if r is None else ops.fmin(r, rq)
    if r is None:
        r = dx * 0.0 + BIG_RANGE
    return _beam_features(ops, v, r, j)


def _beam_features(ops, v: dict, r, j):
    """Features of beams ``j`` with nearest noise-free ranges ``r``: the range noise keyed on (seed, rollout
    key, scan, beam index) added, the driver's validity test, the window."""
    ang = j * v["inc"]
    rel = ang - 360.0 * ops.as_float(ang > 180.0)
    inside = ops.and_(j <= v["j1"] + 0.5, ops.fabs(rel) <= v["half"] + 1e-9)
    index = j + v["n_beams"] * ops.as_float(j < 0.0)
    noise = v["sigma"] * rng.normal(ops, None, None, index, state=v["g"])
    return beam_features(ops, r, noise, rel, inside, SimpleNamespace(rmin=v["rmin"], rmax=v["rmax"]))


def raycast_beam(ops, carry: list, S: Structure) -> list:
    """Cast one beam of the window and pass on to the next (bearing one increment further)."""
    names = carry_names(S)
    v = dict(zip(names, carry))
    j = v["j"]
    d, th, b, n = combine_features(ops, (v["d"], v["th"], v["b"], v["n"]), _beams(ops, v, v["dx"], v["dy"], j, S))
    return beam_turn(ops, carry, S, dict(d=d, th=th, b=b, n=n))


def beam_may_hit(ops, carry: list, S: Structure) -> list:
    """Per obstacle slot: False only if this beam cannot meet it (not seen, or its ray passes its bounding
    circle by more than a micrometre), so that it reads a miss there whatever is cast."""
    v = dict(zip(carry_names(S), carry))
    out = []
    for q, (kind, _) in enumerate(obstacle_slots(S)):
        mx, my = v[f"o{q}_cx"] - v["sx"], v[f"o{q}_cy"] - v["sy"]
        rho = v[f"o{q}_rb" if kind == "box" else f"o{q}_r"] + 1e-6
        cross = v["dx"] * my - v["dy"] * mx
        ahead = v["dx"] * mx + v["dy"] * my
        out.append(ops.and_(v[f"seen{q}"] > 0.5, ops.and_(ops.fabs(cross) <= rho, ahead >= -rho)))
    return out


def beam_obstacle_range(ops, carry: list, S: Structure, q: int):
    """This beam's noise-free first-hit range on obstacle slot ``q`` (``BIG_RANGE``: it misses)."""
    v = dict(zip(carry_names(S), carry))
    kind = obstacle_slots(S)[q][0]
    fields = BOX_FIELDS[:6] if kind == "box" else CIRCLE_FIELDS
    ob = SimpleNamespace(**{f: v[f"o{q}_{f}"] for f in fields})
    return beam_range(ops, v["sx"], v["sy"], v["dx"], v["dy"], ob, kind)


def beam_own_features(ops, carry: list, S: Structure, r):
    """This beam's own features ``(d, theta, blind, count)`` given its nearest noise-free range ``r``; a miss
    (``r = BIG_RANGE``) leaves merged features as they are (:func:`~smc_tune.model.lidar.combine_features`)."""
    v = dict(zip(carry_names(S), carry))
    return _beam_features(ops, v, r, v["j"])


def beam_turn(ops, carry: list, S: Structure, feats: dict | None = None) -> list:
    """The carry passed on to the next beam: bearing one increment further (features ``feats``, or unchanged)."""
    names = carry_names(S)
    v = dict(zip(names, carry))
    v.update(feats or {})
    v.update(j=v["j"] + 1.0, dx=v["dx"] * v["rot_c"] - v["dy"] * v["rot_s"],
             dy=v["dy"] * v["rot_c"] + v["dx"] * v["rot_s"])
    return [v[k] for k in names]


def window_raycast(ops, P, st, S, seen, w=None):
    """Features ``(d, theta, blind, count)`` of this step's beams, cast one by one, with range noise.

    ``seen``: per obstacle slot, whether it may be within reach (the others
    read as misses).  The compiled engine runs :func:`raycast_beam` as a loop.
    """
    carry = raycast_start(ops, P, st, S, seen, w)
    if ops is NP:
        return _window_raycast_np(carry, S)
    for _ in range(S.beam_slots):
        carry = raycast_beam(ops, carry, S)
    return tuple(carry[:4])


def _window_raycast_np(carry: list, S: Structure):
    """:func:`raycast_beam` over the window's beams at once (numpy): the directions turned one increment at
    a time and the features merged beam by beam, as the loop does, so the result is the same to the last
    bit; only the ranges and the noise (:func:`_beams`) are computed for all beams in one array operation."""
    v = dict(zip(carry_names(S), carry))
    n = S.beam_slots
    dx, dy = [v["dx"]], [v["dy"]]
    for _ in range(n - 1):
        dx, dy = dx + [dx[-1] * v["rot_c"] - dy[-1] * v["rot_s"]], dy + [dy[-1] * v["rot_c"] + dx[-1] * v["rot_s"]]
    shape = (n,) + np.shape(v["sx"])
    j = v["j"] + np.arange(n, dtype=float).reshape((n,) + (1,) * (len(shape) - 1))
    feats = [np.broadcast_to(f, shape) for f in _beams(NP, v, np.broadcast_to(np.array(dx), shape),
                                                      np.broadcast_to(np.array(dy), shape), j, S)]
    acc = (v["d"], v["th"], v["b"], v["n"])
    for k in range(n):
        acc = combine_features(NP, acc, tuple(f[k] for f in feats))
    return acc


def scan_publish_now(ops, P, st, S: Structure):
    """Whether a scan is finished at this step: a rotation ends (rolling) or a snapshot is taken."""
    if S.rolling:
        # Rotation r - 1 ends as rotation r begins; rotation -1 began before t = 0 and is never published.
        return ops.and_(st["ks"] < 0.5, st["rr"] > 0.5)
    return st["ks"] < 0.5


def scan_publish(ops, P, st: dict, S: Structure, window_feats) -> dict:
    """Queue the finished scan (arriving ``scan_latency`` later) unless it is dropped.

    Call it only where :func:`scan_publish_now` holds.
    """
    new = dict(st)
    t = time_of(ops, P, st)
    _, r = scan_timing(ops, P, st)
    if S.rolling:
        done = finish_features(ops, tuple(st[k] for k in SCAN_ACC), _sector(P), st["x"])
        number = r - 1.0
    else:
        done = finish_features(ops, window_feats, _sector(P), st["x"])
        number = r
    keep = rng.uniform(ops, P.h_drop, ops.fmax(number, 0.0)) >= P.drop if S.drop else None
    arrive = t + P.scan_lat
    if S.lat_jitter:
        jitter = P.scan_jit * rng.uniform(ops, P.h_scan_lat, ops.fmax(number, 0.0))
        arrive = queue_in_order(ops, st, "sq_", arrive + jitter)
    queue_push(ops, st, new, "sq_", SCAN_PAYLOAD, done, arrive, S.q_scan, keep)
    return new


def odometry_publish(ops, P, st: dict, S: Structure) -> dict:
    """Odometry is published every ``n_odom`` steps, arriving ``odom_latency`` later."""
    new = dict(st)
    pub = st["ko"] < 0.5
    queue_push(ops, st, new, "oq_", ODOM_PAYLOAD, odometry_pose(st, S), time_of(ops, P, st) + P.odom_lat,
          S.q_odom, pub)
    return new


def scan_accumulate(ops, P, st: dict, S: Structure, window_feats) -> dict:
    """(Rolling scans) the beams of this step added to the scan under way, which starts afresh at its first step."""
    if not (S.avoidance and S.rolling):
        return st
    new = dict(st)
    boundary = st["ks"] < 0.5
    base = [ops.where(boundary, v0, st[k]) for k, v0 in zip(SCAN_ACC, FAR_FEATURES)]
    for k, v in zip(SCAN_ACC, combine_features(ops, tuple(base), window_feats)):
        new[k] = v
    return new


def sensor_events(ops, P, st: dict, S: Structure, window_feats) -> dict:
    """Odometry and LiDAR at this physics step, everything computed.

    ``window_feats``: the combined features ``(d, theta, blind, count)`` of the
    beams taken in this step (geometric or cast).  The compiled engine calls
    :func:`scan_publish` under a switch.
    """
    if S.avoidance:
        pub = scan_publish_now(ops, P, st, S)
        published = scan_publish(ops, P, st, S, window_feats)
        st = {k: (ops.where(pub, published[k], v) if k.startswith("sq_") else v) for k, v in st.items()}
    return scan_accumulate(ops, P, odometry_publish(ops, P, st, S), S, window_feats)


def _sector(P):
    return SimpleNamespace(n_sector=P.l_nsector)
