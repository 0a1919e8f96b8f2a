"""Draw the tuning guide's figures (docs/tuning.md) with the toolkit's own simulator.

    python docs/figures/make.py          # writes docs/figures/*.png (about 20 s)

Every run is the ideal plant (the paper's reading: no latency, no noise) unless the caption says otherwise, so
that what a setting does is not hidden by one draw of the robot's random effects.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from smc_tune.model.scenario import load_scenario  # noqa: E402
from smc_tune.runtime.params import load_gains
from smc_tune.runtime.records import ControllerSettings
from smc_tune.sim import SimConfig, default_config, simulate  # noqa: E402

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
PAPER = np.array([1.0, 0.5, 1e-6, 0.01])


def _err(tr, b):
    return np.hypot(tr["ex"][b, 0], tr["ey"][b, 0])


def integral_gain():
    """lambda_i / lambda_p: how fast the surface pulls the error in (the paper's free circle)."""
    rows = np.array([[1.0, li, 1e-6, 0.01] for li in (0.2, 0.5, 1.2)])
    res = simulate(rows, ["paper_circle_free"], SimConfig(), traces=True)
    tr = res.traces
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4))
    for i, li in enumerate((0.2, 0.5, 1.2)):
        label = f"lambda_i = {li}" + (" (paper)" if li == 0.5 else "")
        a.plot(tr["t"][i, 0], _err(tr, i), label=label)
        b.plot(tr["hx"][i, 0], tr["hy"][i, 0], label=label)
    b.plot(tr["hdx"][0, 0], tr["hdy"][0, 0], "k--", lw=1, label="reference")
    a.set(xlabel="t [s]", ylabel="|e| [m]", title="position error of the tracked point", xlim=(0, 40))
    b.set(xlabel="x [m]", ylabel="y [m]", title="path of the tracked point", aspect="equal")
    a.legend(), b.legend(fontsize=8)
    fig.suptitle("lambda_p = 1, lambda_d = 1e-6, k = 0.01, ideal plant")
    fig.tight_layout()
    fig.savefig(HERE / "integral_gain.png", dpi=110)


def switching_gain():
    """k and the switching function: the discontinuous term's size, and chattering in w."""
    cases = [("k = 0.01, sign (paper)", 0.01, "sign"), ("k = 0.1, sign", 0.1, "sign"),
             ("k = 0.1, sat, phi = 0.05", 0.1, "sat")]
    fig, axes = plt.subplots(1, len(cases), figsize=(12, 3.6), sharey=True)
    for ax, (label, k, sig) in zip(axes, cases):
        cfg = SimConfig(controller=ControllerSettings(sig=sig, phi=0.05))
        res = simulate(np.array([[1.0, 0.5, 1e-6, k]]), ["figure_eight"], cfg, traces=True)
        tr = res.traces
        ax.plot(tr["t"][0, 0], tr["w"][0, 0], lw=0.8)
        ise = float(res.metrics["ise"][0, 0])
        ax.set(title=f"{label}\nISE {ise:.3f}", xlabel="t [s]", xlim=(0, 60))
    axes[0].set_ylabel("w [rad/s]")
    fig.suptitle("angular velocity on the figure-eight (lambda_p = 1, lambda_i = 0.5, lambda_d = 1e-6, ideal plant)")
    fig.tight_layout()
    fig.savefig(HERE / "switching_gain.png", dpi=110)


def root_condition():
    """The stability condition lambda_p^2 > 4 lambda_d lambda_i, in the ratios the law uses."""
    tuned = load_gains(ROOT / "results" / "paper_circle" / "gains.yaml")
    ki = np.logspace(-3, 2, 300)
    fig, ax = plt.subplots(figsize=(5.5, 4.5))
    ax.fill_between(ki, 1e-8, 0.25 / ki, color="tab:green", alpha=0.2, label="real roots: 4 kd ki < 1")
    ax.plot(ki, 0.25 / ki, "g-", lw=1)
    ax.plot(0.5, 1e-6, "ko", label="paper (1, 0.5, 1e-6)")
    ax.plot(tuned.lambda_i / tuned.lambda_p, tuned.lambda_d / tuned.lambda_p, "r^", label="paper study's export")
    ax.set(xscale="log", yscale="log", xlim=(1e-3, 1e2), ylim=(1e-8, 1e2), xlabel="ki = lambda_i / lambda_p",
           ylabel="kd = lambda_d / lambda_p", title="where the sliding surface is stable")
    ax.legend(fontsize=8, loc="upper right")
    fig.tight_layout()
    fig.savefig(HERE / "root_condition.png", dpi=110)


def avoidance_rule():
    """R_o and the avoidance command: the paper's rule against the paper study's, at one box on the circle."""
    gains, settings = load_gains(ROOT / "results" / "paper_circle" / "gains.yaml", with_settings=True)
    sc = load_scenario("paper_circle")
    base = default_config()
    literal = replace(base, controller=ControllerSettings())
    fig, ax = plt.subplots(figsize=(6, 6))
    av = settings.avoidance
    mine = (f"paper study's export ({av.style}: barrier {av.r_o:.2f} m, disk {av.r_o + av.offset:.2f} m)"
            if av.style == "detour" else f"paper study's export (R_o {av.r_o:.2f} m, {av.w_avoid:.2f} rad/s)")
    for label, g, cfg, style in (("paper's gains and rule (R_o 0.15 m, 0.05 m/s, 0.5 rad/s)", PAPER, literal, "C3"),
                                 (mine, gains.as_array(), replace(base, controller=settings), "C0")):
        res = simulate(g[None, :], [sc], cfg, traces=True)
        tr = res.traces
        n = int(np.sum(np.isfinite(tr["x"][0, 0])))
        ax.plot(tr["x"][0, 0][:n], tr["y"][0, 0][:n], style, label=label)
        if res.metrics["collided"][0, 0]:
            ax.plot(tr["x"][0, 0][n - 1], tr["y"][0, 0][n - 1], "x", color=style, ms=12, mew=3)
    ax.plot(tr["hdx"][0, 0], tr["hdy"][0, 0], "k--", lw=1, label="reference")
    for o in sc.obstacle_list():
        cx, cy = o.center
        w, h = o.size
        ax.add_patch(plt.Rectangle((cx - w / 2, cy - h / 2), w, h, color="0.4"))
    ax.set(aspect="equal", xlabel="x [m]", ylabel="y [m]",
           title="paper_circle on the burger plant (x: a contact)")
    ax.legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    fig.savefig(HERE / "avoidance_rule.png", dpi=110)


if __name__ == "__main__":
    for f in (integral_gain, switching_gain, root_condition, avoidance_rule):
        f()
        print(f"wrote docs/figures/{f.__name__}.png")
