"""Reports: a finished study's results folder -> ``report.md`` + PNG figures + ``report.html``.

Reports only read what the study wrote (``summary.json``, ``traces/``,
``sweeps/``, ``journal/``); they never simulate or search.
"""

from __future__ import annotations

import base64
import csv
import html
import json
import math
from pathlib import Path

import numpy as np

from .errors import InputError

__all__ = ["write_report"]

GAINS = ("lambda_p", "lambda_i", "lambda_d", "k")
SYMBOL = {"lambda_p": "λp", "lambda_i": "λi", "lambda_d": "λd", "k": "k", "r_o": "R_o",
          "u_avoid": "u_avoid", "w_avoid": "w_avoid", "release": "release", "hold_time": "hold", "phi": "φ"}


def _read_csv(path: Path) -> dict:
    with path.open() as fh:
        rows = list(csv.reader(fh))
    head, data = rows[0], np.array(rows[1:], dtype=float) if len(rows) > 1 else np.zeros((0, len(rows[0])))
    return {h: data[:, j] for j, h in enumerate(head)}


def _fmt(v, nd=4):
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, (int, np.integer)):
        return str(v)
    if not math.isfinite(v):
        return "-"
    a = abs(v)
    if a != 0 and (a < 1e-3 or a >= 1e5):
        return f"{v:.3g}"
    return f"{v:.{nd}g}"


# ---------------------------------------------------------------------------
# Figures
# ---------------------------------------------------------------------------

def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _shade(ax, t, mode, color, label):
    on = mode > 0.5
    if not on.any():
        return
    edges = np.flatnonzero(np.diff(np.r_[0, on.astype(int), 0]))
    dt = t[1] - t[0] if len(t) > 1 else 0.1
    for i, (a, b) in enumerate(zip(edges[::2], edges[1::2])):
        ax.axvspan(t[a], t[b - 1] + dt, color=color, alpha=0.18, lw=0, label=label if i == 0 else None)


def _footprint(ax, x, y, psi, cfg, color, lw=0.8):
    from matplotlib.patches import Circle, Polygon

    rb = cfg["robot"]
    if rb["footprint"] == "circle":
        ax.add_patch(Circle((x, y), rb["radius"], fill=False, ec=color, lw=lw))
        return
    c, s = math.cos(psi), math.sin(psi)
    cx, cy = x + rb["rect_offset"] * c, y + rb["rect_offset"] * s
    hl, hw = rb["length"] / 2, rb["width"] / 2
    pts = [(cx + a * hl * c - b * hw * s, cy + a * hl * s + b * hw * c)
           for a, b in ((1, 1), (-1, 1), (-1, -1), (1, -1))]
    ax.add_patch(Polygon(pts, closed=True, fill=False, ec=color, lw=lw))


def _obstacles(ax, scenario):
    from matplotlib.patches import Circle, Polygon

    for ob in scenario.obstacle_list():
        if ob.kind == "box":
            ax.add_patch(Polygon(ob.corners(), closed=True, fc="#8d6e63", ec="#4e342e", alpha=0.85))
        else:
            ax.add_patch(Circle(ob.center, ob.radius, fc="#8d6e63", ec="#4e342e", alpha=0.85))


def _fig_trajectory(path, scenario, base, tuned, names, summary):
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.2, 6.0))
    ax.plot(base["hdx"], base["hdy"], "k--", lw=1, label="reference h_d")
    ax.plot(base["hx"], base["hy"], color="#d62728", lw=1.4, label=f"{names[0]}")
    ax.plot(tuned["hx"], tuned["hy"], color="#1f77b4", lw=1.4, label=f"{names[1]}")
    _obstacles(ax, scenario)
    cfg = summary["config"]
    for tr, color in ((base, "#d62728"), (tuned, "#1f77b4")):
        for tt in np.arange(0, tr["t"][-1], 15.0):
            i = int(np.searchsorted(tr["t"], tt))
            _footprint(ax, tr["x"][i], tr["y"][i], tr["psi"][i], cfg, color, lw=0.6)
        hit = np.flatnonzero(tr["clearance"] < 0)
        if hit.size:
            i = hit[0]
            _footprint(ax, tr["x"][i], tr["y"][i], tr["psi"][i], cfg, color, lw=2.0)
            ax.annotate(f"contact at {tr['t'][i]:.1f} s", (tr["x"][i], tr["y"][i]), xytext=(10, -25),
                        textcoords="offset points", color=color, fontsize=8,
                        arrowprops={"arrowstyle": "->", "color": color})
    ax.plot(base["hx"][0], base["hy"][0], "ko", ms=4, label="start")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(f"{scenario.name}: tracked point, footprint every 15 s")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _fig_signal(path, key, ylabel, title, base, tuned, names):
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7.5, 2.8))
    _shade(ax, base["t"], base["mode"], "#d62728", f"avoiding ({names[0]})")
    _shade(ax, tuned["t"], tuned["mode"], "#1f77b4", f"avoiding ({names[1]})")
    ax.plot(base["t"], base[key], color="#d62728", lw=1.0, label=names[0])
    ax.plot(tuned["t"], tuned[key], color="#1f77b4", lw=1.0, label=names[1])
    ax.set_xlabel("t [s]")
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=4, loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _fig_convergence(path, summary):
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.5, 3.6))
    for o in summary["optimizers"]:
        h = [(n, b) for n, b, _ in o.get("history", []) if b is not None]
        if not h:
            continue
        n, b = zip(*h)
        ax.step(n, b, where="post", label=o["name"])
    bj = summary["baseline"]["train"]["objective"]
    if bj is not None and summary["baseline"]["train"]["feasible"]:  # a colliding baseline has no score
        ax.axhline(bj, color="k", ls=":", lw=1, label="baseline (paper)")
    ax.set_xlabel("evaluations")
    ax.set_ylabel("best feasible training objective")
    ax.set_yscale("log")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    ax.set_title("Convergence (feasible candidates only)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _best_path(o):
    """Gains of the best-so-far candidates of an optimizer, from its history."""
    pts = [x[:4] for _, b, x in o.get("history", []) if x is not None]
    return np.array(pts) if pts else None


def _fig_landscape(path, out, summary, sweep_name, sweep):
    plt = _plt()
    data = _read_csv(out / sweep["file"])
    a, b = sweep["params"]
    xs, ys = np.unique(data[a]), np.unique(data[b])
    Z = np.full((len(ys), len(xs)), np.nan)
    ix = np.searchsorted(xs, data[a])
    iy = np.searchsorted(ys, data[b])
    F = np.zeros_like(Z)
    Z[iy, ix] = data["objective"]
    F[iy, ix] = data["feasible"]
    fig, ax = plt.subplots(figsize=(6.4, 5.0))
    m = ax.pcolormesh(xs, ys, np.log10(Z), shading="nearest", cmap="viridis")
    fig.colorbar(m, ax=ax, label="log10 training objective (hatched: infeasible)")
    if (F < 0.5).any():
        ax.contourf(xs, ys, (F < 0.5).astype(float), levels=[0.5, 1.5], colors="none", hatches=["///"])
    for o in summary["optimizers"]:
        P = _best_path(o)
        if P is not None and len(P):
            j, k = GAINS.index(a), GAINS.index(b)
            ax.plot(P[:, j], P[:, k], ".-", lw=1, ms=3, label=f"{o['name']} (best-so-far path)")
    base = summary["baseline"]["gains"]
    ax.plot(base[a], base[b], "r*", ms=12, label="paper gains")
    if summary.get("best"):
        bo = [o for o in summary["optimizers"] if o["name"] == summary["best"]][0]
        ax.plot(bo["gains"][a], bo["gains"][b], "w*", ms=12, mec="k", label=f"best ({bo['name']})")
    if sweep["log"]:
        ax.set_xscale("log")
        ax.set_yscale("log")
    ax.set_xlabel(SYMBOL.get(a, a))
    ax.set_ylabel(SYMBOL.get(b, b))
    ax.set_title(f"Sweep '{sweep_name}' (other gains at the paper's values)", fontsize=10)
    ax.legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


# ---------------------------------------------------------------------------
# Document
# ---------------------------------------------------------------------------

class _Doc:
    def __init__(self):
        self.blocks = []

    def h(self, level, text):
        self.blocks.append(("h", level, text))

    def p(self, text):
        self.blocks.append(("p", text))

    def table(self, head, rows):
        self.blocks.append(("table", head, rows))

    def img(self, name, caption):
        self.blocks.append(("img", name, caption))

    def markdown(self) -> str:
        out = []
        for b in self.blocks:
            if b[0] == "h":
                out.append("#" * b[1] + " " + b[2])
            elif b[0] == "p":
                out.append(b[1])
            elif b[0] == "table":
                out.append("| " + " | ".join(b[1]) + " |")
                out.append("|" + "|".join("---" for _ in b[1]) + "|")
                for r in b[2]:
                    out.append("| " + " | ".join(str(c) for c in r) + " |")
            else:
                out.append(f"![{b[2]}]({b[1]})\n\n*{b[2]}*")
            out.append("")
        return "\n".join(out)

    def html(self, folder: Path, title: str) -> str:
        out = [f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>",
               "<style>body{font-family:sans-serif;max-width:1000px;margin:2em auto;padding:0 1em;"
               "line-height:1.45}table{border-collapse:collapse;font-size:0.85em;margin:1em 0}"
               "td,th{border:1px solid #ccc;padding:3px 7px;text-align:right}th{background:#f3f3f3}"
               "td:first-child{text-align:left}img{max-width:100%}figcaption{color:#555;font-size:0.9em}"
               "</style></head><body>"]
        for b in self.blocks:
            if b[0] == "h":
                out.append(f"<h{b[1]}>{html.escape(b[2])}</h{b[1]}>")
            elif b[0] == "p":
                out.append(f"<p>{_inline(b[1])}</p>")
            elif b[0] == "table":
                out.append("<table><tr>" + "".join(f"<th>{html.escape(h)}</th>" for h in b[1]) + "</tr>")
                for r in b[2]:
                    out.append("<tr>" + "".join(f"<td>{_inline(str(c))}</td>" for c in r) + "</tr>")
                out.append("</table>")
            else:
                data = base64.b64encode((folder / b[1]).read_bytes()).decode()
                out.append(f"<figure><img alt='{html.escape(b[2])}' src='data:image/png;base64,{data}'>"
                           f"<figcaption>{html.escape(b[2])}</figcaption></figure>")
        out.append("</body></html>")
        return "\n".join(out)


def _inline(text: str) -> str:
    t = html.escape(text)
    # **bold** and `code`
    parts = t.split("**")
    t = "".join(f"<b>{p}</b>" if i % 2 else p for i, p in enumerate(parts))
    parts = t.split("`")
    return "".join(f"<code>{p}</code>" if i % 2 else p for i, p in enumerate(parts))


def _rows(summary):
    extra = [summary["baseline_ideal"]] if summary.get("baseline_ideal") else []
    return [summary["baseline"]] + extra + summary["optimizers"]


def _contact(part: dict) -> str | None:
    """'contact at 20.7 s on paper_circle' for the first scenario a run touched, else None."""
    for sc, m in part.get("scenarios", {}).items():
        if m.get("collided", 0) > 0.5:
            return f"contact at {m['collision_time']:.1f} s on {sc}"
    return None


def _fmt_j(part: dict | None) -> str:
    """An objective, or the contact that leaves a run without one."""
    if part is None:
        return "-"
    if part.get("objective") is None:
        return _contact(part) or "-"
    return _fmt(part["objective"])


def write_report(results_dir) -> Path:
    """Write ``report.md``, ``report.html`` and the figures of a results folder."""
    from .scenario import load_scenario

    out = Path(results_dir)
    try:
        summary = json.loads((out / "summary.json").read_text())
    except FileNotFoundError:
        raise InputError(f"{out}: no summary.json (run the study first)") from None
    fig_dir = out / "figures"
    fig_dir.mkdir(exist_ok=True)
    doc = _Doc()
    name = summary["study"]
    base = summary["baseline"]
    rows = _rows(summary)
    best_name = summary.get("best")
    best = next((o for o in summary["optimizers"] if o["name"] == best_name), None)

    doc.h(1, f"smc_tune study: {name}")
    doc.p(summary.get("description", ""))
    doc.p(f"Training scenarios: `{', '.join(summary['scenarios']['train'])}`; held out: "
          f"`{', '.join(summary['scenarios']['test']) or 'none'}`. Objective: {summary['objective']['cost']} "
          f"({summary['objective']['aggregate']} over scenarios), infeasible if the footprint touches an "
          f"obstacle or keeps less than {summary['objective']['min_clearance']} m. Study file sha256 "
          f"`{summary['file_sha256'][:12]}`, smc_tune {summary['toolkit_version']}, {summary['date']}, "
          f"{summary['n_jobs']} job(s), {summary.get('wall_time_total', summary['wall_time']):.1f} s.")

    # -- verdict -----------------------------------------------------------------------------
    doc.h(2, "Verdict")
    lines = []
    bt = base["train"]
    plant = Path(str(summary.get("config", {}).get("profile", "ideal"))).stem
    doc.p(f"Plant: the `{plant}` profile (smc_tune/profiles); a run that touches an obstacle stops there and "
          "has a contact, not a score, so no percentage is given against it.")
    lines.append(f"**Paper's gains, literal rule**: training objective {_fmt_j(bt)}; "
                 + ("collision-free." if bt["feasible"] else f"infeasible: {bt['reason']}."))
    bi = summary.get("baseline_ideal")
    if bi:
        lines.append(f"**Paper's gains on the ideal plant** (the paper's reading): training objective "
                     f"{_fmt_j(bi['train'])}; "
                     + ("collision-free." if bi["train"]["feasible"] else f"infeasible: {bi['train']['reason']}."))
    comp = summary.get("comparison", {})
    for key, label in (("tuned_gains_literal_rule", "Tuned gains, literal rule"),
                       ("tuned_gains_tuned_rule", "Tuned gains, tuned rule")):
        if key in comp:
            r = next(o for o in summary["optimizers"] if o["name"] == comp[key])
            t = r["train"]
            clear = min(sc["min_clearance"] for sc in t["scenarios"].values())
            lines.append(f"**{label}** (`{r['name']}`): training objective {_fmt_j(t)}; "
                         + (f"collision-free, minimum clearance {clear:.3f} m." if t["feasible"]
                            else f"still infeasible: {t['reason']}."))
    if best is None:
        lines.append("**No optimizer found feasible gains**: nothing is reported as tuned.")
    for ln in lines:
        doc.p(ln)

    # -- gains table ---------------------------------------------------------------------------
    doc.h(2, "Gains")
    rule_keys = sorted({k for r in rows for k in r.get("rule", {})})
    head = ["", *[SYMBOL[g] for g in GAINS], *[SYMBOL.get(k, k) for k in rule_keys], "root margin",
            "train J", "test J", "vs paper (train)", "evaluations", "time [s]", "feasible"]
    trs = []
    for r in rows:
        tj = r["train"]["objective"]
        comparable = (r is not base and bt["feasible"] and r["train"]["feasible"]
                      and tj is not None and bt["objective"] is not None)
        imp = f"{100 * (bt['objective'] - tj) / bt['objective']:+.1f} %" if comparable else "-"
        trs.append([r["name"], *[_fmt(r["gains"][g]) for g in GAINS],
                    *[_fmt(r.get("rule", {}).get(k)) for k in rule_keys], _fmt(r["root_margin"], 3),
                    _fmt_j(r["train"]), _fmt_j(r.get("test")), imp, r.get("n_evaluations", "-"),
                    _fmt(r.get("wall_time")) if "wall_time" in r else "-",
                    "yes" if r["train"]["feasible"] else "**no**"])
    doc.table(head, trs)
    doc.p("Improvement is the reduction of the training objective relative to the paper's gains "
          "(positive: better), given only when both are collision-free. Rule settings left blank are the "
          "study's (the paper's literal rule). Held-out collisions are in the per-scenario tables.")

    # -- per scenario --------------------------------------------------------------------------
    for part in ("train", "test"):
        names = summary["scenarios"][part]
        if not names:
            continue
        doc.h(2, f"Per scenario: {'training' if part == 'train' else 'held out'}")
        head = ["", "scenario", "ISE", "ISE (odometry)", "IAE", "max err [m]", "steady err [m]", "effort",
                "chattering", "collision", "min clearance [m]"]
        trs = []
        for r in rows:
            if part not in r:
                continue
            for sc, m in r[part]["scenarios"].items():
                col = f"at {m['collision_time']:.1f} s" if m["collided"] > 0.5 else "none"
                ise = "contact" if m["collided"] > 0.5 else _fmt(m["ise"])
                trs.append([r["name"], sc, ise, _fmt(m.get("ise_odom")), _fmt(m["iae"]), _fmt(m["max_error"], 3),
                            _fmt(m["ss_rms"], 3), _fmt(m["effort"]), _fmt(m["chattering"]), col,
                            _fmt(m["min_clearance"], 3)])
        doc.table(head, trs)
    doc.p("ISE is that of the true pose (what a motion-capture system would score); ISE (odometry) is what the "
          "robot believes. Clearances are exact below 0.15 m and shown as 0.15 m above it.")

    # -- figures ---------------------------------------------------------------------------------
    traces = summary.get("traces")
    if traces and best is not None:
        sc_name = traces["scenarios"][0]
        sc = load_scenario(summary["scenarios"]["train"][0])
        tb = _read_csv(out / traces["dir"] / f"baseline__{sc_name}.csv")
        tt = _read_csv(out / traces["dir"] / f"{best['name']}__{sc_name}.csv")
        names = ("paper gains", f"tuned ({best['name']})")
        doc.h(2, f"Baseline against the best tuned gains on {sc_name}")
        _fig_trajectory(fig_dir / "trajectory.png", sc, tb, tt, names, summary)
        doc.img("figures/trajectory.png", "Trajectory of the tracked point with obstacles and the footprint "
                "(cf. the paper's Fig. 4); a thick outline marks a contact.")
        for key, ylabel, title, fig in (("u", "u [m/s]", "Linear velocity (cf. Fig. 5)", "u"),
                                        ("w", "w [rad/s]", "Angular velocity (cf. Fig. 6)", "w"),
                                        ("ex", "x-error [m]", "Position error in x (cf. Fig. 7)", "ex"),
                                        ("ey", "y-error [m]", "Position error in y (cf. Fig. 8)", "ey")):
            _fig_signal(fig_dir / f"{fig}.png", key, ylabel, title, tb, tt, names)
            doc.img(f"figures/{fig}.png", f"{title}; shaded: the avoidance rule in command.")
    doc.h(2, "Convergence")
    _fig_convergence(fig_dir / "convergence.png", summary)
    doc.img("figures/convergence.png", "Best feasible training objective against evaluations, per optimizer.")
    for sw_name, sw in summary.get("sweeps", {}).items():
        if len(sw["params"]) == 2:
            doc.h(2, f"Landscape: {' x '.join(SYMBOL.get(p, p) for p in sw['params'])}")
            fname = f"landscape_{sw_name}.png"
            _fig_landscape(fig_dir / fname, out, summary, sw_name, sw)
            doc.img(f"figures/{fname}", "Objective over the sweep with the optimizers' best-so-far paths "
                    "(projected: the optimizers also move the other gains).")

    # -- bound ----------------------------------------------------------------------------------
    if summary.get("bounds"):
        doc.h(2, "Optimal-control bound (obstacle-free scenarios)")
        doc.p("The lowest ISE found by optimising the command sequence itself (CasADi/IPOPT, multiple "
              "shooting on the simulator's exact arc step, the same start, reference and limits), warm-"
              "started from the baseline's and the best law's runs. The problem is not convex, so this is "
              "the best sequence found, a benchmark no feedback law of this family can be expected to beat.")
        trs = []
        for sc, b in summary["bounds"].items():
            ratio = f"{b['ratio']:.3f}" if b["ise"] > 1e-6 else "- (tracked exactly from the start)"
            trs.append([sc, _fmt(b["ise"]), b["status"], f"{b['best_law']} ({_fmt(b['laws'][b['best_law']])})",
                        _fmt(b["laws"].get("baseline")), ratio])
        doc.table(["scenario", "bound ISE", "IPOPT", "best law (ISE)", "paper gains ISE", "best law / bound"],
                  trs)

    # -- sensitivity ------------------------------------------------------------------------------
    sens = summary.get("sensitivity")
    if sens:
        doc.h(2, f"Sensitivity around {sens.get('around')}")
        if not sens.get("ok"):
            doc.p(f"Not computed: {sens.get('reason')}.")
        else:
            def d(v):
                return ", ".join(f"{c:+.2f} {SYMBOL[n]}" for n, c in v["direction"].items())

            doc.p(f"A convex quadratic model (PSD Hessian, cvxpy) fitted to {sens['n_feasible']} feasible "
                  f"samples within ±{sens['radius']} in log-gains (R² = {sens['r2']:.3f}). Most sensitive "
                  f"direction (curvature {sens['most_sensitive']['curvature']:.3g}): {d(sens['most_sensitive'])}; "
                  f"least sensitive ({sens['least_sensitive']['curvature']:.3g}): {d(sens['least_sensitive'])} "
                  "(in log-gains).")
            trs = [[SYMBOL[n], _fmt(lo), _fmt(hi), f"±{100 * (math.exp(sens['box_log_halfwidth'][n]) - 1):.0f} %"]
                   for n, (lo, hi) in sens["box"].items()]
            doc.table(["gain", "low", "high", "tolerance"], trs)
            sim_loss = sens.get("simulated_max_loss")
            worst = (f"the feasible ones lose at most {100 * sim_loss:.1f} %" if sim_loss is not None
                     else "none is feasible")
            doc.p(f"Tolerance box for at most {100 * sens['loss']:.0f} % loss: the model predicts "
                  f"{100 * sens['predicted_max_loss']:.1f} % at its worst corner; simulating the "
                  f"{sens['corners']} corners, {sens['corners_feasible']} of {sens['corners']} are feasible and "
                  f"{worst}.")
    md = doc.markdown()
    (out / "report.md").write_text(md)
    (out / "report.html").write_text(doc.html(out, f"smc_tune study {name}"))
    return out / "report.md"
