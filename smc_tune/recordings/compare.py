"""How well the plant model predicts the robot: a recording replayed through a profile.

``smc-tune compare BAG --profile NAME`` replays the recorded ``/cmd_vel``
through the profile's plant, open loop, from the recorded start pose
(:func:`smc_tune.sim.openloop.replay`), and compares the predicted odometry with
the recorded one (and the predicted true pose with the ground truth, where the
bag has one).  With ``--gains-file`` and ``--scenario`` (a closed-loop recording
of that controller on that scenario) it also runs the simulator, controller in
the loop, from the recorded start, and compares the poses over time.

Two figures of merit:

* the **pose error over time** (absolute: the prediction drifts as errors add
  up, so this is how long a prediction can be trusted from a known start);
* the **relative pose error** at horizons of 1, 2, 5 and 10 s: from every
  anchor (every 0.5 s), the motion predicted over the horizon in the robot's
  frame against the motion recorded, as visual-odometry benchmarks report it.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..model.plant import PlantConfig
from ..model.scenario import scenario_key
from ..model.robot import RobotConfig
from ..runtime.records import N_GAINS
from ..sim import SimConfig, Simulator
from ..sim.openloop import replay
from .bag import Recording

__all__ = ["compare", "relative_errors", "HORIZONS", "TRUST_ERROR"]

HORIZONS = (1.0, 2.0, 5.0, 10.0)  #: [s]
TRUST_ERROR = 0.05  #: a prediction is trusted while its position error stays below this [m]


def _wrap(a):
    return (np.asarray(a) + math.pi) % (2 * math.pi) - math.pi


def relative_errors(t, meas, pred, horizons=HORIZONS, every: float = 0.5) -> dict:
    """Relative pose error of ``pred`` against ``meas`` (each ``(x, y, psi)`` arrays at times ``t``).

    Returns ``{h: {"n", "median", "p95", "heading_median"}}`` (metres, radians).
    """
    x, y, p = meas
    xp, yp, pp = pred
    out = {}
    for h in horizons:
        anchors = np.arange(t[0], t[-1] - h + 1e-9, every)
        if len(anchors) == 0:
            continue
        a = np.searchsorted(t, anchors)
        b = np.searchsorted(t, anchors + h)
        ok = b < len(t)
        a, b = a[ok], b[ok]
        if len(a) == 0:
            continue

        def rel(X, Y, P):
            dx, dy = X[b] - X[a], Y[b] - Y[a]
            c, s = np.cos(P[a]), np.sin(P[a])
            return c * dx + s * dy, -s * dx + c * dy, _wrap(P[b] - P[a])

        m, q = rel(x, y, p), rel(xp, yp, pp)
        e = np.hypot(m[0] - q[0], m[1] - q[1])
        out[h] = {"n": int(len(e)), "median": float(np.median(e)), "p95": float(np.quantile(e, 0.95)),
                  "heading_median": float(np.median(np.abs(_wrap(m[2] - q[2]))))}
    return out


def _drift(t, meas, pred) -> dict:
    e = np.hypot(meas[0] - pred[0], meas[1] - pred[1])
    eh = np.abs(_wrap(meas[2] - pred[2]))
    over = np.nonzero(~(e <= TRUST_ERROR))[0]  # (a non-finite error is no trust either)
    trust = float(t[over[0]] - t[0]) if len(over) else float(t[-1] - t[0])
    return {"t": t, "error": e, "heading_error": eh, "final": float(e[-1]), "max": float(e.max()),
            "rms": float(np.sqrt(np.mean(e ** 2))), "trusted_for": trust, "whole_run": not len(over)}


def compare(rec: Recording, plant: PlantConfig, *, robot: RobotConfig | None = None, profile_name: str = "",
            closed_loop=None, lidar=None) -> dict:
    """Open-loop (and, with ``closed_loop = (gains, settings, scenario, seed)``, closed-loop) prediction errors;
    ``lidar``: the profile's LiDAR for the closed loop (default the LDS-01)."""
    robot = robot or RobotConfig()
    od = rec.odom
    o = np.argsort(od["stamp"])
    t = od["stamp"][o]
    meas = (od["x"][o], od["y"][o], np.unwrap(od["psi"][o]))
    t0 = float(t[0])
    start = (float(meas[0][0]), float(meas[1][0]), float(meas[2][0]))
    rp = replay(rec.cmd["t"], rec.cmd["u"], rec.cmd["w"], plant, robot, start=start, t0=t0, t_end=float(t[-1]) + 0.05)
    xo, yo, po = rp.at(t, "odom")
    pred = (xo, yo, np.unwrap(po))
    res = {"profile": profile_name, "bag": rec.path, "bag_sha256": rec.sha256, "duration": float(t[-1] - t0),
           "open_loop": {"odometry": _drift(t, meas, pred), "rpe_odometry": relative_errors(t, meas, pred)}}
    if rec.truth is not None:
        tr = rec.truth
        ot = np.argsort(tr["stamp"])
        tt = tr["stamp"][ot]
        keep = (tt >= t0) & (tt <= t[-1])
        tt = tt[keep]
        mt = (tr["x"][ot][keep], tr["y"][ot][keep], np.unwrap(tr["psi"][ot][keep]))
        # the true pose starts where the ground truth says (its frame may differ from the odometry's)
        rp_t = replay(rec.cmd["t"], rec.cmd["u"], rec.cmd["w"], plant, robot,
                      start=(float(mt[0][0]), float(mt[1][0]), float(mt[2][0])), t0=float(tt[0]),
                      t_end=float(tt[-1]) + 0.05)
        xt, yt, pt = rp_t.at(tt, "true")
        pt_ = (xt, yt, np.unwrap(pt))
        res["open_loop"]["truth"] = _drift(tt, mt, pt_)
        res["open_loop"]["rpe_truth"] = relative_errors(tt, mt, pt_)
    if closed_loop is not None:
        res["closed_loop"] = _closed_loop(rec, plant, robot, *closed_loop, lidar=lidar)
    return res


def _closed_loop(rec, plant, robot, gains, settings, scenario, seed, lidar=None):
    use_truth = rec.truth is not None
    src = rec.truth if use_truth else rec.odom
    o = np.argsort(src["stamp"])
    t = src["stamp"][o] - src["stamp"][o][0]
    meas = (src["x"][o], src["y"][o], np.unwrap(src["psi"][o]))
    sc = scenario.model_copy(update={"start": scenario.start.model_copy(
        update={"x": float(meas[0][0]), "y": float(meas[1][0]), "psi": float(meas[2][0])}),
        "duration": float(min(scenario.duration, t[-1]))})
    cfg = SimConfig(plant=plant, robot=robot, controller=settings, **({"lidar": lidar} if lidar else {}))
    # (keyed as the scenario the run was recorded from: the same draws, though its start and duration moved)
    sim = Simulator([sc], cfg, seed=seed, keys=[scenario_key(scenario)])
    tr = sim.run(np.asarray(gains, float).reshape(1, N_GAINS), traces=True).traces
    ts = tr["t"][0, 0]
    key = ("x", "y", "psi") if use_truth else ("xo", "yo", "psio")
    px, py, pp = (tr[k][0, 0] for k in key)
    keep = t <= ts[-1]
    pred = tuple(np.interp(t[keep], ts, v) for v in (px, py, np.unwrap(pp)))  # traces are at the control instants
    m = tuple(v[keep] for v in meas)
    return {"against": "ground truth" if use_truth else "odometry", "scenario": scenario.name,
            **{"drift": _drift(t[keep], m, pred)}, "rpe": relative_errors(t[keep], m, pred),
            "path": {"t": t[keep], "x": pred[0], "y": pred[1]}}


def _jsonable(v):
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items() if not isinstance(x, np.ndarray) or x.size < 1}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, (np.floating, np.integer)):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None  # (JSON has no NaN: a number that is not one is null)
    return v


def write_compare(res: dict, rec: Recording, out) -> Path:
    """``compare.json``, ``compare.png`` and ``report.md`` in ``out``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"cannot create {out}: {exc.strerror}") from None
    ol = res["open_loop"]
    fig, ax = plt.subplots(1, 3, figsize=(15, 4.5))
    od = rec.odom
    ax[0].plot(od["x"], od["y"], "k-", lw=1.2, label="recorded odometry")
    if rec.truth is not None:
        ax[0].plot(rec.truth["x"], rec.truth["y"], "g-", lw=1.0, label="recorded ground truth")
    ax[0].set_aspect("equal")
    ax[0].set_xlabel("x [m]")
    ax[0].set_ylabel("y [m]")
    ax[0].set_title("paths")
    d = ol["odometry"]
    ax[1].plot(d["t"], 100 * d["error"], "C0-", label="open loop vs odometry")
    if "truth" in ol:
        ax[1].plot(ol["truth"]["t"], 100 * ol["truth"]["error"], "C2-", label="open loop vs ground truth")
    if "closed_loop" in res:
        cl = res["closed_loop"]
        ax[0].plot(cl["path"]["x"], cl["path"]["y"], "C3--", lw=1.0, label="closed loop, simulated")
        ax[1].plot(cl["drift"]["t"], 100 * cl["drift"]["error"], "C3-", label=f"closed loop vs {cl['against']}")
    ax[1].axhline(100 * TRUST_ERROR, color="0.5", ls=":", lw=1)
    ax[1].set_xlabel("time [s]")
    ax[1].set_ylabel("position error [cm]")
    ax[1].set_title("prediction error from the recorded start")
    ax[1].legend(fontsize=8)
    ax[0].legend(fontsize=8)
    rp = ol["rpe_odometry"]
    hs = sorted(rp)
    ax[2].bar([str(h) for h in hs], [100 * rp[h]["median"] for h in hs], color="C0", label="median")
    ax[2].plot([str(h) for h in hs], [100 * rp[h]["p95"] for h in hs], "kv", label="95th percentile")
    ax[2].set_xlabel("horizon [s]")
    ax[2].set_ylabel("relative position error [cm]")
    ax[2].set_title("open loop: error of the predicted motion")
    ax[2].legend(fontsize=8)
    fig.tight_layout()
    png = out / "compare.png"
    fig.savefig(png.with_name(".compare.png.partial.png"), dpi=110)
    plt.close(fig)
    os.replace(png.with_name(".compare.png.partial.png"), png)
    (out / "compare.json").write_text(json.dumps(_jsonable(res), indent=1, allow_nan=False))
    (out / "report.md").write_text(summary_text(res) + "\n\n![prediction errors](compare.png)\n")
    return out


def summary_text(res: dict) -> str:
    ol = res["open_loop"]
    d = ol["odometry"]
    lines = [f"# How well {res['profile'] or 'the profile'} predicts {Path(res['bag']).name}", "",
             f"Open loop (recorded commands through the plant, from the recorded start), {res['duration']:.1f} s:"]
    trust = ("the whole run" if d["whole_run"] else f"{d['trusted_for']:.1f} s")
    lines.append(f"- against the odometry: error {100 * d['final']:.1f} cm at the end (max {100 * d['max']:.1f} cm, "
                 f"rms {100 * d['rms']:.1f} cm); below {100 * TRUST_ERROR:.0f} cm for {trust}")
    if "truth" in ol:
        g = ol["truth"]
        trust = ("the whole run" if g["whole_run"] else f"{g['trusted_for']:.1f} s")
        lines.append(f"- against the ground truth: error {100 * g['final']:.1f} cm at the end (max "
                     f"{100 * g['max']:.1f} cm); below {100 * TRUST_ERROR:.0f} cm for {trust}")
    lines.append("- relative error of the predicted motion (odometry), median / 95th percentile:")
    for h, r in sorted(ol["rpe_odometry"].items()):
        lines.append(f"  - over {h:g} s: {100 * r['median']:.2f} / {100 * r['p95']:.2f} cm, heading "
                     f"{math.degrees(r['heading_median']):.2f} deg ({r['n']} anchors)")
    if "closed_loop" in res:
        cl = res["closed_loop"]
        d = cl["drift"]
        trust = ("the whole run" if d["whole_run"] else f"{d['trusted_for']:.1f} s")
        lines.append(f"\nClosed loop (the controller in the simulator, {cl['scenario']}, from the recorded start), "
                     f"against the {cl['against']}: error {100 * d['final']:.1f} cm at the end (max "
                     f"{100 * d['max']:.1f} cm); below {100 * TRUST_ERROR:.0f} cm for {trust}")
    return "\n".join(lines)
