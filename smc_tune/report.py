"""Reports: a finished study's results folder -> ``report.md`` + PNG figures + ``report.html``.

Reports only read what the study wrote (``summary.json``, ``traces/``,
``sweeps/``, ``journal/``); they never simulate or search.
"""

from __future__ import annotations

import base64
import csv
import functools
import html
import json
import os
import math
from pathlib import Path

import numpy as np

from .errors import InputError

__all__ = ["write_report"]

GAINS = ("lambda_p", "lambda_i", "lambda_d", "k")
SYMBOL = {"lambda_p": "λp", "lambda_i": "λi", "lambda_d": "λd", "k": "k", "r_o": "R_o",
          "u_avoid": "u_avoid", "w_avoid": "w_avoid", "release": "release", "hold_time": "hold", "phi": "φ"}



def _savefig(fig, path, dpi: int) -> None:
    """Save a figure whole, then rename it into place (a killed run never leaves half a PNG)."""
    path = Path(path)
    tmp = path.with_name(".part-" + path.name)
    fig.savefig(tmp, dpi=dpi, format=path.suffix.lstrip(".") or "png")
    os.replace(tmp, path)

#: Seconds a figure takes to draw (measured on the paper study), for handing out the longest first.
_FIG_SECONDS = {"_fig_overlay": 1.1, "_fig_landscape": 1.1, "_fig_convergence": 0.7, "_fig_spread": 0.6,
                "_fig_trajectory": 0.6, "_fig_signal": 0.4}


def _draw(figs, n_jobs: int) -> None:
    """Draw ``(function, arguments)`` figures on up to ``n_jobs`` lanes (this process and workers:
    :func:`smc_tune.pool.run_lanes`).  Each figure is independent of the others, so the order does not
    matter: the longest go first, so that no lane is left drawing a long one alone at the end."""
    from .pool import run_lanes

    figs = sorted(figs, key=lambda f: -_FIG_SECONDS.get(getattr(f[0], "__name__", ""), 0.5))
    run_lanes(figs, min(int(n_jobs or 1), os.cpu_count() or 1), lambda k, r: None)  # (at most a lane per figure)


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
    _savefig(fig, path, 90)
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
    _savefig(fig, path, 90)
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
    from .study.selection import set_objective

    bt = summary["baseline"].get("train") or {}
    bj = set_objective(bt)
    if math.isfinite(bj) and all(p["feasible"] for p in bt.values()):  # a colliding baseline has no score
        ax.axhline(bj, color="k", ls=":", lw=1, label="baseline (paper)")
    ax.set_xlabel("evaluations")
    ax.set_ylabel("best feasible training objective")
    ax.set_yscale("log")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    ax.set_title("Convergence (feasible candidates only)", fontsize=10)
    fig.tight_layout()
    _savefig(fig, path, 90)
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
    _savefig(fig, path, 90)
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
    from .study.selection import all_rows

    return all_rows(summary)


def _num(v, nd=3):
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{v:.{nd}f}"


def _ci(d, nd=3, signed=True):
    if not d or d.get("value") is None:
        return "-"
    c = d.get("ci95")
    f = "+" if signed else ""
    return f"{d['value']:{f}.{nd}f}" + (f" [{c[0]:{f}.{nd}f}, {c[1]:{f}.{nd}f}]" if c else "")


def _part_j(p):
    """Mean ISE over the collision-free cases, or that every case touched."""
    if p is None:
        return "-"
    if p.get("mean") is None or not math.isfinite(p["mean"]):
        return f"contact in {p['collisions']}"
    return _fmt(p["mean"])


def _fig_overlay(path, out, summary, files, scenario_of):
    """Held-out runs of a family drawn over each other, contacts marked."""
    plt = _plt()
    rows = sorted({f["row"] for f in files})
    fig, axes = plt.subplots(1, len(rows), figsize=(5.4 * len(rows), 5.2), squeeze=False)
    colors = {"baseline": "#d62728"}
    for ax, row in zip(axes[0], rows):
        n_hit = 0
        mine = [f for f in files if f["row"] == row]
        for f in mine:
            tr = _read_csv(out / summary["traces"]["dir"] / f["file"])
            sc = scenario_of(f["case"])
            if sc is not None:
                for ob in sc.obstacle_list():
                    from matplotlib.patches import Circle, Polygon

                    if ob.kind == "box":
                        ax.add_patch(Polygon(ob.corners(), closed=True, fc="#8d6e63", ec="none", alpha=0.25))
                    else:
                        ax.add_patch(Circle(ob.center, ob.radius, fc="#8d6e63", ec="none", alpha=0.25))
            hit = np.flatnonzero(tr["clearance"] < 0)
            end = hit[0] + 1 if hit.size else len(tr["t"])
            ax.plot(tr["hx"][:end], tr["hy"][:end], color=colors.get(row, "#1f77b4"), lw=0.7, alpha=0.7)
            if hit.size:
                n_hit += 1
                ax.plot(tr["x"][hit[0]], tr["y"][hit[0]], "kx", ms=7, mew=2)
        ax.plot(tr["hdx"], tr["hdy"], "k--", lw=0.8)
        ax.set_aspect("equal")
        ax.set_title(f"{row}: {n_hit}/{len(mine)} runs touch (x)", fontsize=9)
        ax.set_xlabel("x [m]")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("y [m]")
    fig.tight_layout()
    _savefig(fig, path, 80)
    plt.close(fig)


def _fig_spread(path, summary):
    """Training J of every run (seed x variant) of each optimizer, and the one chosen on validation."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.5, 3.4))
    for i, o in enumerate(summary["optimizers"]):
        for r in o.get("runs", []):
            ok = r["feasible"] and r["fun"] is not None
            mark = "o" if r["gate"]["passed"] else "x"
            ax.plot(i + (0.12 if r.get("variant") == "away" else 0.0), r["fun"] if ok else np.nan, mark,
                    color="#1f77b4" if r["name"] != o.get("run") else "#2ca02c", ms=7)
            if not ok:
                ax.annotate("no feasible", (i, 0), fontsize=7)
    ax.set_xticks(range(len(summary["optimizers"])), [o["name"] for o in summary["optimizers"]], fontsize=8)
    if any(r["feasible"] and r["fun"] for o in summary["optimizers"] for r in o.get("runs", [])):
        ax.set_yscale("log")
    ax.set_ylabel("training J of each run")
    ax.set_title("Seed spread (o: passes validation, x: fails; green: the run shown)", fontsize=9)
    ax.grid(alpha=0.3, which="both")
    fig.tight_layout()
    _savefig(fig, path, 90)
    plt.close(fig)


def write_report(results_dir) -> Path:
    """Write ``report.md``, ``report.html`` and the figures of a results folder."""
    out = Path(results_dir)
    try:
        summary = json.loads((out / "summary.json").read_text())
    except FileNotFoundError:
        raise InputError(f"{out}: no summary.json (run the study first)") from None
    except json.JSONDecodeError:
        raise InputError(f"{out}/summary.json: not a valid summary (run the study again)") from None
    fig_dir = out / "figures"
    fig_dir.mkdir(exist_ok=True)
    for old in fig_dir.glob("*.png"):
        old.unlink()
    doc = _Doc()
    figs = []  # (function, arguments) of every figure: drawn at the end, in parallel
    name = summary["study"]
    base = summary["baseline"]
    rows = _rows(summary)
    best_name = summary.get("best")
    best = next((o for o in summary["optimizers"] if o["name"] == best_name), None)
    sets = summary["sets"]
    gate_set = summary.get("gate_set", "validation")
    plant = Path(str(summary.get("config", {}).get("profile", "ideal"))).stem
    ob = summary["objective"]

    doc.h(1, f"smc_tune study: {name}")
    doc.p(summary.get("description", ""))
    desc = []
    for s in ("train", "validation", "test"):
        parts = sets.get(s, {}).get("parts", [])
        if parts:
            desc.append(f"**{s}**: " + "; ".join(f"{p['label']}, {p['n']} case(s)" for p in parts))
    doc.p(" · ".join(desc))
    doc.p(f"Plant: the `{plant}` profile, with each family's variations drawn per case. Objective: "
          f"{ob['cost']} ({ob['aggregate']} over the collision-free cases of a set). Feasible: at most "
          f"{ob.get('epsilon', 0):g} of the cases touch an obstacle, the "
          f"{ob.get('clearance_quantile', 0):g}-quantile of the clearance at least {ob['min_clearance']} m"
          + (f", w's total variation at most {ob['max_tv_w_rate']} rad/s per second" if ob.get("max_tv_w_rate") else "")
          + (f", at most {ob['max_avoid_per_obstacle']} avoidance episodes per obstacle"
             if ob.get("max_avoid_per_obstacle") else "")
          + f". The best result is chosen on the {gate_set} set among the results that pass it; the test set is "
          "reported only. A run that touches an obstacle stops there: it has a contact, not a score, so no "
          "percentage is ever given against it. Study file sha256 "
          f"`{summary['file_sha256'][:12]}`, smc_tune {summary['toolkit_version']}, {summary['date']}, "
          f"{summary['n_jobs']} job(s), {summary.get('wall_time_total', summary['wall_time']):.1f} s.")

    # -- verdict -----------------------------------------------------------------------------
    doc.h(2, "Verdict")
    tparts = sets.get("test", {}).get("parts", [])
    t0 = tparts[0]["label"] if tparts else None

    def said(r):
        g = r.get("gate", {})
        tp = (r.get("test") or {}).get(t0) if t0 else None
        held = (f"on the test part {t0}: contacts {tp['collisions']}, mean ISE {_part_j(tp)}, 5th-percentile "
                f"clearance {_num(tp.get('clearance_p5'))} m" if tp else "no test set")
        return (f"**{r['name']}**: " + ("passes" if g.get("passed") else "**fails**") + f" {gate_set}"
                + ("" if g.get("passed") else f" ({g.get('reason')})") + f"; {held}.")

    for r in rows:
        doc.p(said(r))
    if best is None:
        doc.p(f"**No result passes the {gate_set} set: nothing was exported.** `smc-tune export --force` writes "
              "the least bad one anyway, marked as failing in its provenance.")
    else:
        doc.p(f"**Exported: {best['name']}** (run `{best.get('run', best['name'])}`), chosen on {gate_set}.")

    # -- the table of every row ----------------------------------------------------------------
    doc.h(2, "Every row on every set")
    head = ["", "set", "part", "contacts", "mean ISE", "CVaR ISE", "p5 clearance [m]", "chattering [/s]",
            "avoid / obstacle", "feasible"]
    trs = []
    for r in rows:
        for s in ("train", "validation", "test"):
            for label, p in (r.get(s) or {}).items():
                trs.append([r["name"], s, label, p["collisions"], _part_j(p),
                            _fmt(p.get("cvar")) if p.get("cvar") is not None else "-",
                            _num(p.get("clearance_p5")), _num(p.get("chattering_rate"), 2),
                            _num(p.get("avoid_per_obstacle"), 2), "yes" if p["feasible"] else "**no**"])
    doc.table(head, trs)
    doc.p("Mean and CVaR ISE are over the cases that did not touch an obstacle (CVaR: the mean of the worst "
          f"{100 * (1 - ob['alpha']):.0f} %); clearances are exact below 0.15 m and shown as 0.15 m above it; "
          "chattering is the total variation of u and w per second driven.")

    # -- intervals ------------------------------------------------------------------------------
    doc.h(2, "Against the paper's gains: paired bootstrap 95 % intervals")
    trs = []
    for r in rows:
        for s, parts in (r.get("vs_baseline") or {}).items():
            for label, d in parts.items():
                ise = d["ise"]
                ise_s = _ci(ise) if ise.get("value") is not None else \
                    f"- (only {ise['n']} case(s) where neither touches)"
                trs.append([r["name"], s, label, _ci(d["collision_rate"], 2), ise_s, _ci(d["row_ise"], signed=False)])
    if trs:
        doc.table(["", "set", "part", "contact rate - paper's", "ISE - paper's (both collision-free)",
                   "own mean ISE"], trs)
        doc.p("Intervals from scipy.stats.bootstrap (paired over the cases, percentile method, "
              "`analysis.bootstrap` resamples). The ISE difference exists only on cases where neither run touched "
              "an obstacle; a part of one case has no interval.")

    # -- gains -----------------------------------------------------------------------------------
    doc.h(2, "Gains and rule")
    rule_keys = sorted({k for r in rows for k in r.get("rule", {})})
    head = ["", *[SYMBOL[g] for g in GAINS], *[SYMBOL.get(k, k) for k in rule_keys], "root margin",
            "evaluations", "time [s]", "stop"]
    trs = []
    for r in rows:
        trs.append([r["name"], *[_fmt(r["gains"][g]) for g in GAINS],
                    *[(r.get("rule", {}).get(k) if isinstance(r.get("rule", {}).get(k), str)
                       else _fmt(r.get("rule", {}).get(k))) for k in rule_keys],
                    _fmt(r["root_margin"], 3), r.get("n_evaluations", "-"),
                    _fmt(r.get("wall_time")) if "wall_time" in r else "-", r.get("stop_reason", "-")])
    doc.table(head, trs)
    doc.p("Rule settings left blank are the study's (the paper's literal rule: turn left, no hysteresis).")

    # -- seeds -------------------------------------------------------------------------------------
    spread_rows = []
    for o in summary["optimizers"]:
        for r in o.get("runs", []):
            gp = r.get(gate_set, {})
            fin = r.get("final_fun", r["fun"])
            fin_ok = r.get("final_feasible", r["feasible"])
            spread_rows.append([o["name"], r["name"], r.get("seed"), r.get("variant") or "-",
                                _fmt(fin) if fin_ok and fin is not None else "none feasible",
                                f"{r.get('n_eval', '-')} ({_fmt(r['fun']) if r['fun'] is not None else '-'})",
                                ", ".join(f"{p['collisions']}" for p in gp.values()),
                                "pass" if r["gate"]["passed"] else "fail", r.get("stop_reason", ""),
                                "**shown**" if r["name"] == o.get("run") else ""])
    if spread_rows:
        doc.h(2, "Every run: seeds and rule variants")
        doc.table(["optimizer", "run", "seed", "variant", "final train J", "candidate chosen: evaluation (train J)",
                   f"{gate_set} contacts", "gate", "stop", ""], spread_rows)
        doc.p(f"Per run, {gate_set} chooses among its last improvements (a later one may fit the training cases "
              "more closely than it holds elsewhere); the spread is that of the runs' final training J.")
        for o in summary["optimizers"]:
            sp = o.get("spread", {})
            if sp.get("n_feasible"):
                doc.p(f"`{o['name']}`: {sp['n_runs']} run(s), {sp['n_feasible']} feasible on train; training J best "
                      f"{_fmt(sp['best'])}, median {_fmt(sp['median'])}, worst {_fmt(sp['worst'])}.")
        figs.append((_fig_spread, (fig_dir / "seed_spread.png", summary)))
        doc.img("figures/seed_spread.png", "Training J of every run of each optimizer.")

    # -- figures ---------------------------------------------------------------------------------
    traces = summary.get("traces")
    cases_by_name = {}

    def scenario_of(case_name):
        if case_name in cases_by_name:
            return cases_by_name[case_name]
        sc = None
        try:
            sc = _case_scenario(summary, case_name)
        except Exception:  # noqa: BLE001 - a figure without obstacles is still a figure
            sc = None
        cases_by_name[case_name] = sc
        return sc

    if traces:
        files = traces["files"]
        obstacle_cases = []
        for f in files:
            if f["case"] not in obstacle_cases and (scenario_of(f["case"]) is not None
                                                    and scenario_of(f["case"]).obstacle_list()):
                obstacle_cases.append(f["case"])
        singles = [c for c in obstacle_cases if not any(f["case"] == c and f["set"] == "test" and "[" in c
                                                        for f in files)][:4]
        fam_test = [c for c in obstacle_cases if c not in singles][:2]
        shown_best = best["name"] if best else None
        for k, case in enumerate(singles + fam_test):
            sc = scenario_of(case)
            byrow = {f["row"]: f for f in files if f["case"] == case}
            if "baseline" not in byrow or shown_best not in byrow:
                continue
            tb = _read_csv(out / traces["dir"] / byrow["baseline"]["file"])
            tt = _read_csv(out / traces["dir"] / byrow[shown_best]["file"])
            names = ("paper gains", f"tuned ({shown_best})")
            fn = f"trajectory_{k}.png"
            figs.append((_fig_trajectory, (fig_dir / fn, sc, tb, tt, names, summary)))
            if k == 0:
                doc.h(2, "Trajectories on obstacle cases")
            doc.img(f"figures/{fn}", f"{case}: tracked point with obstacles and the footprint; a thick outline "
                    "marks a contact.")
            if k == 0:
                for key, ylabel, title, fig in (("u", "u [m/s]", "Linear velocity (cf. Fig. 5)", "u"),
                                                ("w", "w [rad/s]", "Angular velocity (cf. Fig. 6)", "w"),
                                                ("ex", "x-error [m]", "Position error in x (cf. Fig. 7)", "ex"),
                                                ("ey", "y-error [m]", "Position error in y (cf. Fig. 8)", "ey")):
                    figs.append((_fig_signal, (fig_dir / f"{fig}.png", key, ylabel, f"{title}, {case}", tb, tt,
                                               names)))
                    doc.img(f"figures/{fig}.png", f"{title} on {case}; shaded: the avoidance rule in command.")
        fam = [f for f in files if f["set"] == "test" and "[" in f["case"]]
        if fam:
            doc.h(2, "Held-out family runs")
            fam_scenarios = {f["case"]: scenario_of(f["case"]) for f in fam}
            figs.append((_fig_overlay, (fig_dir / "family_overlay.png", out, summary, fam, fam_scenarios.get)))
            n = len({f["case"] for f in fam})
            doc.img("figures/family_overlay.png", f"The first {n} test cases of {fam[0]['part']}, each with its "
                    "own boxes (shaded) and plant; x marks a contact, where the run stops.")
    doc.h(2, "Convergence")
    figs.append((_fig_convergence, (fig_dir / "convergence.png", summary)))
    doc.img("figures/convergence.png", "Best feasible training objective against evaluations, for the run shown "
            "of each optimizer.")
    for sw_name, sw in summary.get("sweeps", {}).items():
        if len(sw["params"]) == 2:
            doc.h(2, f"Landscape: {' x '.join(SYMBOL.get(p, p) for p in sw['params'])}")
            fname = f"landscape_{sw_name}.png"
            figs.append((_fig_landscape, (fig_dir / fname, out, summary, sw_name, sw)))
            doc.img(f"figures/{fname}", f"Training objective over the sweep under the rule of "
                    f"{sw.get('rule_of', 'literal')}, with the optimizers' best-so-far paths (projected: the "
                    "optimizers also move the other gains).")

    # -- bound ----------------------------------------------------------------------------------
    if summary.get("bounds"):
        doc.h(2, "Optimal-control bound (obstacle-free scenarios)")
        doc.p("The lowest ISE found by optimising the command sequence itself (CasADi/IPOPT, multiple "
              "shooting on the simulator's exact arc step, the same start, reference and limits). The "
              "headroom is that of the law tuned on that scenario itself (CMA-ES on its gains), not of gains "
              "tuned for obstacles.")
        trs = []
        for sc, b in summary["bounds"].items():
            ratio = f"{b['ratio']:.3f}" if b["ise"] > 1e-6 else "- (tracked exactly from the start)"
            trs.append([sc, _fmt(b["ise"]), b["status"], f"{b['best_law']} ({_fmt(b['laws'][b['best_law']])})",
                        _fmt(b["laws"].get("baseline")), _fmt(b["laws"].get(best_name)) if best_name else "-",
                        ratio])
        doc.table(["scenario", "bound ISE", "IPOPT", "law tuned there (ISE)", "paper gains ISE",
                   "exported gains ISE", "tuned law / bound"], trs)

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
    _draw(figs, summary.get("n_jobs", 1))
    md = doc.markdown()
    for fn, text in (("report.md", md), ("report.html", doc.html(out, f"smc_tune study {name}"))):
        tmp = out / (fn + ".part")  # written whole, then renamed: never half a report
        tmp.write_text(text)
        os.replace(tmp, out / fn)
    return out / "report.md"


@functools.lru_cache(maxsize=64)
def _scenario(name_or_path: str):
    """A scenario file read once per report (figures only read it)."""
    from .scenario import load_scenario

    return load_scenario(name_or_path)


def _case_scenario(summary: dict, case_name: str):
    """The scenario of a case, redrawn from the summary's family and set description."""
    from .family import FamilySpec, draw_member
    from .plant import PlantConfig

    load_scenario = _scenario
    if "[" not in case_name:
        for s in ("train", "validation", "test"):
            for p in summary["sets"].get(s, {}).get("parts", []):
                for sc in p.get("scenarios", []) or []:
                    if load_scenario(sc).name == case_name:
                        return load_scenario(sc)
        return load_scenario(case_name)
    fam_name, rest = case_name.split("[", 1)
    seed, index = (int(v) for v in rest.rstrip("]").split(":"))
    fam = FamilySpec.model_validate(summary["families"][fam_name])
    return draw_member(fam, seed, index, PlantConfig(), name=fam_name, base=_scenario(fam.base)).scenario
