"""One physics step of the closed loop, written once for every engine.

One **physics step** at ``t = kp * dt_physics`` is, in this order:

1. :func:`~smc_tune.sim.sensors.sensor_events`: odometry and the LiDAR publish
   into their queues (:mod:`.sensors`);
2. :func:`control_event` at a control instant: the law reads the newest
   odometry and scan that have arrived by ``t + jitter`` and queues its
   command, truncated and clipped as the firmware does, to arrive
   ``cmd_latency`` later;
3. :func:`plant_step`: the wheels take the newest command that has arrived,
   through their lag; contact is checked at the true pose (the rollout stops
   where it touched); the metrics of the instant are accumulated; the true pose
   moves with the true wheel radii, track and slip, the odometry with the
   nominal ones.

The vectors a step reads and writes are laid out by :mod:`.layout`.  The
engines (:mod:`.engines`) evaluate these on numpy arrays (reference) or compile
them to C, running the expensive parts (the law, each obstacle's scan window
and clearance) only where they can change something.
"""

from __future__ import annotations

import numpy as np

from ..model import rng
from ..model.geometry import footprint_clearance
from ..model.lidar import combine_features
from ..model.robot import integrate_arc, wheel_speeds
from ..runtime import pathref
from ..runtime.law import LAW_MEMORY, law_update, reference_rate, reference_runs, settled
from ..runtime.ops import NP
from ..runtime.records import BIG_RANGE
from .layout import (CLEARANCE_CAP, CMD_PAYLOAD, CONTOUR_NEWTON, CONTOUR_STEP, DETOUR_FAR, ODOM_PAYLOAD, REJOIN_RADIUS, SCAN_PAYLOAD,
                     W_RESOLUTION, Structure)
from .sensors import (FAR_FEATURES, obstacle, obstacle_radius, obstacle_slots, obstacle_window_features, odometry_pose,
                      path_view, queue_in_order, queue_newest, queue_push, scan_now, sensor_events, step_counter,
                      time_of, window_raycast, with_path)

__all__ = ["control_event", "plant_step", "physics_step"]


# ---------------------------------------------------------------------------
# 2. The controller
# ---------------------------------------------------------------------------

def control_now(ops, P, st):
    """Whether this physics step is a control instant (and the rollout still runs)."""
    return st["kc"] < 0.5


def control_event(ops, P, st: dict, S: Structure, trace: dict | None = None, scan=None) -> dict:
    """The law at a control instant: read the newest messages, queue the command.

    ``scan``: features to use instead of the scan queue (the smooth gradient surrogate).
    """
    new = dict(st)
    t = time_of(ops, P, st)
    k = st["kk"]
    new["kk"] = k + 1.0
    if S.jitter:
        j = P.jitter * rng.uniform(ops, P.h_jitter, k)
        tau = t + j
    else:
        j, tau = 0.0, t
    xo, yo, co, so = queue_newest(ops, st, "oq_", ODOM_PAYLOAD, S.q_odom, tau)
    feat = scan if scan is not None else tuple(queue_newest(ops, st, "sq_", SCAN_PAYLOAD, S.q_scan, tau))
    # The reference at tau on its own clock (t less the time it lost waiting): the oscillators hold it
    # there (turned by w j under jitter, at the clock's rate); it moves at that rate.
    if S.wait:
        rate = reference_rate(ops, P, reference_runs(ops, P, st["t_wait"], st["mode"]))
        t_ref = tau - st["t_lost"] - (1.0 - rate) * j
    else:
        rate, t_ref = None, tau
    hd, vd = [], []
    for ax in "xy":
        C, S_ = st[f"C_{ax}"], st[f"S_{ax}"]
        if S.jitter:
            wj = getattr(P, f"w_{ax}") * j * (rate if S.wait else 1.0)
            cj, sj = ops.cos(wj), ops.sin(wj)
            C, S_ = C * cj - S_ * sj, S_ * cj + C * sj
        hd.append(getattr(P, f"p0_{ax}") + getattr(P, f"v_{ax}") * t_ref + getattr(P, f"A_{ax}") * C)
        v = getattr(P, f"v_{ax}") - getattr(P, f"Aw_{ax}") * S_
        vd.append(rate * v if S.wait else v)
    if S.path:  # a path reference: its parameter moved on by the jitter at the clock's rate
        run = rate if S.wait else 1.0
        u_tau = st["ru"] + j * pathref.rate(ops, path_view(P, S), st["ru"]) * run if S.jitter else st["ru"]
        hd, vd = with_path(ops, P, S, hd, vd, u_tau, run)
    ex, ey = hd[0] - (xo + P.a * co), hd[1] - (yo + P.a * so)
    if S.jitter:
        dt = ops.where(k < 0.5, P.dt, tau - st["t_prev"])
        inv_dt = None  # the law divides by dt
    else:
        dt, inv_dt = P.dt, P.inv_dt
    mem = {n: st[n] for n in LAW_MEMORY}
    u_cmd, w_cmd, mem_new, info = law_update(
        ops, P, mem, (ex, ey), (vd[0], vd[1]), (co, so), dt, feat,
        sig=S.sig, invalid=S.invalid, avoidance=S.avoidance, inv_dt=inv_dt,
        blend=S.blend if S.blend > 0 else None)
    new.update(mem_new)
    vr, vl = wheel_speeds(ops, P.robot, u_cmd, w_cmd, quantize=S.quantize)
    arrive = tau + P.cmd_lat
    if S.lat_jitter:
        arrive = queue_in_order(ops, st, "cq_", arrive + P.cmd_jit * rng.uniform(ops, P.h_cmd_lat, k))
    queue_push(ops, st, new, "cq_", CMD_PAYLOAD, (vr, vl), arrive, S.q_cmd, None)
    new["t_prev"] = tau
    new["u_cmd"], new["w_cmd"], new["d_seen"] = u_cmd, w_cmd, feat[0]
    if S.slip_random:
        new["sr"] = P.slip_sigma * rng.normal(ops, P.h_slip_r, k)
        new["sl"] = P.slip_sigma * rng.normal(ops, P.h_slip_l, k)
    act = ops.as_float(t < P.t_stop) * (1.0 - st["collided"]) * (1.0 - st["diverged"])
    avoiding = mem_new["mode"]
    new["t_avoid"] = st["t_avoid"] + act * P.dt * avoiding
    new["n_avoid"] = st["n_avoid"] + act * avoiding * (1.0 - st["mode"])
    # The end of an episode starts the rejoin clock (unless one already runs); w's sign switches.
    ended = act * st["mode"] * (1.0 - avoiding)
    new["rj_on"] = ops.fmax(st["rj_on"], ended)
    # (A switch is between commands of at least W_RESOLUTION: a smaller w is 0 on the robot.)
    sg = ops.where(w_cmd >= W_RESOLUTION, 1.0, ops.where(w_cmd <= -W_RESOLUTION, -1.0, 0.0))
    new["w_sw"] = st["w_sw"] + act * ops.as_float(sg * st["w_sg"] < 0.0)
    new["w_sg"] = ops.where(sg != 0.0, sg, st["w_sg"])
    contour_event(ops, P, st, new, S, act, avoiding)
    if trace is not None:
        for key, val in (("u_cmd", u_cmd), ("w_cmd", w_cmd), ("mode", avoiding), ("sx", info["sx"]),
                         ("sy", info["sy"]), ("d_near", feat[0]), ("tau", tau)):
            trace[key] = val
    return new


def path_point(ops, P, S: Structure, u):
    """``(pos, der, der2)``: the reference's path at parameter ``u`` and its first two derivatives there,
    whatever its clock: the closed form ``p0 + v u + A cos(w u + f)`` at time ``u`` [s], or a path's spline at
    ``u`` [m]."""
    pos, der, der2 = [], [], []
    for ax in "xy":
        w = getattr(P, f"w_{ax}")
        ph = w * u + getattr(P, f"f_{ax}")
        co = ops.cos(ph)
        pos.append(getattr(P, f"p0_{ax}") + getattr(P, f"v_{ax}") * u + getattr(P, f"A_{ax}") * co)
        der.append(getattr(P, f"v_{ax}") - getattr(P, f"Aw_{ax}") * ops.sin(ph))
        der2.append(-getattr(P, f"Aw_{ax}") * w * co)
    if S.path:
        geo = pathref.geometry(ops, path_view(P, S), u)
        on = P.is_path > 0.5
        pos, der, der2 = ([ops.where(on, g[a], c[a]) for a in range(2)] for g, c in zip(geo, (pos, der, der2)))
    return pos, der, der2


def contour_event(ops, P, st: dict, new: dict, S: Structure, act, avoiding) -> None:
    """The contour at a control instant: the tracked point's distance from the path (not from the moving
    reference point), and the detours.

    The path parameter ``cu`` nearest the tracked point moves by :data:`CONTOUR_NEWTON` Newton steps per control
    period from where it was (at most :data:`CONTOUR_STEP`, never below 0, on an open path never past its end): a local
    projection, so a figure-eight's crossing keeps its branch.  A **detour** starts with an avoidance episode
    and ends when the rule has released and the tracked point is back within ``REJOIN_RADIUS`` of the path;
    the episodes inside one count once.  Per detour: the largest distance from the path, and the robot's
    turn beyond the path tangent's (``2 pi`` is a loop).  Rollouts that have ended are left as they are.
    """
    x, y, c, s = st["x"], st["y"], st["c"], st["s"]
    hx, hy = x + P.a * c, y + P.a * s
    u = st["cu"]
    lim = CONTOUR_STEP[0] if not S.path else ops.where(P.is_path > 0.5, CONTOUR_STEP[1], CONTOUR_STEP[0])
    pos, der, der2 = path_point(ops, P, S, u)
    for _ in range(CONTOUR_NEWTON):
        # Newton on d/du |h - p(u)|^2 / 2 = 0, its curvature term held to half the Gauss-Newton one (near or
        # beyond the centre of curvature the exact step would be huge or uphill).
        rx, ry = hx - pos[0], hy - pos[1]
        g = rx * der[0] + ry * der[1]
        n2 = der[0] * der[0] + der[1] * der[1]
        hess = n2 - (rx * der2[0] + ry * der2[1])
        hess = ops.fmax(hess, 0.5 * n2)
        step = ops.fmin(ops.fmax(g / (hess + 1e-12), -lim), lim)
        u = ops.fmax(u + act * step, 0.0)
        if S.path:
            open_path = ops.and_(P.is_path > 0.5, P.pth_closed < 0.5)
            u = ops.where(open_path, ops.fmin(u, P.pth_end), u)
        pos, der, der2 = path_point(ops, P, S, u)
    dx, dy = hx - pos[0], hy - pos[1]
    xte = ops.sqrt(dx * dx + dy * dy)
    # Turns since the last control instant: the robot's, and the path tangent's (held where the path stands).
    first = ops.as_float(st["kk"] < 0.5)
    dpsi = (1.0 - first) * ops.atan2(s * st["hc_p"] - c * st["hs_p"], c * st["hc_p"] + s * st["hs_p"])
    nt = ops.sqrt(der[0] * der[0] + der[1] * der[1])
    moving = nt > 1e-9
    tc = ops.where(moving, der[0] / ops.fmax(nt, 1e-9), st["tc_p"])
    ts = ops.where(moving, der[1] / ops.fmax(nt, 1e-9), st["ts_p"])
    dth = (1.0 - first) * ops.atan2(ts * st["tc_p"] - tc * st["ts_p"], tc * st["tc_p"] + ts * st["ts_p"])
    new.update(cu=u, hc_p=c, hs_p=s, tc_p=tc, ts_p=ts)
    new["xte_sq"] = st["xte_sq"] + act * P.dt * xte * xte
    new["xte_mx"] = ops.fmax(st["xte_mx"], act * xte)
    # The detour under way.
    start = act * avoiding * (1.0 - st["dt_on"])
    on = ops.fmax(st["dt_on"], start)
    d = ops.fmax(st["dt_d"] * (1.0 - start), on * act * xte)
    r = (st["dt_r"] * (1.0 - start) + on * act * (dpsi - dth))
    wide = ops.fmax(st["dt_f"] * (1.0 - start), on * ops.as_float(d > DETOUR_FAR))
    looped = ops.fmax(st["dt_l"] * (1.0 - start), on * ops.as_float(ops.fabs(r) >= 2.0 * np.pi))
    new["n_det"] = st["n_det"] + start
    new["n_far"] = st["n_far"] + wide - st["dt_f"] * (1.0 - start)
    new["n_loop"] = st["n_loop"] + looped - st["dt_l"] * (1.0 - start)
    new["det_mx"] = ops.fmax(st["det_mx"], d)
    done = on * act * (1.0 - avoiding) * ops.as_float(xte < REJOIN_RADIUS)
    keep = 1.0 - done
    new.update(dt_on=on * keep, dt_d=d * keep, dt_r=r * keep, dt_f=wide * keep, dt_l=looped * keep)


# ---------------------------------------------------------------------------
# 3. The plant
# ---------------------------------------------------------------------------

def obstacle_clearance(ops, P, st, kind, i, S: Structure):
    """Exact clearance [m] between the footprint at the true pose and one obstacle slot."""
    return footprint_clearance(ops, P.footprint, st["x"], st["y"], st["c"], st["s"],
                               obstacle(P, kind, i), kind, S.footprint)


def robot_circle(ops, P, st, S: Structure):
    """Centre and radius of the smallest circle about the footprint's centre that holds it."""
    if S.footprint == "circle":
        return st["x"], st["y"], P.fp_radius
    return st["x"] + P.fp_off * st["c"], st["y"] + P.fp_off * st["s"], P.fp_rb


def may_be_near(ops, P, st, kind, i, S: Structure):
    """False only if the bounding circles show a clearance of at least CLEARANCE_CAP (no sqrt)."""
    ob = obstacle(P, kind, i)
    cx, cy, r = robot_circle(ops, P, st, S)
    dx, dy = cx - ob.cx, cy - ob.cy
    reach = CLEARANCE_CAP + r + obstacle_radius(ops, ob, kind)
    return dx * dx + dy * dy < reach * reach


def plant_step(ops, P, st: dict, S: Structure, clearances=None, trace: dict | None = None) -> dict:
    """Wheels, contact, metrics and motion over one physics step.

    ``clearances`` (one per obstacle slot, at the current true pose) may be
    given by the caller; otherwise they are computed exactly here.
    """
    if clearances is None:
        clearances = [obstacle_clearance(ops, P, st, kind, i, S) for kind, i in obstacle_slots(S)]
    new = dict(st)
    t = time_of(ops, P, st)
    dtp = P.dtp
    x, y, c, s = st["x"], st["y"], st["c"], st["s"]

    # Wheels: the newest command that has arrived, through each wheel's lag.
    vr_t, vl_t = queue_newest(ops, st, "cq_", CMD_PAYLOAD, S.q_cmd, t)
    if S.lag:
        wr = st["wr"] + P.lag_alpha * (vr_t - st["wr"])
        wl = st["wl"] + P.lag_alpha * (vl_t - st["wl"])
    else:
        wr, wl = vr_t, vl_t
    u_e = 0.5 * (wr + wl)  # what the encoders measure
    w_e = (wr - wl) * P.inv_track
    if S.odometry:
        gr = wr * P.scale_r * (1.0 - P.slip_r - st["sr"])
        gl = wl * P.scale_l * (1.0 - P.slip_l - st["sl"])
        u_t, w_t = 0.5 * (gr + gl), (gr - gl) * P.inv_track_true
    else:
        u_t, w_t = u_e, w_e

    # Contact at the true pose ends the run there; a diverged run is frozen too.
    act = ops.as_float(t < P.t_stop)
    live = act * (1.0 - st["collided"]) * (1.0 - st["diverged"])
    if clearances:
        clr = clearances[0]
        for d in clearances[1:]:
            clr = ops.fmin(clr, d)
        new["clear_min"] = ops.fmin(st["clear_min"], ops.where(live > 0.5, clr, BIG_RANGE))
        hit = live * ops.as_float(clr < 0.0)
        new["t_col"] = st["t_col"] + hit * t
        new["x_col"] = st["x_col"] + hit * x
        new["y_col"] = st["y_col"] + hit * y
        new["collided"] = ops.fmax(st["collided"], hit)
        live = live * (1.0 - hit)
    else:
        clr = x * 0.0 + BIG_RANGE

    # Metrics of the instant t (the wheels then act over [t, t + dtp)), against the reference on its clock.
    if S.wait:
        runs = reference_runs(ops, P, st["t_wait"], st["mode"])
        rate = reference_rate(ops, P, runs)
        t_ref = t - st["t_lost"]
    else:
        t_ref = t
    hd = []
    for ax in "xy":
        hd.append(getattr(P, f"p0_{ax}") + getattr(P, f"v_{ax}") * t_ref + getattr(P, f"A_{ax}") * st[f"C_{ax}"])
    if S.path:  # (one look-up at the path parameter: the position here, du/dt for its step below)
        at_ru = pathref.local(ops, path_view(P, S), st["ru"])
        hd, _ = with_path(ops, P, S, hd, None, st["ru"], 1.0, at=at_ru)
    ex, ey = hd[0] - (x + P.a * c), hd[1] - (y + P.a * s)
    e2 = ex * ex + ey * ey
    en = ops.sqrt(e2)
    wdt = live * dtp
    new["ise_x"] = st["ise_x"] + wdt * (ex * ex)
    new["ise_y"] = st["ise_y"] + wdt * (ey * ey)
    calm = settled(ops, st["t_wait"])
    new["ise_tr"] = st["ise_tr"] + wdt * calm * e2
    if S.wait:
        new["t_lost"] = st["t_lost"] + live * dtp * (1.0 - rate)
    new["path_r"] = st["path_r"] + wdt * ops.fabs(u_t)
    # Rejoined: back within REJOIN_RADIUS after an episode, not avoiding; the longest time it took.
    rj = st["rj_on"] * live
    back = rj * (1.0 - st["mode"]) * ops.as_float(en < REJOIN_RADIUS)
    cur = st["rj_cur"] + rj * dtp
    new["rj_max"] = ops.where(back > 0.5, ops.fmax(st["rj_max"], st["rj_cur"]), st["rj_max"])
    new["rj_cur"] = ops.where(back > 0.5, 0.0, cur)
    new["rj_on"] = st["rj_on"] * (1.0 - back)
    if S.odometry:
        xo, yo, co, so = odometry_pose(st, S)
        eox, eoy = hd[0] - (xo + P.a * co), hd[1] - (yo + P.a * so)
        new["ise_ox"] = st["ise_ox"] + wdt * (eox * eox)
        new["ise_oy"] = st["ise_oy"] + wdt * (eoy * eoy)
    new["iae"] = st["iae"] + wdt * en
    new["itae"] = st["itae"] + wdt * (t * en)
    new["emax"] = ops.fmax(st["emax"], live * en)
    sdt = wdt * ops.as_float(t >= P.settle_from)
    new["ss_sq"] = st["ss_sq"] + sdt * e2
    new["ss_t"] = st["ss_t"] + sdt
    new["effort"] = st["effort"] + wdt * (u_e * u_e + w_e * w_e)
    started = live * ops.as_float(st["kp"] > 0.5)
    new["tv_u"] = st["tv_u"] + started * ops.fabs(u_e - st["up"])
    new["tv_w"] = st["tv_w"] + started * ops.fabs(w_e - st["wp"])
    new["up"], new["wp"] = u_e, w_e
    new["wr"], new["wl"] = wr, wl

    # Motion: the true pose with the true wheels, odometry with the nominal ones.
    moving = live > 0.5
    xn, yn, cn, sn = integrate_arc(ops, x, y, c, s, u_t, w_t, dtp, terms=S.arc_terms)
    new.update({"x": ops.where(moving, xn, x), "y": ops.where(moving, yn, y),
                "c": ops.where(moving, cn, c), "s": ops.where(moving, sn, s)})
    if S.odometry:
        xo, yo, co, so = st["xo"], st["yo"], st["co"], st["so"]
        a1, a2, a3, a4 = integrate_arc(ops, xo, yo, co, so, u_e, w_e, dtp, terms=S.arc_terms)
        new.update({"xo": ops.where(moving, a1, xo), "yo": ops.where(moving, a2, yo),
                    "co": ops.where(moving, a3, co), "so": ops.where(moving, a4, so)})
    # Divergence: the first non-finite pose, velocity or integral is flagged with its time.
    bad = live * (1.0 - ops.as_float(ops.isfinite(xn + yn + cn + sn + wr + wl + st["ix"] + st["iy"])))
    new["t_div"] = st["t_div"] + bad * t
    new["diverged"] = ops.fmax(st["diverged"], bad)

    # Oscillators advance by one physics step (at the slower rate while the reference waits).
    for ax in "xy":
        Cq, Sq = st[f"C_{ax}"], st[f"S_{ax}"]
        rc, rs = getattr(P, f"rc_{ax}"), getattr(P, f"rs_{ax}")
        if S.wait:
            rc = ops.where(runs > 0.5, rc, getattr(P, f"rcw_{ax}"))
            rs = ops.where(runs > 0.5, rs, getattr(P, f"rsw_{ax}"))
        new[f"C_{ax}"] = Cq * rc - Sq * rs
        new[f"S_{ax}"] = Sq * rc + Cq * rs
    if S.path:  # the path parameter moves on at the reference clock's rate
        new["ru"] = pathref.advance(ops, path_view(P, S), st["ru"], dtp, rate if S.wait else 1.0, k=at_ru[2])
    new["kp"] = st["kp"] + 1.0
    new["kc"], _ = step_counter(ops, st["kc"], P.n_ctrl)
    new["ko"], _ = step_counter(ops, st["ko"], P.n_odom)
    new["ks"], wrap = step_counter(ops, st["ks"], P.n_scan)
    new["rr"] = st["rr"] + ops.as_float(wrap)
    if S.rolling:
        ac, as_ = st["wa_c"], st["wa_s"]
        new["wa_c"] = ops.where(wrap, P.wa0_c, ac * P.wrot_c - as_ * P.wrot_s)
        new["wa_s"] = ops.where(wrap, P.wa0_s, as_ * P.wrot_c + ac * P.wrot_s)
    for j, (kind, i) in enumerate(obstacle_slots(S)):
        new[f"near{j}"] = ops.as_float(may_be_near(ops, P, new, kind, i, S))

    if trace is not None:
        for key, val in (("t", t), ("x", x), ("y", y), ("c", c), ("s", s), ("hx", x + P.a * c),
                         ("hy", y + P.a * s), ("hdx", hd[0]), ("hdy", hd[1]), ("ex", ex), ("ey", ey),
                         ("u", u_e), ("w", w_e), ("clearance", clr)):
            trace[key] = val
    return new


def scan_features_now(ops, P, st, S: Structure):
    """Features of this step's beams over every obstacle, computed exactly (no switches): the reference."""
    if not S.avoidance:
        return FAR_FEATURES
    windows = [None] if S.rolling else list(S.windows)
    acc = None
    now = scan_now(ops, P, st, S)
    for w in windows:
        if S.raycast:
            seen = [True] * (S.n_box + S.n_circle)
            f = window_raycast(ops, P, st, S, seen, w)
        else:
            f = None
            for kind, i in obstacle_slots(S):
                f = combine_features(ops, f, obstacle_window_features(ops, P, st, S, kind, i, w))
        if f is not None:
            acc = combine_features(ops, acc, f)
    if acc is None:
        zero = st["x"] * 0.0
        return (zero + BIG_RANGE, zero, zero, zero)
    # Outside scan instants (snapshot) this step takes no beams.
    return tuple(ops.where(now, v, v0) for v, v0 in zip(acc, FAR_FEATURES))


def physics_step(ops, P, st: dict, S: Structure, skip_law: bool = False, skip_scan: bool = False) -> dict:
    """One physics step, everything computed (the numpy engine and the scalar reference).

    ``skip_law``, ``skip_scan``: no rollout is at a control instant, or takes
    beams at this step (the caller knows), so that part is not evaluated; the
    result is the same.
    """
    feats = FAR_FEATURES if skip_scan else scan_features_now(ops, P, st, S)
    st1 = sensor_events(ops, P, st, S, feats)
    if not skip_law:
        ctrl = control_now(ops, P, st1)
        st2c = control_event(ops, P, st1, S)
        st1 = {k: ops.where(ctrl, st2c[k], v) if st2c[k] is not v else v for k, v in st1.items()}
    return plant_step(ops, P, st1, S)


#: Columns of a trace, sampled at the control instants.
TRACE_KEYS = ("t", "x", "y", "c", "s", "hx", "hy", "hdx", "hdy", "ex", "ey", "u", "w", "u_cmd", "w_cmd",
              "mode", "sx", "sy", "d_near", "clearance", "xo", "yo", "co", "so", "tau", "t_ref")


def trace_row(P, S: Structure, before: dict, after: dict) -> dict:
    """Trace columns of a control instant from the states before and after its physics step (numpy).

    ``u``, ``w``: the wheels' velocities over the step; ``u_cmd``, ``w_cmd``: the
    law's command; ``sx``, ``sy``: its sliding surface; ``d_near``: the nearest
    front return it read; ``clearance``: of the true pose at the instant.
    """
    ops = NP
    t = before["kp"] * P.dtp
    x, y, c, s = before["x"], before["y"], before["c"], before["s"]
    t_ref = t - before["t_lost"]
    hd = [getattr(P, f"p0_{ax}") + getattr(P, f"v_{ax}") * t_ref + getattr(P, f"A_{ax}") * before[f"C_{ax}"]
          for ax in "xy"]
    if S.path:
        hd, _ = with_path(ops, P, S, hd, None, before["ru"], 1.0)
    hx, hy = x + P.a * c, y + P.a * s
    clr = [obstacle_clearance(ops, P, before, kind, i, S) for kind, i in obstacle_slots(S)]
    xo, yo, co, so = odometry_pose(before, S)
    row = {"t": t, "x": x, "y": y, "c": c, "s": s, "hx": hx, "hy": hy, "hdx": hd[0], "hdy": hd[1],
           "ex": hd[0] - hx, "ey": hd[1] - hy, "u": after["up"], "w": after["wp"],
           "u_cmd": after["u_cmd"], "w_cmd": after["w_cmd"], "mode": after["mode"],
           "sx": P.lp * after["epx"] + P.li * after["ix"] + P.ld * after["dpx"],
           "sy": P.lp * after["epy"] + P.li * after["iy"] + P.ld * after["dpy"],
           "d_near": after["d_seen"], "clearance": np.minimum.reduce(clr) if clr else x * 0.0 + BIG_RANGE,
           "xo": xo, "yo": yo, "co": co, "so": so, "tau": after["t_prev"], "t_ref": t_ref}
    return {k: np.array(np.broadcast_to(v, np.shape(x)), dtype=float) for k, v in row.items()}
