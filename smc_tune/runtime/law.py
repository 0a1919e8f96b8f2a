"""The sliding-mode trajectory-tracking law of the paper, written once against an ``ops`` back-end.

:func:`law_update` is the law of section 3.1 (equations 3-12) and the obstacle-avoidance rule of section 3.2,
written against an array back-end (:mod:`smc_tune.runtime.ops`) so that the simulator's batched and compiled
versions, the gradient's surrogate and the deployable controller (:mod:`.controller`) all run *this* code, not a
copy of it.

Sign and unit conventions
-------------------------
The pose ``(x, y, psi)`` is that of the axle centre [m, m, rad]; the tracked
point is ``h = (x, y) + a (cos psi, sin psi)``; the error is ``e = h_d - h``.
Angles of LiDAR beams are measured counter-clockwise from the robot's heading,
as the LDS-01 driver publishes them (``angle_min = 0``).

Discretisation (documented because the paper does not say)
----------------------------------------------------------
* ``int e dt`` is a forward rectangle sum: ``I_k = I_{k-1} + e_k dt``.
* ``de/dt`` and ``d2e/dt2`` are backward differences of the measured samples,
  ``de_k = (e_k - e_{k-1}) / dt`` and ``dde_k = (de_k - de_{k-1}) / dt``, each
  optionally passed through a first-order low-pass filter of time constant
  ``derivative_filter_tau``.  They are zero until enough samples exist (one
  for ``de``, two for ``dde``), so the first commands carry no spurious spike.
"""

from __future__ import annotations

from dataclasses import replace
from types import SimpleNamespace

import numpy as np

from .records import STYLES, WAITS, ControllerSettings

__all__ = ["law_update", "law_memory", "law_params", "surface_ratios", "rule_values", "with_rule", "RULE_FIELDS"]


#: Names of the law's memory (per rollout).  Vectors are split into x and y.
LAW_MEMORY = (
    "ix", "iy",            # integral of e [m s]
    "epx", "epy",          # previous error sample [m]
    "dpx", "dpy",          # previous (filtered) de [m/s]
    "ddx", "ddy",          # previous (filtered) dde [m/s^2]
    "nk",                  # samples seen so far (saturates at 2)
    "mode",                # 1 while avoiding
    "t_in",                # time spent in the current avoidance episode [s]
    "turn_dir",            # +1 left, -1 right (held over an episode)
    "sat_prev",            # 1 if the previous SMC command saturated
    "t_wait",              # > 0 while avoiding and for settle_time after [s]: the tracking is not settled
    "ofx", "ofy",          # the detour's move of the tracked reference [m] (style: detour)
    "orx", "ory",          # the last return seen within release, relative to the reference [m]
    "have",                # 1 once a return was seen
)


#: A detour's move of the reference [m] below which its episode has ended.
DETOUR_MOVED = 0.005

#: Settings of a reference that waits (the index is the simulator's value).
SETTLED_BELOW = 1e-6  #: ``t_wait`` below this [s] is settled (the decrements leave float residues)


def law_memory(shape=()) -> dict:
    """Initial memory of the law (zeros; ``turn_dir`` = +1)."""
    mem = {name: np.zeros(shape) for name in LAW_MEMORY}
    mem["turn_dir"] = np.ones(shape)
    return mem


def surface_ratios(lp, li, ld):
    """``(ki, kd) = (lambda_i / lambda_p, lambda_d / lambda_p)``, the surface's gains as the law uses them
    (eqs. 9-10 divided by lambda_p); floats, arrays or CasADi symbols alike.  The one place they are derived."""
    return li / lp, ld / lp


def law_params(gains, settings: ControllerSettings) -> SimpleNamespace:
    """The numeric parameters :func:`law_update` reads, from records.

    ``gains`` may be a :class:`Gains` or anything with the four attributes
    (arrays for a batch, CasADi symbols for the compiled kernel).
    """
    av = settings.avoidance
    lp, li, ld = gains.lambda_p, gains.lambda_i, gains.lambda_d
    ki, kd = surface_ratios(lp, li, ld)
    return SimpleNamespace(
        lp=lp, li=li, ld=ld, k=gains.k, ki=ki, kd=kd, inv_a=1.0 / settings.a,
        a=settings.a, phi=settings.phi, u_max=settings.u_max, w_max=settings.w_max,
        u_min=-settings.u_max if settings.reverse else 0.0,
        deriv_alpha=_filter_alpha(settings),
        anti_windup=float(settings.anti_windup),
        r_o=av.r_o, release=av.release_distance, hold=av.hold_time,
        u_avoid=av.u_avoid, w_avoid=av.w_avoid, turn_away=float(av.turn == "away"),
        wait=float(WAITS.index(av.wait)), settle=av.settle_time, wait_rate=av.wait_rate,
        style=float(STYLES.index(av.style)), gamma=av.gamma, offset=av.offset, offset_time=av.offset_time,
    )


#: Rule settings a study may set per result: searched ones (numbers) and a variant's (any type).
RULE_FIELDS = ("r_o", "release", "hold_time", "u_avoid", "w_avoid", "turn", "wait", "wait_rate", "settle_time",
               "enabled", "phi", "reverse", "style", "gamma",
               "offset", "offset_time")
#: Rule fields that are controller settings (the rest are avoidance settings).
_CONTROLLER_RULE_FIELDS = ("phi", "reverse")


def with_rule(settings: ControllerSettings, rule: dict | None) -> ControllerSettings:
    """``settings`` with a result's rule settings (``r_o``, ``release``, ``turn``, ..., and the controller's
    ``phi`` and ``reverse``).

    The release distance is never below R_o, as in the simulator's per-candidate
    overrides: a searched R_o beyond a fixed release moves the release with it,
    and with no release given the rule's hysteresis stays what ``settings`` says.

    >>> s = with_rule(ControllerSettings(), {"r_o": 0.3, "turn": "away"})
    >>> s.avoidance.r_o, s.avoidance.release_distance, s.avoidance.turn
    (0.3, 0.3, 'away')
    """
    if not rule:
        return settings
    unknown = [k for k in rule if k not in RULE_FIELDS]
    if unknown:
        raise ValueError(f"unknown rule setting(s) {', '.join(unknown)}; known: {', '.join(RULE_FIELDS)}")
    av = settings.avoidance
    ch = {k: v for k, v in rule.items() if k not in _CONTROLLER_RULE_FIELDS}
    r_o = ch.get("r_o", av.r_o)
    if "release" in ch:
        if ch["release"] is not None:
            ch["release"] = max(float(ch["release"]), r_o)
    elif av.release is not None:
        ch["release"] = max(av.release, r_o)
    out = replace(settings, avoidance=replace(av, **ch))
    return replace(out, **{k: rule[k] for k in _CONTROLLER_RULE_FIELDS if k in rule})


def rule_values(settings: ControllerSettings) -> dict:
    """The rule settings of ``settings`` under the names :func:`with_rule` takes (``release`` resolved)."""
    av = settings.avoidance
    return {"r_o": av.r_o, "release": av.release_distance, "hold_time": av.hold_time, "u_avoid": av.u_avoid,
            "w_avoid": av.w_avoid, "turn": av.turn, "wait": av.wait, "wait_rate": av.wait_rate,
            "settle_time": av.settle_time, "style": av.style, "gamma": av.gamma,
            "offset": av.offset, "offset_time": av.offset_time,
            "enabled": av.enabled, "phi": settings.phi, "reverse": settings.reverse}


def _filter_alpha(settings: ControllerSettings) -> float:
    tau, dt = settings.derivative_filter_tau, settings.period
    return 1.0 if tau == 0 else dt / (tau + dt)


def _sig(ops, s, kind: str, phi):
    if kind == "sign":
        return ops.sign(s)
    if kind == "sat":
        return ops.fmin(ops.fmax(s / phi, -1.0), 1.0)
    if kind == "tanh":
        return ops.tanh(s / phi)
    raise ValueError(f"unknown switching function {kind!r}")


def law_update(ops, P, mem: dict, e, hd_dot, cs, dt, feat, *, sig="sign",
               invalid="ignore", avoidance=True, inv_dt=None, blend=None):
    """One control period of the law.

    Parameters
    ----------
    ops : namespace
        Array back-end (:data:`smc_tune.runtime.ops.NP` or :func:`smc_tune.runtime.ops.casadi_ops`).
    P : namespace
        Numeric parameters, from :func:`law_params` (scalars, arrays or symbols).
    mem : dict
        Law memory (:data:`LAW_MEMORY`); not modified, a new dict is returned.
    e : (ex, ey)
        Position error ``h_d - h`` of the tracked point [m].
    hd_dot : (vx, vy)
        Reference velocity [m/s].
    cs : (cos psi, sin psi)
        Heading of the robot.
    dt : float
        Time since the previous sample [s] (the control period in simulation).
    inv_dt : float, optional
        ``1 / dt`` when the caller has it (the compiled kernel precomputes it).
    blend : float, optional
        Smooth switch for gradient-based tuning: the avoidance weight is
        ``1 / (1 + exp((d_near - R_o) / blend))`` and the two commands are
        blended with it (no hysteresis or hold time).  ``None``: the exact rule.
    feat : (d_near, theta_near, invalid_any)
        Scan features from :func:`scan_features` or the simulator's geometric
        query: nearest valid return in the front sector [m] (``BIG_RANGE`` when
        none), its bearing [deg], and 1 if any front beam is invalid.
    sig, invalid, avoidance : str, str, bool
        Structural settings (chosen before compiling).

    Returns
    -------
    u, w, mem_new, info
        Command [m/s, rad/s], new memory, and ``info`` with the sliding surface
        ``(sx, sy)`` and the SMC command before the avoidance switch.
    """
    ex, ey = e
    c, s_ = cs
    nk = mem["nk"]
    # (Divide when 1/dt is not given: CasADi turns x * (1/dt) into x / dt, and the
    # engines must do the same arithmetic.)
    def rate(x):
        return x * inv_dt if inv_dt is not None else x / dt

    # Avoidance decision (section 3.2) with optional hysteresis and hold time.
    mode = mem["mode"]
    if avoidance and blend is not None:
        d_near, theta_near, _ = feat
        avoiding = 0.5 * (1.0 + ops.tanh((P.r_o - d_near) / (2.0 * blend)))  # logistic
        away_dir = -ops.tanh(theta_near / 5.0)
        turn_dir = P.turn_away * away_dir + (1.0 - P.turn_away)
        t_in = mem["t_in"]
    elif avoidance:
        d_near, theta_near, inv_any = feat
        trig = d_near < P.r_o
        if invalid == "too_close":
            trig = ops.or_(trig, inv_any > 0.5)
        # Time the current episode has lasted at this sample.
        elapsed = mem["t_in"] + dt
        released = ops.and_(d_near >= P.release, elapsed >= P.hold - 1e-9)
        if invalid == "too_close":
            released = ops.and_(released, inv_any < 0.5)
        avoiding = ops.as_float(ops.or_(trig, ops.and_(mode > 0.5, ops.not_(released))))
        starting = ops.and_(avoiding > 0.5, mode < 0.5)
        # Turn away from the side of the nearest return (bearing > 0: on the left).
        away_dir = ops.where(theta_near > 0, -1.0, 1.0)
        new_dir = ops.where(P.turn_away > 0.5, away_dir, 1.0)
        turn_dir = ops.where(starting, new_dir, mem["turn_dir"])
        t_in = ops.where(avoiding > 0.5, ops.where(starting, 0.0, mem["t_in"] + dt), 0.0)
    else:
        avoiding = mode * 0.0
        turn_dir = mem["turn_dir"]
        t_in = mem["t_in"]

    # The detour (style: detour): the law tracks the reference moved out of a keep-out disk of radius
    # `r_o + offset` (beyond the barrier's distance, so that the moved reference is one the barrier lets it reach)
    # round the last return seen within `release` (remembered relative to the reference while unseen), sideways
    # to the path on one side (the path's left, or away from the return's side, chosen as the episode starts),
    # the move smoothed by a first-order lag of `offset_time`.  As the reference passes the obstacle its moved
    # copy runs round the disk's edge: one smooth detour.  The barrier below (as style: filter's, at r_o) guards
    # what the disk does not cover (catching up from afar).
    if avoidance:
        # The nearest return's direction n in the world (the detour and the barrier both read it).
        th = feat[1] * (np.pi / 180.0)
        cth, sth = ops.cos(th), ops.sin(th)
        nx, ny = c * cth - s_ * sth, s_ * cth + c * sth
    if avoidance and blend is None:
        det = P.style > 1.5
        d_near = feat[0]
        nv = ops.sqrt(hd_dot[0] * hd_dot[0] + hd_dot[1] * hd_dot[1])
        moving = nv > 1e-3
        inv_nv = 1.0 / ops.fmax(nv, 1e-3)
        # The path's direction (the heading's when the reference stands still) and left normal.
        tx = ops.where(moving, hd_dot[0] * inv_nv, c)
        ty = ops.where(moving, hd_dot[1] * inv_nv, s_)
        nlx, nly = -ty, tx
        # The return relative to the reference (the tracked point is `a` ahead of the axle centre).
        seen = ops.and_(det, d_near < P.release)
        qx = ops.where(seen, d_near * nx - P.a * c - ex, mem["orx"] - hd_dot[0] * dt)
        qy = ops.where(seen, d_near * ny - P.a * s_ - ey, mem["ory"] - hd_dot[1] * dt)
        have = ops.where(seen, 1.0, mem["have"])
        # Where the reference is relative to it: along the path and to its left.
        along = -(qx * tx + qy * ty)
        lat = -(qx * nlx + qy * nly)
        rk = P.r_o + P.offset                               # the disk's radius: beyond the barrier's distance
        need = ops.sqrt(ops.fmax(rk * rk - along * along, 0.0))
        inside = ops.and_(have > 0.5, along * along + lat * lat < rk * rk)
        # From afar (the reference beyond the disk, the line of sight from the tracked point h to it through
        # the disk): the target is the tangent point of the disk seen from h, on the side the line passes.
        hox, hoy = -ex - qx, -ey - qy                      # h - o
        dh = ops.sqrt(hox * hox + hoy * hoy)
        ee = ex * ex + ey * ey
        sc = ops.fmin(ops.fmax(-(hox * ex + hoy * ey) / ops.fmax(ee, 1e-12), 0.0), 1.0)
        cx, cy = hox + sc * ex, hoy + sc * ey               # the line's nearest point - o
        blocked = ops.and_(ops.and_(have > 0.5, ops.not_(inside)),
                           ops.and_(cx * cx + cy * cy < rk * rk, dh > rk))
        start = ops.and_(ops.or_(inside, blocked), mem["mode"] < 0.5)
        # (away: the side of the return the tracked point is on -- the reference's when it tracks; from afar the
        # side the line of sight passes it on)
        pass_side = ops.where(-ex * hoy + ey * hox < 0.0, 1.0, -1.0)
        away = ops.where(inside, ops.where(lat < 0.0, -1.0, 1.0), pass_side)
        side = ops.where(start, ops.where(P.turn_away > 0.5, away, 1.0), mem["turn_dir"])
        push = ops.as_float(inside) * ops.fmax(need - side * lat, 0.0)
        inv_dh = 1.0 / ops.fmax(dh, 1e-9)
        ux, uy = -hox * inv_dh, -hoy * inv_dh              # from h towards o
        sa = rk * inv_dh
        ca = ops.sqrt(ops.fmax(1.0 - sa * sa, 0.0))
        tl = dh * ca                                        # the tangent's length
        tgx = tl * (ca * ux - side * sa * uy)               # u turned by side * asin(R / |h - o|)
        tgy = tl * (ca * uy + side * sa * ux)
        dx = ops.where(blocked, tgx - ex, side * push * nlx)
        dy = ops.where(blocked, tgy - ey, side * push * nly)
        lag = ops.fmin(dt / P.offset_time, 1.0)
        ofx = mem["ofx"] + (dx - mem["ofx"]) * lag
        ofy = mem["ofy"] + (dy - mem["ofy"]) * lag
        ofx, ofy = ops.where(det, ofx, 0.0), ops.where(det, ofy, 0.0)
        ex = ex + ofx
        ey = ey + ofy
        moved = ops.or_(ops.or_(push > 1e-9, blocked), ofx * ofx + ofy * ofy > DETOUR_MOVED ** 2)
        avoiding = ops.where(det, ops.as_float(ops.and_(det, moved)), avoiding)
        turn_dir = ops.where(det, side, turn_dir)
        t_in = ops.where(det, 0.0, t_in)
        orx, ory = ops.where(det, qx, 0.0), ops.where(det, qy, 0.0)
        have = ops.where(det, have, 0.0)
    else:
        ofx, ofy, orx, ory, have = mem["ofx"], mem["ofy"], mem["orx"], mem["ory"], mem["have"]

    alpha = P.deriv_alpha
    # Derivatives of the measured error: backward differences, optional filter,
    # zero until enough samples exist.
    have1 = ops.as_float(nk >= 1)
    have2 = ops.as_float(nk >= 2)
    dex = have1 * (mem["dpx"] + alpha * (rate(ex - mem["epx"]) - mem["dpx"]))
    dey = have1 * (mem["dpy"] + alpha * (rate(ey - mem["epy"]) - mem["dpy"]))
    ddex = have2 * (mem["ddx"] + alpha * (rate(dex - mem["dpx"]) - mem["ddx"]))
    ddey = have2 * (mem["ddy"] + alpha * (rate(dey - mem["dpy"]) - mem["ddy"]))

    # Integral of the error, optionally frozen (anti-windup).
    was = ops.where(P.style > 0.5, mode, avoiding) if avoidance else avoiding  # (the filter's: the last step's)
    freeze = (P.anti_windup > 0.5) * ops.as_float(ops.or_(was > 0.5, mem["sat_prev"] > 0.5))
    ix = mem["ix"] + (1.0 - freeze) * ex * dt
    iy = mem["iy"] + (1.0 - freeze) * ey * dt

    # Sliding surface (4) and the law u = J^-1 [hd_dot + li/lp e + ld/lp dde + k sig(s)].
    sx = P.lp * ex + P.li * ix + P.ld * dex
    sy = P.lp * ey + P.li * iy + P.ld * dey
    # (ki = li/lp and kd = ld/lp are precomputed by the caller.)
    vx = hd_dot[0] + P.ki * ex + P.kd * ddex + P.k * _sig(ops, sx, sig, P.phi)
    vy = hd_dot[1] + P.ki * ey + P.kd * ddey + P.k * _sig(ops, sy, sig, P.phi)
    if avoidance:
        # The barrier filter (style: filter): within the release distance the tracked point approaches the
        # nearest return no faster than gamma (d - R_o); what the law asks beyond that is taken off along the
        # direction n of the return and given to a slide along n turned left (or away from the return's side).
        d_near, theta_near = feat[0], feat[1]
        excess = ops.as_float(d_near < P.release) * ops.fmax(vx * nx + vy * ny - P.gamma * (d_near - P.r_o), 0.0)
        side = ops.where(ops.and_(P.turn_away > 0.5, theta_near > 0), -1.0, 1.0)
        filt = ops.and_(P.style > 0.5, P.style < 1.5)
        barrier = P.style > 0.5   # (the detour's too, sliding to its side)
        side = ops.where(filt, side, turn_dir)
        vx = ops.where(barrier, vx - excess * (nx + side * ny), vx)
        vy = ops.where(barrier, vy - excess * (ny - side * nx), vy)
        # Its episode: while it acts, and on while the return is within the release distance or it acted
        # less than hold_time ago (t_in: the time since it last acted).
        acts = excess > 1e-12
        since = ops.where(acts, 0.0, mem["t_in"] + dt)
        f_on = ops.as_float(ops.or_(acts, ops.and_(mode > 0.5, ops.or_(d_near < P.release,
                                                                       since < P.hold - 1e-9))))
        avoiding = ops.where(filt, f_on, ops.where(barrier, ops.as_float(ops.or_(avoiding > 0.5, acts)), avoiding))
        t_in = ops.where(filt, f_on * since, t_in)
        keeps = P.style > 0.5   # the filter and the detour: the law keeps command
    # J^-1 = [[c, s], [-s/a, c/a]]  (det J = a)
    u_smc = c * vx + s_ * vy
    w_smc = (c * vy - s_ * vx) * P.inv_a
    sat = ops.as_float(ops.or_(ops.fabs(u_smc) > P.u_max, ops.fabs(w_smc) > P.w_max))

    if avoidance and blend is not None:
        u = ops.where(keeps, u_smc, avoiding * P.u_avoid + (1.0 - avoiding) * u_smc)
        w = ops.where(keeps, w_smc, avoiding * turn_dir * P.w_avoid + (1.0 - avoiding) * w_smc)
    elif avoidance:
        u = ops.where(ops.and_(avoiding > 0.5, ops.not_(keeps)), P.u_avoid, u_smc)
        w = ops.where(ops.and_(avoiding > 0.5, ops.not_(keeps)), turn_dir * P.w_avoid, w_smc)
    else:
        u, w = u_smc, w_smc
    u = ops.fmin(ops.fmax(u, P.u_min), P.u_max)
    w = ops.fmin(ops.fmax(w, -P.w_max), P.w_max)

    # The settle window: settle_time after each episode (one period more while avoiding, so that 0 works).
    if avoidance:
        t_wait = ops.where(avoiding > 0.5, P.settle + dt, ops.fmax(mem["t_wait"] - dt, 0.0))
    else:
        t_wait = mem["t_wait"]
    mem_new = {
        "ix": ix, "iy": iy, "epx": ex, "epy": ey, "dpx": dex, "dpy": dey,
        "ddx": ddex, "ddy": ddey, "nk": ops.where(nk < 1.5, nk + 1.0, 2.0), "mode": avoiding,
        "t_in": t_in, "turn_dir": turn_dir, "sat_prev": sat, "t_wait": t_wait,
        "ofx": ofx, "ofy": ofy, "orx": orx, "ory": ory, "have": have,
    }
    info = {"sx": sx, "sy": sy, "u_smc": u_smc, "w_smc": w_smc}
    return u, w, mem_new, info


def settled(ops, t_wait):
    """1 where the tracking is settled (no avoidance episode within ``settle_time``), from the law's ``t_wait``."""
    return ops.as_float(t_wait < SETTLED_BELOW)


def reference_runs(ops, P, t_wait, mode):
    """1 where the reference's clock runs at full rate: always, unless the rule's ``wait`` slows it while the
    tracking is not settled (``during``), or not settled and no longer avoiding (``after``); its rate is then
    ``wait_rate``.  ``P.wait`` is the index of the setting in :data:`WAITS`."""
    on = ops.as_float(P.wait > 0.5)
    after_only = on - ops.as_float(P.wait > 1.5)
    return 1.0 - on * (1.0 - settled(ops, t_wait)) * (1.0 - after_only * mode)


def reference_rate(ops, P, runs):
    """The reference's clock rate [s per s] from :func:`reference_runs`."""
    return runs + (1.0 - runs) * P.wait_rate
