"""The plant of the user's own robot, fitted to a ROS 2 recording.

``smc-tune calibrate BAG --out profiles/NAME.yaml`` reads ``/cmd_vel``, ``/odom``,
``/scan`` (and a ground-truth pose where there is one) and fits the fields of
:class:`~smc_tune.model.plant.PlantConfig` that the recording determines, each with a
95 % interval from a bootstrap over 10-second segments of the recording:

* **command latency, wheel lag, limits, 0.01 truncation** (commands against the
  odometry): the recorded commands are replayed through the firmware's
  truncation and clip, the latency and each wheel's first-order lag on a 1 ms
  grid (:mod:`smc_tune.sim.openloop`), and the arc length and turn predicted
  between consecutive odometry samples are compared with the measured ones.
  Least squares over (latency, lag) by a grid in the latency and a bounded
  scalar search in the lag (the problem is not convex: scipy), for each limit
  set and truncation; the limit set and the truncation are chosen by the fit
  where the recording can tell them apart.
* **wheel scales, track scale, random slip** (odometry against ground truth):
  the true arc length between odometry samples is linear in the two wheel
  scales given the encoders' wheel travel, and the true turn linear in
  ``1 / track_scale`` given those: two convex Huber regressions (cvxpy), robust
  to outliers of a motion-capture system.  Systematic slip cannot be told
  apart from a wheel-scale error and is folded into the scales.
* **odometry rate and age, scan rate, latency and loss**: header stamps against
  receive times (valid when the recorder and the robot share a clock).
* **range noise**: the spread of each beam over the scans taken while the
  robot stood still (odometry unchanged for at least a second).

Fields the recording cannot determine keep the base profile's value and are
listed, with the reason, in the profile's ``calibration`` block.
"""

from __future__ import annotations

import datetime as _dt
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from .._version import __version__
from ..errors import InputError
from ..files import replaced_whole
from ..model.plant import LIMIT_SETS, PlantConfig, Profile
from ..model.robot import RobotConfig
from ..sim.openloop import wheel_response, wheel_targets
from .bag import Recording

__all__ = ["Estimate", "Calibration", "calibrate", "write_profile", "DT_FIT"]

DT_FIT = 0.001  #: grid of the actuation fit [s]
SEGMENT = 10.0  #: bootstrap segment length [s]
MAX_FIT_LATENCY = 0.25  #: largest command latency searched [s]
STILL_TIME = 1.0  #: standing still at least this long for the noise fit [s]
BLOCK = 0.5  #: the wheel fit sums the odometry intervals of blocks this long [s]


@dataclass
class Estimate:
    """One fitted field: value and 95 % interval, or why the recording does not determine it."""

    value: float | bool | str | None
    lo: float | None = None
    hi: float | None = None
    determined: bool = True
    note: str = ""

    def text(self) -> str:
        """The estimate as a person reads it: value, 95 % interval, note; or why it is not determined."""
        if not self.determined:
            return f"not determined: {self.note}"
        ci = f" [{self.lo:.4g}, {self.hi:.4g}] (95 %)" if self.lo is not None else ""
        v = f"{self.value:.4g}" if isinstance(self.value, float) else str(self.value)
        return f"{v}{ci}" + (f"; {self.note}" if self.note else "")


@dataclass
class Calibration:
    base: PlantConfig
    estimates: dict = field(default_factory=dict)  #: plant field -> Estimate
    fit: dict = field(default_factory=dict)  #: figures of the fits (residuals, counts)
    bag: dict = field(default_factory=dict)

    def plant(self) -> PlantConfig:
        """The base plant with every determined field replaced by its estimate."""
        changes = {k: e.value for k, e in self.estimates.items() if e.determined}
        return self.base.replace(**changes)

    @property
    def undetermined(self) -> dict:
        """``name -> reason`` of every estimate the recording could not determine."""
        return {k: e.note for k, e in self.estimates.items() if not e.determined}


# ---------------------------------------------------------------------------
# Measured increments between odometry samples
# ---------------------------------------------------------------------------

def _wrap(a):
    return (np.asarray(a) + math.pi) % (2 * math.pi) - math.pi


def _arc_increments(x, y, psi):
    """Signed arc length and turn between consecutive poses (an arc through both)."""
    dpsi = _wrap(np.diff(psi))
    dx, dy = np.diff(x), np.diff(y)
    chord = np.hypot(dx, dy)
    half = 0.5 * dpsi
    sinc = np.where(np.abs(half) < 1e-8, 1.0, np.sin(half) / np.where(half == 0, 1.0, half))
    mid = psi[:-1] + half
    sign = np.where(dx * np.cos(mid) + dy * np.sin(mid) < 0, -1.0, 1.0)
    return sign * chord / sinc, dpsi


def _segments(t, n_seg_min: int = 2):
    seg = np.floor((t - t[0]) / SEGMENT).astype(int)
    if seg.max() + 1 < n_seg_min:  # a short recording: split it in halves at least
        seg = (t > np.median(t)).astype(int)
    return seg


#: Seconds each stage of a calibration (timing, actuation, wheels, noise) may spend on its bootstrap: a long
#: recording gets fewer resamples (said in the profile's ``calibration.fit``), never a hang.
STAGE_SECONDS = 60.0
_stage = {"deadline": math.inf, "cut": []}


def _draws(n: int):
    """``range(n)``, cut short when the stage's time budget runs out (the cut is recorded)."""
    for i in range(n):
        if i >= 10 and time.monotonic() > _stage["deadline"]:  # (ten at least: an interval needs some)
            _stage["cut"].append(i)
            return
        yield i


def _boot(seg, stat, n_boot: int, rng):
    """Percentile interval of ``stat(weights)`` over bootstrap resamples of the segments."""
    ids = np.unique(seg)
    vals = []
    for _ in _draws(n_boot):
        pick = rng.choice(ids, size=len(ids), replace=True)
        wts = np.bincount(pick, minlength=ids.max() + 1).astype(float)[seg]
        vals.append(stat(wts))
    drawn = len(vals)
    vals = np.array([v for v in vals if v is not None and np.isfinite(v)])
    if len(vals) < max(10, drawn // 2):
        return None, None
    return float(np.quantile(vals, 0.025)), float(np.quantile(vals, 0.975))


# ---------------------------------------------------------------------------
# Actuation: latency, lag, limits, truncation
# ---------------------------------------------------------------------------

class _ActuationFit:
    def __init__(self, rec: Recording, base: PlantConfig, robot: RobotConfig):
        od = rec.odom
        t = od["stamp"]
        order = np.argsort(t)
        t = t[order]
        self.ds, self.dpsi = _arc_increments(od["x"][order], od["y"][order], od["psi"][order])
        self.i0 = np.round(t[:-1] / DT_FIT).astype(int)
        self.i1 = np.round(t[1:] / DT_FIT).astype(int)
        keep = (self.i1 > self.i0) & (t[:-1] >= 0)
        self.ds, self.dpsi, self.i0, self.i1 = self.ds[keep], self.dpsi[keep], self.i0[keep], self.i1[keep]
        self.t_mid = 0.5 * (t[:-1] + t[1:])[keep]
        self.n = int(self.i1.max()) + 1
        self.rec, self.base, self.robot = rec, base, robot
        self._targets = {}

    def targets(self, limits, quantize):
        key = (limits, quantize)
        if key not in self._targets:
            c = self.rec.cmd
            self._targets[key] = wheel_targets(c["t"], c["u"], c["w"], self.base, self.robot, DT_FIT, self.n,
                                               limits=limits, quantize=quantize)
        return self._targets[key]

    def _cumulative(self, limits, quantize, tau):
        """Cumulative arc length and turn of the wheels' response without latency (zeros padded in front):
        a latency of L steps then reads them L steps earlier (the lag and the delay commute)."""
        wr, wl = wheel_response(self.targets(limits, quantize), 0, tau, DT_FIT)
        pad = int(MAX_FIT_LATENCY / DT_FIT) + 40
        z = np.zeros(pad + 1)
        cs = np.concatenate([z, np.cumsum(0.5 * (wr + wl) * DT_FIT)])
        cw = np.concatenate([z, np.cumsum((wr - wl) * DT_FIT / self.robot.track)])
        return cs, cw, pad + 1

    def residual_sq(self, limits, quantize, L_steps, tau, cum=None):
        """Squared residual per odometry interval [m^2] (the turn scaled by half the track)."""
        cs, cw, off = cum or self._cumulative(limits, quantize, tau)
        i0, i1 = self.i0 - L_steps + off, self.i1 - L_steps + off
        ds, dpsi = cs[i1] - cs[i0], cw[i1] - cw[i0]
        h = 0.5 * self.robot.track
        return (ds - self.ds) ** 2 + (h * (dpsi - self.dpsi)) ** 2

    def grid(self, limits, quantize, Ls, taus, seg=None, n_seg=1):
        """Summed squared residuals on a (latency, lag) grid: ``(len(Ls), len(taus))``, or per segment."""
        Ls = np.asarray(Ls, dtype=int)
        out = np.empty((len(Ls), len(taus), n_seg))
        h = 0.5 * self.robot.track
        onehot = None if seg is None else np.eye(n_seg)[seg]  # (intervals, segments)
        for b, tau in enumerate(taus):
            cs, cw, off = self._cumulative(limits, quantize, float(tau))
            i0 = self.i0[None, :] - Ls[:, None] + off
            i1 = self.i1[None, :] - Ls[:, None] + off
            r = (cs[i1] - cs[i0] - self.ds) ** 2 + (h * (cw[i1] - cw[i0] - self.dpsi)) ** 2
            out[:, b] = r.sum(axis=1)[:, None] if seg is None else r @ onehot
        return out[..., 0] if seg is None else out

    def best_tau(self, limits, quantize, L_steps, lo=0.0, hi=0.5):
        from scipy.optimize import minimize_scalar

        f = lambda tau: float(np.sum(self.residual_sq(limits, quantize, L_steps, tau)))
        r = minimize_scalar(f, bounds=(lo, hi), method="bounded", options={"xatol": 1e-5})
        f0 = f(0.0)
        return (0.0, f0) if f0 <= r.fun else (float(r.x), float(r.fun))


TAUS = np.concatenate([[0.0], np.geomspace(0.005, 0.5, 30)])


def fit_actuation(rec: Recording, base: PlantConfig, robot: RobotConfig, n_boot: int, rng):
    fit = _ActuationFit(rec, base, robot)
    u_abs, w_abs = np.abs(rec.cmd["u"]), np.abs(rec.cmd["w"])
    moving = np.abs(fit.ds).sum() > 0.05
    if not moving:
        note = "the robot hardly moved (odometry travel < 5 cm): record steps in u and w"
        return {k: Estimate(None, determined=False, note=note) for k in ("cmd_latency", "lag_tau", "limits",
                                                                         "quantize")}, {}
    combos = [(lim, q) for lim in ("spec", "firmware", "none") for q in (False, True)]
    Ls = np.arange(0, int(MAX_FIT_LATENCY / DT_FIT) + 1)
    sse = {}
    for lim, q in combos:
        g = fit.grid(lim, q, Ls, TAUS)
        a, b = np.unravel_index(np.argmin(g), g.shape)
        sse[(lim, q)] = (int(Ls[a]), float(TAUS[b]), float(g[a, b]))
    (lim, q), (L0, _, _) = min(sse.items(), key=lambda kv: kv[1][2])

    # The best limit set and truncation on a fine local grid, per 10-s segment (for the intervals).
    Lg = np.arange(max(0, L0 - 15), L0 + 16)
    t0 = max(sse[(lim, q)][1], 0.004)
    taus = np.unique(np.concatenate([[0.0], np.geomspace(t0 / 2.5, t0 * 2.5, 41)]))
    seg = _segments(fit.t_mid)
    n_seg = seg.max() + 1
    grid = fit.grid(lim, q, Lg, taus, seg, n_seg)
    a, b = np.unravel_index(np.argmin(grid.sum(axis=2)), grid.shape[:2])
    L = int(Lg[a])
    tau, best_sse = fit.best_tau(lim, q, L, taus[max(b - 1, 0)], taus[min(b + 1, len(taus) - 1)])
    best_sse = min(best_sse, float(grid[a, b].sum()))
    sse[(lim, q)] = (L, tau, best_sse)
    lat_b, tau_b = [], []
    for _ in _draws(n_boot):
        wts = np.bincount(rng.integers(0, n_seg, n_seg), minlength=n_seg).astype(float)
        a, b = np.unravel_index(np.argmin(grid @ wts), grid.shape[:2])
        lat_b.append(Lg[a] * DT_FIT)
        tau_b.append(taus[b])
    # (percentile intervals of the grid's argmin, widened to hold the refined point estimate)
    q_lat = np.quantile(lat_b + [L * DT_FIT], [0.025, 0.975])
    q_tau = np.quantile(tau_b, [0.025, 0.975])
    q_tau = (min(q_tau[0], tau), max(q_tau[1], tau))
    n_int = len(fit.ds)
    rms = math.sqrt(best_sse / n_int)
    est = {"cmd_latency": Estimate(L * DT_FIT, float(q_lat[0]), float(q_lat[1]),
                                   note=f"rms residual {rms * 1e3:.2f} mm per odometry interval"),
           "lag_tau": Estimate(tau, float(q_tau[0]), float(q_tau[1]))}
    # Limits: only commands beyond a limit tell the sets apart.
    fw_u, fw_w = LIMIT_SETS["firmware"]
    sp_u, sp_w = LIMIT_SETS["spec"]
    by_lim = {l: min(sse[(l, q)][2], sse[(l, not q)][2]) for l in ("spec", "firmware", "none")}
    if not (np.any(u_abs > fw_u + 0.005) or np.any(w_abs > fw_w + 0.01)):
        est["limits"] = Estimate(None, determined=False,
                                 note=f"no command beyond the firmware's limits ({fw_u} m/s, {fw_w} rad/s)")
    else:
        ranked = sorted(by_lim, key=by_lim.get)
        clear = by_lim[ranked[1]] > 1.05 * by_lim[ranked[0]]
        beyond_spec = np.any(u_abs > sp_u + 0.005) or np.any(w_abs > sp_w + 0.01)
        if clear and (ranked[0] != "none" or beyond_spec):
            est["limits"] = Estimate(ranked[0], note="residual " + ", ".join(
                f"{l} {math.sqrt(by_lim[l] / n_int) * 1e3:.2f} mm" for l in ranked))
        else:
            est["limits"] = Estimate(None, determined=False, note="the limit sets fit alike (" + ", ".join(
                f"{l} {math.sqrt(by_lim[l] / n_int) * 1e3:.2f} mm" for l in ranked) + ")")
    s_q, s_nq = sse[(lim, True)][2], sse[(lim, False)][2]
    lo_q, hi_q = sorted((s_q, s_nq))
    if hi_q > 1.02 * lo_q:
        est["quantize"] = Estimate(bool(s_q < s_nq), note=f"residual truncated {math.sqrt(s_q / n_int) * 1e3:.3f} "
                                                          f"mm, not {math.sqrt(s_nq / n_int) * 1e3:.3f} mm")
    else:
        est["quantize"] = Estimate(None, determined=False,
                                   note="truncated and exact commands fit alike (commands on 0.01 steps?)")
    return est, {"odometry_intervals": n_int, "rms_residual_m": rms, "segments": int(n_seg)}


# ---------------------------------------------------------------------------
# Wheels: scales, track, random slip (against ground truth)
# ---------------------------------------------------------------------------

class _Huber:
    """``min sum huber(sqrt(w) (A x - b) / scale)`` s.t. ``lo <= x <= hi`` (cvxpy), with the weighted ``A``
    and ``b`` as parameters (DPP): built once, solved again for each bootstrap resample."""

    def __init__(self, n: int, k: int, lo: float, hi: float, scale: float):
        import cvxpy as cp

        self.A, self.b = cp.Parameter((n, k)), cp.Parameter(n)
        self.x = cp.Variable(k)
        self.prob = cp.Problem(cp.Minimize(cp.sum(cp.huber((self.A @ self.x - self.b) / scale, 3.0))),
                               [self.x >= lo, self.x <= hi])

    def solve(self, A, b, weights=None):
        import cvxpy as cp

        sw = np.sqrt(np.ones(len(b)) if weights is None else weights)
        self.A.value, self.b.value = A * sw[:, None], b * sw
        self.prob.solve(solver=cp.CLARABEL)
        if self.x.value is None or self.prob.status not in ("optimal", "optimal_inaccurate"):
            return None
        return np.asarray(self.x.value, float)


def fit_wheels(rec: Recording, robot: RobotConfig, n_boot: int, rng):
    names = ("wheel_scale_left", "wheel_scale_right", "track_scale", "slip_sigma")
    if rec.truth is None:
        note = "needs a ground-truth pose (motion capture or AMCL): --truth-topic"
        return {k: Estimate(None, determined=False, note=note) for k in names}, {}
    od, tr = rec.odom, rec.truth
    t = np.sort(od["stamp"])
    order = np.argsort(od["stamp"])
    inside = (t >= tr["stamp"].min()) & (t <= tr["stamp"].max())
    ts, tpsi = np.argsort(tr["stamp"]), np.unwrap(tr["psi"][np.argsort(tr["stamp"])])
    xt = np.interp(t, tr["stamp"][ts], tr["x"][ts])
    yt = np.interp(t, tr["stamp"][ts], tr["y"][ts])
    pt = np.interp(t, tr["stamp"][ts], tpsi)
    ds_o, dp_o = _arc_increments(od["x"][order], od["y"][order], od["psi"][order])
    ds_t, dp_t = _arc_increments(xt, yt, pt)
    ok = inside[:-1] & inside[1:]
    h = 0.5 * robot.track
    R, L = ds_o + h * dp_o, ds_o - h * dp_o  # the encoders' travel of each wheel
    if np.sum(np.abs(ds_o[ok])) < 0.2 or np.sum(np.abs(dp_o[ok])) < 1.0:
        note = "too little motion under ground truth (needs 0.2 m of travel and 1 rad of turning)"
        return {k: Estimate(None, determined=False, note=note) for k in names}, {}
    tm = 0.5 * (t[:-1] + t[1:])
    Ri, Li, dsi, segi = R[ok], L[ok], ds_t[ok], _segments(tm[ok])  # per interval (for the random slip)
    # Sums over 0.5-s blocks: the same linear model (of summed travels), a smaller problem.
    blk = np.floor((tm[ok] - tm[ok][0]) / BLOCK).astype(int)
    bsum = lambda v: np.bincount(blk, weights=v)
    R, L, ds_t, dp_t = bsum(R[ok]), bsum(L[ok]), bsum(ds_t[ok]), bsum(dp_t[ok])
    keep = np.bincount(blk) > 0
    R, L, ds_t, dp_t = R[keep], L[keep], ds_t[keep], dp_t[keep]
    ok = np.ones(len(R), bool)
    seg = _segments(np.arange(len(R)) * BLOCK + tm[0])
    A1, b1 = 0.5 * np.column_stack([R, L]), ds_t

    mad = lambda v: float(np.median(np.abs(v - np.median(v)))) or 1e-6
    fit_s = _Huber(len(b1), 2, 0.5, 2.0, mad(b1))
    fit_q = _Huber(len(b1), 1, 0.5, 2.0, mad(dp_t[ok]))

    def scales(wts=None):
        s = fit_s.solve(A1, b1, wts)
        if s is None:
            return None
        # true turn = (s_r R - s_l L) / (track track_scale): linear in 1 / track_scale
        q = fit_q.solve(((s[0] * R[ok] - s[1] * L[ok]) / robot.track)[:, None], dp_t[ok], wts)
        return None if q is None else (s[0], s[1], 1.0 / q[0])

    s_r, s_l, ts_ = scales()
    res = b1 - A1 @ np.array([s_r, s_l])
    # Random slip: each wheel's speed off by a N(0, sigma^2) fraction per control period, so an interval's
    # arc error has variance sigma^2 (R^2 + L^2) / 4 (the ground truth's own noise adds to it).
    e2 = (dsi - 0.5 * (s_r * Ri + s_l * Li)) ** 2
    den = 0.25 * (Ri ** 2 + Li ** 2)
    boots = {k: [] for k in names}
    ids = np.unique(seg)
    for _ in _draws(n_boot):
        wts = np.bincount(rng.choice(ids, len(ids)), minlength=ids.max() + 1).astype(float)[seg]
        r = scales(wts)
        if r is None:
            continue
        boots["wheel_scale_right"].append(r[0])
        boots["wheel_scale_left"].append(r[1])
        boots["track_scale"].append(r[2])
    idi = np.unique(segi)
    for _ in _draws(n_boot):
        wi = np.bincount(rng.choice(idi, len(idi)), minlength=idi.max() + 1).astype(float)[segi]
        boots["slip_sigma"].append(math.sqrt(np.sum(wi * e2) / np.sum(wi * den)))
    slip2 = float(np.sum(e2) / np.sum(den))
    vals = {"wheel_scale_right": s_r, "wheel_scale_left": s_l, "track_scale": ts_, "slip_sigma": math.sqrt(slip2)}
    est = {}
    for k in names:
        b = np.array(boots[k])
        lo, hi = (np.quantile(b, [0.025, 0.975]) if len(b) >= 10 else (None, None))
        note = "effective: systematic slip folded in" if k.startswith("wheel") else (
            "upper bound: the ground truth's own noise counts as slip" if k == "slip_sigma" else "")
        est[k] = Estimate(float(vals[k]), None if lo is None else float(lo), None if hi is None else float(hi),
                          note=note)
    return est, {"truth_blocks": int(len(b1)), "rms_arc_residual_m": float(np.sqrt(np.mean(res ** 2)))}


# ---------------------------------------------------------------------------
# Timing of odometry and scans, and range noise
# ---------------------------------------------------------------------------

def _rate_and_age(t, stamp, what, n_boot, rng):
    order = np.argsort(stamp)
    d = np.diff(stamp[order])
    d = d[d > 0]
    if len(d) < 5:
        return None, None, f"too few {what} messages"
    period = float(np.median(d))
    age = t - stamp
    seg = _segments(stamp)
    rate = Estimate(1.0 / period)
    lo, hi = _boot(seg[order][1:][np.diff(stamp[order]) > 0], lambda w: 1.0 / _wmedian(d, w), n_boot, rng)
    rate.lo, rate.hi = lo, hi
    med = float(np.median(age))
    if not (0.0 <= med < 1.0):
        lat = Estimate(None, determined=False,
                       note=f"receive time - stamp is {med:.3f} s: the recorder's and the robot's clocks differ")
    else:
        lo, hi = _boot(seg, lambda w: _wmedian(age, w), n_boot, rng)
        lat = Estimate(med, lo, hi, note="receive time - header stamp (shared clock assumed)")
    return rate, lat, d


def _wmedian(x, w):
    keep = w > 0
    x, w = x[keep], w[keep]
    if len(x) == 0:
        return np.nan
    o = np.argsort(x)
    c = np.cumsum(w[o])
    return float(x[o][np.searchsorted(c, 0.5 * c[-1])])


def fit_timing(rec: Recording, n_boot, rng):
    est = {}
    od = rec.odom
    rate, lat, _ = _rate_and_age(od["t"], od["stamp"], "odometry", n_boot, rng)
    if rate is None:
        est["odom_rate"] = Estimate(None, determined=False, note=lat)
    else:
        est["odom_rate"], est["odom_latency"] = rate, lat
    sc = rec.scan
    if sc is None:
        for k in ("scan_rate", "scan_latency", "scan_drop", "scan_rolling"):
            est[k] = Estimate(None, determined=False, note="no scan topic in the recording")
        return est
    rate, lat, d = _rate_and_age(sc["t"], sc["stamp"], "scan", n_boot, rng)
    if rate is None:
        est["scan_rate"] = Estimate(None, determined=False, note=lat)
        return est
    est["scan_rate"], est["scan_latency"] = rate, lat
    period = 1.0 / rate.value
    gaps = np.round(d / period).astype(int)
    lost = int(np.sum(np.maximum(gaps - 1, 0)))
    drop = lost / (lost + len(d))
    # A binomial interval (Wilson) on the share of lost scans.
    n_all, z = lost + len(d), 1.96
    c = (drop + z * z / (2 * n_all)) / (1 + z * z / n_all)
    hw = z * math.sqrt(drop * (1 - drop) / n_all + z * z / (4 * n_all * n_all)) / (1 + z * z / n_all)
    est["scan_drop"] = Estimate(drop, max(0.0, c - hw), min(1.0, c + hw), note=f"{lost} of {n_all} scans lost")
    est["scan_rolling"] = Estimate(bool(sc["time_increment"] > 0),
                                   note=f"time_increment {sc['time_increment']:.3g} s per beam")
    return est


def fit_noise(rec: Recording, n_boot, rng):
    if rec.scan is None:
        return {"noise_sigma": Estimate(None, determined=False, note="no scan topic in the recording")}, {}
    od = rec.odom
    o = np.argsort(od["stamp"])
    t, x, y, p = od["stamp"][o], od["x"][o], od["y"][o], np.unwrap(od["psi"][o])
    step = np.hypot(np.diff(x), np.diff(y)) + 0.08 * np.abs(np.diff(p))
    still = step < 1e-5
    # Runs of still intervals at least STILL_TIME long.
    windows, start = [], None
    for i, s in enumerate(np.append(still, False)):
        if s and start is None:
            start = i
        elif not s and start is not None:
            if t[i] - t[start] >= STILL_TIME:
                windows.append((t[start], t[i]))
            start = None
    sc = rec.scan
    groups = []
    for a, b in windows:
        inside = (sc["stamp"] - sc["scan_time"] >= a) & (sc["stamp"] <= b)
        if inside.sum() >= 3:
            groups.append(sc["ranges"][inside])
    if not groups:
        return {"noise_sigma": Estimate(None, determined=False,
                                        note="no 3 scans while the robot stood still for 1 s in front of "
                                             "something: stand still a few seconds facing a wall")}, {}
    devs, dofs = [], []
    for g in groups:
        valid = np.all(g > 0, axis=0)
        if valid.sum() == 0:
            continue
        r = g[:, valid]
        devs.append(np.sum((r - r.mean(axis=0)) ** 2, axis=0))
        dofs.append(np.full(valid.sum(), r.shape[0] - 1.0))
    if not devs:
        return {"noise_sigma": Estimate(None, determined=False,
                                        note="no beam returned in every scan while standing still")}, {}
    dev, dof = np.concatenate(devs), np.concatenate(dofs)
    sigma = math.sqrt(dev.sum() / dof.sum())
    boots = []
    for _ in _draws(n_boot):
        i = rng.integers(0, len(dev), len(dev))
        boots.append(math.sqrt(dev[i].sum() / dof[i].sum()))
    lo, hi = np.quantile(boots, [0.025, 0.975])
    return ({"noise_sigma": Estimate(sigma, float(lo), float(hi), note=f"{len(dev)} beams over {len(groups)} "
                                                                           f"still window(s)")},
            {"still_windows": len(groups), "noise_beams": int(len(dev))})


# ---------------------------------------------------------------------------

def calibrate(rec: Recording, base: PlantConfig, robot: RobotConfig | None = None, *, n_boot: int = 200,
              seed: int = 0, budget: float = STAGE_SECONDS, progress=None) -> Calibration:
    """Fit the plant of a recording; fields it cannot determine keep ``base``'s values.  Each stage's bootstrap
    stops at ``budget`` seconds (the intervals then come from fewer resamples, said in ``fit``); ``progress``,
    if given, is called with each stage's name as it ends (timing, actuation, wheels, noise)."""
    robot = robot or RobotConfig()
    rng = np.random.default_rng(seed)
    cal = Calibration(base=base, bag={"path": rec.path, "sha256": rec.sha256, "storage": rec.storage,
                                      "duration": round(rec.duration, 3), "topics": rec.names})
    stages = (("timing", lambda: (fit_timing(rec, n_boot, rng), {})),
              ("actuation", lambda: fit_actuation(rec, base, robot, n_boot, rng)),
              ("wheels", lambda: fit_wheels(rec, robot, n_boot, rng)),
              ("noise", lambda: fit_noise(rec, n_boot, rng)))
    cuts = {}
    try:
        for name, fn in stages:
            _stage["deadline"], _stage["cut"] = time.monotonic() + budget, []
            est, figs = fn()
            cal.estimates.update(est)
            cal.fit.update(figs)
            cuts[name] = list(_stage["cut"])
            if progress is not None:
                progress(name)
    finally:
        _stage["deadline"] = math.inf
    short = {k: min(v) for k, v in cuts.items() if v}
    if short:
        cal.fit["bootstrap_cut"] = {k: f"{v} of {n_boot} resamples: the stage's {budget:g} s budget ran out"
                                    for k, v in short.items()}
    if cal.estimates.get("wheel_scale_left", Estimate(None, determined=False)).determined:
        for k in ("slip_left", "slip_right"):
            cal.estimates[k] = Estimate(0.0, note="folded into the wheel scales (the two cannot be told apart)")
    # Keep the result a valid plant: a value outside PlantConfig's range is reported, not used.
    for k, e in list(cal.estimates.items()):
        if e.determined:
            try:
                base.replace(**{k: e.value})
            except (ValueError, TypeError) as exc:
                cal.estimates[k] = Estimate(None, determined=False, note=f"fit {e.value!r} is not a valid value: {exc}")
    return cal


def write_profile(cal: Calibration, path, name: str | None = None, lidar=None) -> Path:
    """Write the calibrated plant as a profile file (sources and provenance included); atomic.  ``lidar``: the
    base profile's LiDAR, kept (a recording does not fit its geometry)."""

    import yaml

    path = Path(path)
    name = name or path.stem
    plant = cal.plant()
    sources = {}
    for k, e in cal.estimates.items():
        if k in asdict(plant):
            sources[k] = (f"fit to {Path(cal.bag['path']).name}: {e.text()}" if e.determined
                          else f"base profile value; {e.text()}")
    data = {"name": name,
            "description": f"Calibrated from {Path(cal.bag['path']).name} ({cal.bag['duration']:.0f} s)",
            "plant": asdict(plant), **({"lidar": asdict(lidar)} if lidar is not None else {}),
            "sources": {**sources, **({f"lidar.{k}": "base profile value" for k in asdict(lidar)}
                                      if lidar is not None else {})},
            "calibration": {"bag": cal.bag["path"], "bag_sha256": cal.bag["sha256"], "storage": cal.bag["storage"],
                            "topics": cal.bag["topics"], "toolkit_version": __version__,
                            "date": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
                            "fit": {k: (round(v, 9) if isinstance(v, float) else v) for k, v in cal.fit.items()},
                            "not_determined": cal.undetermined}}
    try:
        Profile.model_validate(data)
    except Exception as exc:  # the name, say
        raise InputError(f"--out {path}: {exc}") from None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with replaced_whole(path, path.with_name(f".{path.name}.partial")) as tmp:
            tmp.write_text("# Written by smc-tune calibrate: every fitted number names the fit, the others the "
                           "base.\n" + yaml.safe_dump(data, sort_keys=False, width=110))
    except OSError as exc:
        raise InputError(f"cannot write {path}: {exc.strerror or exc}") from None
    return path
