"""Reports: a finished study's results folder -> ``report.md`` + PNG figures + ``report.html``.

Reports only read what the study wrote (its result through
:func:`~smc_tune.study.result.load_result`, ``traces/``, ``sweeps/``); they never
simulate or search.  The document is one function per section (``_section_*``);
every figure is drawn through :func:`_figure`, which saves and closes it.
"""

from __future__ import annotations

import base64
import contextlib
import csv
import functools
import html
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..files import replaced_whole
from ..model.family import draw_member
from ..model.plant import PlantConfig
from ..model.scenario import load_scenario
from ..pool import run_lanes
from ..runtime.records import GAIN_NAMES, N_GAINS, Gains
from ..study.result import SET_ORDER, Row, StudyResult, load_result
from ..study.selection import FRONT_RULE, set_objective

__all__ = ["write_report", "import_figure_modules"]

GAINS = GAIN_NAMES
SYMBOL = {"lambda_p": "λp", "lambda_i": "λi", "lambda_d": "λd", "k": "k", "r_o": "R_o",
          "u_avoid": "u_avoid", "w_avoid": "w_avoid", "release": "release", "hold_time": "hold", "phi": "φ"}


def _savefig(fig, path, dpi: int) -> None:
    """Save a figure whole, then rename it into place (a killed run never leaves half a PNG)."""
    path = Path(path)
    with replaced_whole(path, path.with_name(".part-" + path.name)) as tmp:
        fig.savefig(tmp, dpi=dpi, format=path.suffix.lstrip(".") or "png")

#: Seconds a figure takes to draw (measured on the paper study), for handing out the longest first.
_FIG_SECONDS = {"_fig_overlay": 1.1, "_fig_landscape": 1.1, "_fig_convergence": 0.7, "_fig_spread": 0.6,
                "_fig_trajectory": 0.6, "_fig_signal": 0.4}


def _draw(figs, n_jobs: int) -> None:
    """Draw ``(function, arguments)`` figures on up to ``n_jobs`` lanes (this process and workers:
    :func:`smc_tune.pool.run_lanes`).  Each figure is independent of the others, so the order does not
    matter: the longest go first, so that no lane is left drawing a long one alone at the end."""

    figs = sorted(figs, key=lambda f: -_FIG_SECONDS.get(getattr(f[0], "__name__", ""), 0.5))
    lanes = min(int(n_jobs or 1), os.cpu_count() or 1, len(figs))  # (a lane per figure at most)
    run_lanes(figs, lanes, lambda k, r: None)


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
    """pyplot on the Agg back-end (imported on first use: matplotlib's import takes about 0.5 s, which a
    study that writes no report, and every worker that draws no figure, should not pay)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def import_figure_modules() -> None:
    """Import what drawing a figure needs (matplotlib on the Agg back-end): what a worker that will draw some
    of a report's figures can do ahead, while a study's last tasks end (:func:`smc_tune.pool.when_idle`)."""
    _plt()


@contextlib.contextmanager
def _figure(path, figsize, dpi: int = 90, **subplots):
    """A figure and its axes; on leaving, laid out, saved whole to ``path`` and closed (also on an error)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=figsize, **subplots)
    try:
        yield fig, ax
        fig.tight_layout()
        _savefig(fig, path, dpi)
    finally:
        plt.close(fig)


def _shade(ax, t, mode, color, label):
    on = mode > 0.5
    if not on.any():
        return
    edges = np.flatnonzero(np.diff(np.r_[0, on.astype(int), 0]))
    dt = t[1] - t[0] if len(t) > 1 else 0.1
    for i, (a, b) in enumerate(zip(edges[::2], edges[1::2])):
        ax.axvspan(t[a], t[b - 1] + dt, color=color, alpha=0.18, lw=0, label=label if i == 0 else None)


def _footprint(ax, x, y, psi, rb: dict, color, lw=0.8):
    """The robot's footprint (``rb``: the robot's fields) at a pose."""
    from matplotlib.patches import Circle, Polygon

    if rb["footprint"] == "circle":
        ax.add_patch(Circle((x, y), rb["radius"], fill=False, ec=color, lw=lw))
        return
    c, s = math.cos(psi), math.sin(psi)
    cx, cy = x + rb["rect_offset"] * c, y + rb["rect_offset"] * s
    hl, hw = rb["length"] / 2, rb["width"] / 2
    pts = [(cx + a * hl * c - b * hw * s, cy + a * hl * s + b * hw * c)
           for a, b in ((1, 1), (-1, 1), (-1, -1), (1, -1))]
    ax.add_patch(Polygon(pts, closed=True, fill=False, ec=color, lw=lw))


def _obstacles(ax, scenario, fc="#8d6e63", ec="#4e342e", alpha=0.85):
    """A scenario's boxes and cylinders."""
    from matplotlib.patches import Circle, Polygon

    for ob in scenario.obstacle_list():
        if ob.kind == "box":
            ax.add_patch(Polygon(ob.corners(), closed=True, fc=fc, ec=ec, alpha=alpha))
        else:
            ax.add_patch(Circle(ob.center, ob.radius, fc=fc, ec=ec, alpha=alpha))


def _fig_trajectory(path, scenario, base, tuned, names, robot):
    with _figure(path, (6.2, 6.0)) as (fig, ax):
        ax.plot(base["hdx"], base["hdy"], "k--", lw=1, label="reference h_d")
        ax.plot(base["hx"], base["hy"], color="#d62728", lw=1.4, label=f"{names[0]}")
        ax.plot(tuned["hx"], tuned["hy"], color="#1f77b4", lw=1.4, label=f"{names[1]}")
        _obstacles(ax, scenario)
        for tr, color in ((base, "#d62728"), (tuned, "#1f77b4")):
            for tt in np.arange(0, tr["t"][-1], 15.0):
                i = int(np.searchsorted(tr["t"], tt))
                _footprint(ax, tr["x"][i], tr["y"][i], tr["psi"][i], robot, color, lw=0.6)
            hit = np.flatnonzero(tr["clearance"] < 0)
            if hit.size:
                i = hit[0]
                _footprint(ax, tr["x"][i], tr["y"][i], tr["psi"][i], robot, color, lw=2.0)
                ax.annotate(f"contact at {tr['t'][i]:.1f} s", (tr["x"][i], tr["y"][i]), xytext=(10, -25),
                            textcoords="offset points", color=color, fontsize=8,
                            arrowprops={"arrowstyle": "->", "color": color})
        ax.plot(base["hx"][0], base["hy"][0], "ko", ms=4, label="start")
        ax.set_aspect("equal")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_title(f"{scenario.name}: tracked point, footprint every 15 s")
        ax.grid(alpha=0.3)
        _legend(ax, fontsize=8, loc="lower right")


def _legend(ax, **kw) -> None:
    """A legend where something is labelled (matplotlib warns on the user's terminal otherwise)."""
    if ax.get_legend_handles_labels()[0]:
        ax.legend(**kw)


def _fig_signal(path, key, ylabel, title, base, tuned, names):
    with _figure(path, (7.5, 2.8)) as (fig, ax):
        _shade(ax, base["t"], base["mode"], "#d62728", f"avoiding ({names[0]})")
        _shade(ax, tuned["t"], tuned["mode"], "#1f77b4", f"avoiding ({names[1]})")
        ax.plot(base["t"], base[key], color="#d62728", lw=1.0, label=names[0])
        ax.plot(tuned["t"], tuned[key], color="#1f77b4", lw=1.0, label=names[1])
        ax.set_xlabel("t [s]")
        ax.set_ylabel(ylabel)
        ax.set_title(title, fontsize=10)
        ax.grid(alpha=0.3)
        _legend(ax, fontsize=7, ncol=4, loc="upper right")


def _fig_convergence(path, result: StudyResult):
    with _figure(path, (6.5, 3.6)) as (fig, ax):
        for o in result.optimizers:
            h = [(n, b) for n, b, _ in o.history if b is not None]
            if h:
                n, b = zip(*h)
                ax.step(n, b, where="post", label=o.name)
        bt = result.baseline.scores("train")
        bj = set_objective(bt)
        if math.isfinite(bj) and all(p.feasible for p in bt.values()):  # a colliding baseline has no score
            ax.axhline(bj, color="k", ls=":", lw=1, label="baseline (paper)")
        ax.set_xlabel("evaluations")
        ax.set_ylabel("best feasible training objective")
        ax.set_yscale("log")
        ax.grid(alpha=0.3, which="both")
        _legend(ax, fontsize=8)  # (a study with no feasible candidate has no line)
        ax.set_title("Convergence (feasible candidates only)", fontsize=10)


def _fig_front(path, result: StudyResult, exported: str | None):
    """Free-path tracking against the family's tracking, coloured by clearance: every validated point."""
    pts = [p for p in result.front if p.free_track is not None and p.family_ise is not None]
    with _figure(path, (6.8, 4.4)) as (fig, ax):
        fail = [p for p in pts if not p.passed]
        ok = [p for p in pts if p.passed and not p.on_front]
        front = sorted([p for p in pts if p.on_front], key=lambda p: p.free_track)
        if fail:
            ax.scatter([p.free_track for p in fail], [p.family_ise for p in fail], marker="x", c="0.6", s=18,
                       label=f"fails {result.gate_set} ({len(fail)})")
        if ok:
            ax.scatter([p.free_track for p in ok], [p.family_ise for p in ok], c="#90a4ae", s=20,
                       label=f"passes, dominated ({len(ok)})")
        if front:
            sc = ax.scatter([p.free_track for p in front], [p.family_ise for p in front],
                            c=[p.clearance_p5 or 0.0 for p in front], cmap="viridis", s=46, edgecolors="k",
                            zorder=3, label=f"Pareto front ({len(front)})")
            fig.colorbar(sc, ax=ax, label="5th-percentile clearance [m]")
            for p in front:
                ax.annotate(str(p.index), (p.free_track, p.family_ise), fontsize=7, xytext=(3, 3),
                            textcoords="offset points")
        base = result.front[0] if result.front else None
        if base is not None and base.free_track is not None:
            ax.axvline(base.free_track, color="k", ls=":", lw=1, label="paper's gains (free paths = 1)")
        for p in pts:
            if "@" not in p.name:  # the baseline and the combinations, by name
                ax.annotate(p.name, (p.free_track, p.family_ise), fontsize=7, xytext=(-4, 6),
                            textcoords="offset points", ha="right")
        for p in pts:
            if exported and p.name == exported:
                ax.scatter([p.free_track], [p.family_ise], marker="*", s=260, facecolors="none",
                           edgecolors="#d32f2f", lw=1.5, zorder=4, label="exported")
        ax.set_xlabel("free-path ISE / the paper's gains' (worst free case)")
        ax.set_ylabel("family mean ISE (obstacle cases)")
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            _legend(ax, fontsize=7)
        ax.set_title(f"The trade-off on the {result.gate_set} set", fontsize=10)


def _best_path(o):
    """Gains of the best-so-far candidates of an optimizer, from its history."""
    pts = [x[:N_GAINS] for _, b, x in o.history if x is not None]
    return np.array(pts) if pts else None


def _fig_landscape(path, out, result: StudyResult, sweep_name, sweep):
    data = _read_csv(out / sweep.file)
    a, b = sweep.params
    xs, ys = np.unique(data[a]), np.unique(data[b])
    Z = np.full((len(ys), len(xs)), np.nan)
    ix, iy = np.searchsorted(xs, data[a]), np.searchsorted(ys, data[b])
    F = np.zeros_like(Z)
    Z[iy, ix] = data["objective"]
    F[iy, ix] = data["feasible"]
    with _figure(path, (6.4, 5.0)) as (fig, ax):
        m = ax.pcolormesh(xs, ys, np.log10(Z), shading="nearest", cmap="viridis")
        fig.colorbar(m, ax=ax, label="log10 training objective (hatched: infeasible)")
        if (F < 0.5).any():
            ax.contourf(xs, ys, (F < 0.5).astype(float), levels=[0.5, 1.5], colors="none", hatches=["///"])
        for o in result.optimizers:
            P = _best_path(o)
            if P is not None and len(P):
                j, k = GAINS.index(a), GAINS.index(b)
                ax.plot(P[:, j], P[:, k], ".-", lw=1, ms=3, label=f"{o.name} (best-so-far path)")
        base = result.baseline.gains
        ax.plot(base[a], base[b], "r*", ms=12, label="paper gains")
        if result.best_row is not None:
            bo = result.best_row
            ax.plot(bo.gains[a], bo.gains[b], "w*", ms=12, mec="k", label=f"best ({bo.name})")
        if sweep.log:
            ax.set_xscale("log")
            ax.set_yscale("log")
        ax.set_xlabel(SYMBOL.get(a, a))
        ax.set_ylabel(SYMBOL.get(b, b))
        ax.set_title(f"Sweep '{sweep_name}' (other gains at the paper's values)", fontsize=10)
        _legend(ax, fontsize=7, loc="lower left")


def _fig_overlay(path, out, result: StudyResult, files, scenario_of):
    """Held-out runs of a family drawn over each other, contacts marked, and where the tracked point is more
    than 0.35 m from the path (its distance from the nearest of the reference's traced points: a k-d tree)."""
    from scipy.spatial import cKDTree

    rows = sorted({f.row for f in files})
    colors = {"baseline": "#d62728"}
    with _figure(path, (5.4 * len(rows), 5.2), dpi=80, ncols=len(rows), squeeze=False) as (fig, axes):
        for ax, row in zip(axes[0], rows):
            n_hit = n_far = 0
            mine = [f for f in files if f.row == row]
            for f in mine:
                tr = _read_csv(out / result.traces.dir / f.file)
                sc = scenario_of(f.case)
                if sc is not None:
                    _obstacles(ax, sc, fc="#8d6e63", ec="none", alpha=0.25)
                hit = np.flatnonzero(tr["clearance"] < 0)
                end = hit[0] + 1 if hit.size else len(tr["t"])
                hx, hy = tr["hx"][:end], tr["hy"][:end]
                ax.plot(hx, hy, color=colors.get(row, "#1f77b4"), lw=0.7, alpha=0.7)
                d, _ = cKDTree(np.column_stack([tr["hdx"], tr["hdy"]])).query(np.column_stack([hx, hy]))
                far = (d > 0.35) & _in_detour(tr["mode"][:end] > 0.5, d)
                if far.any():
                    n_far += 1
                    ax.plot(hx[far], hy[far], ".", color="#ff7f0e", ms=2)
                if hit.size:
                    n_hit += 1
                    ax.plot(tr["x"][hit[0]], tr["y"][hit[0]], "kx", ms=7, mew=2)
            ax.plot(tr["hdx"], tr["hdy"], "k--", lw=0.8)
            ax.set_aspect("equal")
            ax.set_title(f"{row}: {n_hit}/{len(mine)} touch (x), {n_far}/{len(mine)} detour > 0.35 m from the "
                         "path (orange)", fontsize=9)
            ax.set_xlabel("x [m]")
            ax.grid(alpha=0.3)
        axes[0][0].set_ylabel("y [m]")


def _in_detour(mode, d, rejoin: float = 0.05) -> np.ndarray:
    """Where a trace is inside a detour: from an avoidance episode's start until the rule has released and the
    tracked point is back within ``rejoin`` of the path (``d``: its distance from the path)."""
    out = np.zeros(len(mode), dtype=bool)
    on = False
    for k in range(len(mode)):
        on = on or bool(mode[k])
        out[k] = on
        if on and not mode[k] and d[k] < rejoin:
            on = False
    return out


def _fig_spread(path, result: StudyResult):
    """Training J of every run (seed x variant) of each optimizer, and the one chosen on validation."""
    opts = result.optimizers
    with _figure(path, (6.5, 3.4)) as (fig, ax):
        for i, o in enumerate(opts):
            for r in o.runs:
                ok = r.feasible and r.fun is not None
                ax.plot(i + (0.12 if r.variant == "away" else 0.0), r.fun if ok else np.nan,
                        "o" if r.gate.passed else "x", color="#1f77b4" if r.name != o.run else "#2ca02c", ms=7)
                if not ok:
                    ax.annotate("no feasible", (i, 0), fontsize=7)
        ax.set_xticks(range(len(opts)), [o.name for o in opts], fontsize=8)
        if any(r.feasible and r.fun for o in opts for r in o.runs):
            ax.set_yscale("log")
        ax.set_ylabel("training J of each run")
        ax.set_title("Seed spread (o: passes validation, x: fails; green: the run shown)", fontsize=9)
        ax.grid(alpha=0.3, which="both")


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
        out = [f"<!doctype html><html lang='en'><head><meta charset='utf-8'>"
               "<meta name='viewport' content='width=device-width, initial-scale=1'>"
               f"<title>{html.escape(title)}</title>",
               "<style>body{font-family:sans-serif;max-width:1000px;margin:2em auto;padding:0 1em;"
               "line-height:1.45;overflow-wrap:break-word}"
               ".scroll{overflow-x:auto;max-width:100%;margin:1em 0}"
               "table{border-collapse:collapse;font-size:0.85em}"
               "td,th{border:1px solid #ccc;padding:3px 7px;text-align:right}th{background:#f3f3f3}"
               "td:first-child{text-align:left}img{max-width:100%;height:auto}"
               "figure{margin:1em 0}figcaption{color:#555;font-size:0.9em}"
               "@media (max-width:600px){body{margin:1em auto;padding:0 0.5em}table{font-size:0.75em}}"
               "@page{size:A4;margin:12mm}"
               "@media print{body{max-width:none;margin:0;padding:0;font-size:9pt}.scroll{overflow:visible}"
               "table{font-size:6.5pt;width:100%;table-layout:auto}td,th{padding:1px 3px}"
               "figure,table,tr{break-inside:avoid}h2,h3{break-after:avoid}}"
               "</style></head><body>"]
        for b in self.blocks:
            if b[0] == "h":
                out.append(f"<h{b[1]}>{html.escape(b[2])}</h{b[1]}>")
            elif b[0] == "p":
                out.append(f"<p>{_inline(b[1])}</p>")
            elif b[0] == "table":
                # (a wide table scrolls inside its box on a narrow screen, and shrinks to the page in print)
                out.append("<div class='scroll'><table><tr>" + "".join(f"<th>{html.escape(h)}</th>" for h in b[1])
                           + "</tr>")
                for r in b[2]:
                    out.append("<tr>" + "".join(f"<td>{_inline(str(c))}</td>" for c in r) + "</tr>")
                out.append("</table></div>")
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


def _num(v, nd=3):
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{v:.{nd}f}"


def _ci(d, nd=3, signed=True):
    """An interval record as ``value [low, high]``."""
    if d is None or d.value is None:
        return "-"
    c = d.ci95
    f = "+" if signed else ""
    return f"{d.value:{f}.{nd}f}" + (f" [{c[0]:{f}.{nd}f}, {c[1]:{f}.{nd}f}]" if c else "")


def _part_j(p):
    """Mean ISE over the collision-free cases, or that every case touched."""
    if p is None:
        return "-"
    if p.mean is None or not math.isfinite(p.mean):
        return f"contact in {p.collisions}"
    return _fmt(p.mean)


# ---------------------------------------------------------------------------
# Sections
# ---------------------------------------------------------------------------

@dataclass
class _Report:
    """What every section reads and adds to: the result, the folder, the document, the figures to draw."""

    result: StudyResult
    out: Path
    doc: _Doc = field(default_factory=lambda: _Doc())
    figs: list = field(default_factory=list)  # (function, arguments): drawn at the end, in parallel
    _scenarios: dict = field(default_factory=dict)

    @property
    def best(self) -> Row | None:
        return self.result.best_row

    @property
    def gate_set(self) -> str:
        return self.result.gate_set

    def figure(self, fn, name: str, *args, caption: str) -> None:
        """Draw ``fn(figures/name, *args)`` (later, on a lane) and show it here."""
        self.figs.append((fn, (self.out / "figures" / name, *args)))
        self.doc.img(f"figures/{name}", caption)

    def scenario_of(self, case_name: str):
        """The scenario of a traced case (None where it cannot be redrawn: the figure then has no obstacles)."""
        if case_name not in self._scenarios:
            try:
                self._scenarios[case_name] = _case_scenario(self.result, case_name)
            except Exception:  # noqa: BLE001 - a figure without obstacles is still a figure
                self._scenarios[case_name] = None
        return self._scenarios[case_name]

    def trace(self, f) -> dict:
        return _read_csv(self.out / self.result.traces.dir / f.file)


def _section_intro(rp: _Report) -> None:
    r, ob = rp.result, rp.result.objective
    rp.doc.h(1, f"smc_tune study: {r.study}")
    rp.doc.p(r.description)
    rp.doc.p(" · ".join(f"**{s}**: " + "; ".join(f"{p.label}, {p.n} case(s)" for p in r.parts(s))
                        for s in SET_ORDER if r.parts(s)))
    rp.doc.p(f"Plant: the `{Path(str(r.config.profile)).stem}` profile, with each family's variations drawn per "
             f"case. Objective: {ob.cost} ({ob.aggregate} over the collision-free cases of a set). Feasible: "
             f"at most {ob.epsilon:g} of the cases touch an obstacle, the "
             f"{ob.clearance_quantile:g}-quantile of the clearance at least {ob.min_clearance} m"
             + (f", w's total variation at most {ob.max_tv_w_rate} rad/s per second"
                if ob.max_tv_w_rate else "")
             + (f", at most {ob.max_avoid_per_obstacle} avoidance episodes per obstacle"
                if ob.max_avoid_per_obstacle else "")
             + (f", on every obstacle-free case a cost at most {ob.max_track_ratio:g}x the paper's gains' there"
                if ob.max_track_ratio else "")
             + (f", and w's total variation at most {ob.max_smooth_ratio:g}x theirs"
                if ob.max_smooth_ratio else "")
             + f". The best result is chosen on the {rp.gate_set} set among the results that pass it; the test set "
             "is reported only. A run that touches an obstacle stops there: it has a contact, not a score, so no "
             f"percentage is ever given against it. Study file sha256 `{r.file_sha256[:12]}`, smc_tune "
             f"{r.toolkit_version}, {r.date}, {r.n_jobs} job(s), {r.wall_time_total:.1f} s.")


def _section_verdict(rp: _Report) -> None:
    rp.doc.h(2, "Verdict")
    tparts = rp.result.parts("test")
    t0 = tparts[0].label if tparts else None
    for r in rp.result.rows():
        passed = bool(r.gate and r.gate.passed)
        tp = r.scores("test").get(t0) if t0 else None
        held = (f"on the test part {t0}: contacts {tp.collisions}, mean ISE {_part_j(tp)}, 5th-percentile "
                f"clearance {_num(tp.clearance_p5)} m" if tp else "no test set")
        rp.doc.p(f"**{r.name}**: " + ("passes" if passed else "**fails**") + f" {rp.gate_set}"
                 + ("" if passed else f" ({r.gate.reason if r.gate else 'not gated'})") + f"; {held}.")
    if rp.best is None:
        rp.doc.p(f"**No result passes the {rp.gate_set} set: nothing was exported.** `smc-tune export --force` "
                 "writes the least bad one anyway, marked as failing in its provenance.")
    else:
        rp.doc.p(f"**Exported: {rp.best.name}** (run `{getattr(rp.best, 'run', rp.best.name)}`), chosen on "
                 f"{rp.gate_set}.")


def _section_rows(rp: _Report) -> None:
    rp.doc.h(2, "Every row on every set")
    head = ["", "set", "part", "contacts", "mean ISE", "CVaR ISE", "p5 clearance [m]", "chattering [/s]",
            "avoid / obstacle", "feasible"]
    trs = [[r.name, s, label, p.collisions, _part_j(p), _fmt(p.cvar) if p.cvar is not None else "-",
            _num(p.clearance_p5), _num(p.chattering_rate, 2), _num(p.avoid_per_obstacle, 2),
            "yes" if p.feasible else "**no**"]
           for r in rp.result.rows() for s in SET_ORDER for label, p in r.scores(s).items()]
    rp.doc.table(head, trs)
    rp.doc.p("Mean and CVaR ISE are over the cases that did not touch an obstacle (CVaR: the mean of the worst "
             f"{100 * (1 - rp.result.objective.alpha):.0f} %); clearances are exact below 0.15 m and shown as "
             "0.15 m above it; chattering is the total variation of u and w per second driven.")


def _section_detours(rp: _Report) -> None:
    rows = [(r, s, label, p) for r in rp.result.rows() for s in SET_ORDER for label, p in r.scores(s).items()
            if p.detours_per_obstacle is not None and math.isfinite(p.detours_per_obstacle)]
    if not rows:
        return
    rp.doc.h(2, "Detours")
    head = ["", "set", "part", "episodes / box", "detours / box", "wider than 0.35 m", "with a loop",
            "farthest from the path [m]", "contour ISE"]

    def share(v):
        return "-" if v is None or not math.isfinite(v) else f"{100 * v:.1f} %"

    trs = [[r.name, s, label, _num(p.avoid_per_obstacle, 2), _num(p.detours_per_obstacle, 2), share(p.wide_share),
            share(p.looped_share), _num(p.detour_distance), _num(p.contour_ise)] for r, s, label, p in rows]
    rp.doc.table(head, trs)
    rp.doc.p("A detour runs from the start of an avoidance episode until the rule has released and the tracked "
             "point is back within 5 cm of the path; the episodes inside it (the rule toggling) count once. Its "
             "distance is the tracked point's from the nearest point of the path (not from the reference point, "
             "which runs on), and a loop is a full turn (2π) of the robot beyond the path tangent's own within "
             "one detour. The contour ISE integrates that distance squared over the run (the cases free of "
             "contact). A person's detour round a box: one per box, well within 0.35 m, no loop.")


def _section_intervals(rp: _Report) -> None:
    rp.doc.h(2, "Against the paper's gains: paired bootstrap 95 % intervals")
    trs = []
    for r in rp.result.rows():
        for s, parts in (r.vs_baseline or {}).items():
            for label, d in parts.items():
                ise_s = _ci(d.ise) if d.ise.value is not None else \
                    f"- (only {d.ise.n} case(s) where neither touches)"
                trs.append([r.name, s, label, _ci(d.collision_rate, 2), ise_s, _ci(d.row_ise, signed=False)])
    if trs:
        rp.doc.table(["", "set", "part", "contact rate - paper's", "ISE - paper's (both collision-free)",
                      "own mean ISE"], trs)
        rp.doc.p("Intervals from scipy.stats.bootstrap (paired over the cases, percentile method, "
                 "`analysis.bootstrap` resamples). The ISE difference exists only on cases where neither run "
                 "touched an obstacle; a part of one case has no interval.")


def _section_draws(rp: _Report) -> None:
    draws = rp.result.draws
    if not draws:
        return
    best = rp.result.best or "the exported controller"
    rp.doc.h(2, "Free paths over paired draws")
    trs = []
    for d in draws:
        ci = "-" if d.ratio_ci95 is None else f"[{d.ratio_ci95[0]:.3f}, {d.ratio_ci95[1]:.3f}]"
        ratio = "-" if d.mean_ratio is None else f"{d.mean_ratio:.3f}"
        trs.append([d.scenario, d.set, f"{d.contacts}/{d.draws}", f"{d.paper_contacts}/{d.draws}",
                    f"**{d.wins}/{d.scored}**", ratio, ci])
    rp.doc.table(["case", "set", f"contacts ({best})", "contacts (paper's gains)", "wins", "mean ISE ratio",
                  "95 % CI"], trs)
    rp.doc.p(f"{best} against the paper's gains (their rule as written) on the same {draws[0].draws} draws of the "
             "random effects (slip, noise, jitter) of every obstacle-free validation and test case, each on its own "
             "plant (`analysis.draws`). A win is a draw with a lower ISE; the ratio is of the mean ISEs over the "
             "draws where neither touched anything, its interval a paired bootstrap over the draws. `smc-tune "
             "simulate --gains-file gains.yaml --scenario S --draws N` repeats one row.")


def _section_gains(rp: _Report) -> None:
    rp.doc.h(2, "Gains and rule")
    rows = rp.result.rows()
    rule_keys = sorted({k for r in rows for k in r.rule})
    head = ["", *[SYMBOL[g] for g in GAINS], *[SYMBOL.get(k, k) for k in rule_keys], "root margin",
            "sampled-loop margin", "evaluations", "time [s]", "stop"]
    period = rp.result.config.controller_settings().period
    trs = []
    for r in rows:
        rule = [r.rule.get(k) if isinstance(r.rule.get(k), str) else _fmt(r.rule.get(k)) for k in rule_keys]
        trs.append([r.name, *[_fmt(r.gains[g]) for g in GAINS], *rule, _fmt(r.root_margin, 3),
                    _fmt(Gains(**r.gains).discrete_margin(period), 3),
                    getattr(r, "n_evaluations", "-"), _fmt(r.wall_time) if hasattr(r, "wall_time") else "-",
                    getattr(r, "stop_reason", "-")])
    rp.doc.table(head, trs)
    rp.doc.p("Rule settings left blank are the study's own (its file's `controller.avoidance`). The baseline rows "
             "and *tuned gains + literal rule* run the paper's rule as written: R_o 0.15 m, 0.05 m/s and 0.5 rad/s "
             "while avoiding, turning left, the reference running on. The sampled-loop margin is "
             f"1 - (4 λd + T² λi) / (2 T λp) at the control period T = {period:g} s: where it is negative the "
             "law's commands flip sign every period on a plant without lag (Gazebo, the ideal plant), however well they "
             "track on the robot, whose wheel lag hides it (`search.discrete_margin` holds it in the search).")


def _section_seeds(rp: _Report) -> None:
    on = rp.gate_set
    trs = []
    for o in rp.result.optimizers:
        for r in o.runs:
            fin = r.final_fun
            trs.append([o.name, r.name, r.seed, r.variant or "-",
                        _fmt(fin) if r.final_feasible and fin is not None else "none feasible",
                        f"{r.n_eval} ({_fmt(r.fun) if r.fun is not None else '-'})",
                        ", ".join(p.collisions for p in r.scores(on).values()),
                        "pass" if r.gate.passed else "fail", r.stop_reason, "**shown**" if r.name == o.run else ""])
    if not trs:
        return
    rp.doc.h(2, "Every run: seeds and rule variants")
    rp.doc.table(["optimizer", "run", "seed", "variant", "final train J", "candidate chosen: evaluation (train J)",
                  f"{on} contacts", "gate", "stop", ""], trs)
    rp.doc.p(f"Per run, {on} chooses among its last improvements (a later one may fit the training cases more "
             "closely than it holds elsewhere); the spread is that of the runs' final training J.")
    for o in rp.result.optimizers:
        sp = o.spread
        if sp.n_feasible:
            rp.doc.p(f"`{o.name}`: {sp.n_runs} run(s), {sp.n_feasible} feasible on train; training J best "
                     f"{_fmt(sp.best)}, median {_fmt(sp.median)}, worst {_fmt(sp.worst)}.")
    rp.figure(_fig_spread, "seed_spread.png", rp.result, caption="Training J of every run of each optimizer.")


_SIGNALS = (("u", "u [m/s]", "Linear velocity (cf. Fig. 5)"), ("w", "w [rad/s]", "Angular velocity (cf. Fig. 6)"),
            ("ex", "x-error [m]", "Position error in x (cf. Fig. 7)"),
            ("ey", "y-error [m]", "Position error in y (cf. Fig. 8)"))


def _section_front(rp: _Report) -> None:
    r = rp.result
    if not r.front:
        return
    rp.doc.h(2, "The trade-off: tracking, detour, clearance, chattering")
    exported = getattr(rp.best, "candidate", None) if rp.best else None
    n_pass = sum(p.passed for p in r.front)
    rp.doc.p(f"Every candidate the searches handed to the {rp.gate_set} set ({len(r.front) - 1}) and the paper's "
             f"gains (point 0), on that set. Objectives of the front: the worst free-path ISE and w variation "
             f"against the paper's gains on the same cases (1 = as good), the family's mean ISE against the "
             f"reference the controller follows, and the 5th-percentile clearance; beside them the chattering "
             f"near the boxes (avoidance episodes per box, w's variation there), the detour (extra path, time "
             f"to rejoin within 5 cm) and the contacts. {n_pass} point(s) pass; the front is of "
             f"those. {FRONT_RULE}")
    rp.figure(_fig_front, "front.png", r, exported, caption="Each validated point: free-path tracking (x) against "
              "the family's (y); the front coloured by clearance and numbered as in the table. The paper's gains "
              "with the literal rule touch the layouts and have no family score: the dotted line is their "
              "free-path tracking.")
    head = ["#", "point", "front", "passes", "contacts", "free ISE / paper", "w var. / paper", "w switches / paper",
            "family ISE", "p5 clearance [m]", "toggles / box", "w var. on boxes [rad/s²]", "extra path [m]",
            "rejoin [s]", "progress", "rule"]
    shown = [p for p in r.front if p.on_front or p.index == 0 or p.name == exported]
    trs = []
    for p in shown:
        rule = "the paper's, as written" if p.index == 0 else (
            ", ".join(f"{k} {_num(v) if isinstance(v, float) else v}" for k, v in p.rule.items()) or "the study's")
        trs.append([str(p.index), p.name + (" **(exported)**" if p.name == exported else ""),
                    "yes" if p.on_front else "", "yes" if p.passed else "**no**", p.contacts,
                    _num(p.free_track), _num(p.chattering), _num(p.switch_ratio), _num(p.family_ise),
                    _num(p.clearance_p5), _num(p.toggles, 1), _num(p.w_rate_obstacles, 2), _num(p.extra_path),
                    _num(p.rejoin_time, 1), _num(p.progress_min, 2),
                    rule])
    rp.doc.table(head, trs)
    rp.doc.p(f"The table shows the front, point 0 and the exported point; `summary.json` (`front`) holds all "
             f"{len(r.front)}.")


def _section_trajectories(rp: _Report) -> None:
    """The paper gains and the best on the obstacle cases (the first with its signals), then the held-out
    family's runs drawn over each other."""
    if not rp.result.traces:
        return
    files = rp.result.traces.files
    obstacle_cases = list(dict.fromkeys(f.case for f in files if rp.scenario_of(f.case) is not None
                                        and rp.scenario_of(f.case).obstacle_list()))
    singles = [c for c in obstacle_cases if not any(f.case == c and f.set == "test" and "[" in c
                                                    for f in files)][:4]
    fam_test = [c for c in obstacle_cases if c not in singles][:2]
    shown = rp.best.name if rp.best else None
    names = ("paper gains", f"tuned ({shown})")
    for k, case in enumerate(singles + fam_test):
        byrow = {f.row: f for f in files if f.case == case}
        if "baseline" not in byrow or shown not in byrow:
            continue
        tb, tt = rp.trace(byrow["baseline"]), rp.trace(byrow[shown])
        if k == 0:
            rp.doc.h(2, "Trajectories on obstacle cases")
        rp.figure(_fig_trajectory, f"trajectory_{k}.png", rp.scenario_of(case), tb, tt, names,
                  rp.result.config.robot, caption=f"{case}: tracked point with obstacles and the footprint; a "
                  "thick outline marks a contact.")
        if k == 0:
            for key, ylabel, title in _SIGNALS:
                rp.figure(_fig_signal, f"{key}.png", key, ylabel, f"{title}, {case}", tb, tt, names,
                          caption=f"{title} on {case}; shaded: the avoidance rule in command.")
    fam = [f for f in files if f.set == "test" and "[" in f.case]
    if fam:
        rp.doc.h(2, "Held-out family runs")
        scenarios = {f.case: rp.scenario_of(f.case) for f in fam}
        rp.figure(_fig_overlay, "family_overlay.png", rp.out, rp.result, fam, scenarios.get,
                  caption=f"The first {len(scenarios)} test cases of {fam[0].part}, each with its own boxes "
                  "(shaded) and plant; x marks a contact, where the run stops; orange, where a detour takes the "
                  "tracked point more than 0.35 m from the path.")


def _section_convergence(rp: _Report) -> None:
    rp.doc.h(2, "Convergence")
    rp.figure(_fig_convergence, "convergence.png", rp.result, caption="Best feasible training objective against "
              "evaluations, for the run shown of each optimizer.")
    for sw_name, sw in rp.result.sweeps.items():
        if len(sw.params) == 2:
            rp.doc.h(2, f"Landscape: {' x '.join(SYMBOL.get(p, p) for p in sw.params)}")
            rp.figure(_fig_landscape, f"landscape_{sw_name}.png", rp.out, rp.result, sw_name, sw,
                      caption=f"Training objective over the sweep under the rule of {sw.rule_of}, with the "
                      "optimizers' best-so-far paths (projected: the optimizers also move the other gains).")


def _section_bound(rp: _Report) -> None:
    if not rp.result.bounds:
        return
    rp.doc.h(2, "Optimal-control bound (obstacle-free scenarios)")
    rp.doc.p("The lowest ISE found by optimising the command sequence itself (CasADi/IPOPT, multiple shooting on "
             "the simulator's exact arc step, the same start, reference and limits). The headroom is that of the "
             "law tuned on that scenario itself (CMA-ES on its gains), not of gains tuned for obstacles.")
    best = rp.best.name if rp.best else None
    trs = []
    for sc, b in rp.result.bounds.items():
        ratio = f"{b.ratio:.3f}" if b.ise > 1e-6 else "- (tracked exactly from the start)"
        trs.append([sc, _fmt(b.ise), b.status, f"{b.best_law} ({_fmt(b.laws[b.best_law])})",
                    _fmt(b.laws.get("baseline")), _fmt(b.laws.get(best)) if best else "-", ratio])
    rp.doc.table(["scenario", "bound ISE", "IPOPT", "law tuned there (ISE)", "paper gains ISE",
                  "exported gains ISE", "tuned law / bound"], trs)


def _section_sensitivity(rp: _Report) -> None:
    sens = rp.result.sensitivity
    if not sens:
        return
    rp.doc.h(2, f"Sensitivity around {sens.around}")
    if not sens.ok:
        rp.doc.p(f"Not computed: {sens.reason}.")
        return

    def d(v):
        return ", ".join(f"{c:+.2f} {SYMBOL[n]}" for n, c in v.direction.items())

    most, least = sens.most_sensitive, sens.least_sensitive
    rp.doc.p(f"A convex quadratic model (PSD Hessian, cvxpy) fitted to {sens.n_feasible} feasible samples within "
             f"±{sens.radius} in log-gains (R² = {sens.r2:.3f}). Most sensitive direction (curvature "
             f"{most.curvature:.3g}): {d(most)}; least sensitive ({least.curvature:.3g}): {d(least)} (in "
             f"log-gains).")
    rp.doc.table(["gain", "low", "high", "tolerance"],
                 [[SYMBOL[n], _fmt(lo), _fmt(hi), f"±{100 * (math.exp(sens.box_log_halfwidth[n]) - 1):.0f} %"]
                  for n, (lo, hi) in sens.box.items()])
    sim_loss = sens.simulated_max_loss
    worst = f"the feasible ones lose at most {100 * sim_loss:.1f} %" if sim_loss is not None else "none is feasible"
    rp.doc.p(f"Tolerance box for at most {100 * sens.loss:.0f} % loss: the model predicts "
             f"{100 * sens.predicted_max_loss:.1f} % at its worst corner; simulating the {sens.corners} "
             f"corners, {sens.corners_feasible} of {sens.corners} are feasible and {worst}.")


SECTIONS = (_section_intro, _section_verdict, _section_rows, _section_detours, _section_intervals, _section_draws,
            _section_gains, _section_seeds, _section_front, _section_trajectories, _section_convergence, _section_bound, _section_sensitivity)


def write_report(results_dir) -> Path:
    """Write ``report.md``, ``report.html`` and the figures of a results folder; the path of ``report.md``."""
    out = Path(results_dir)
    rp = _Report(load_result(out), out)
    fig_dir = out / "figures"
    fig_dir.mkdir(exist_ok=True)
    for old in fig_dir.glob("*.png"):
        old.unlink()
    for section in SECTIONS:
        section(rp)
    _draw(rp.figs, rp.result.n_jobs)
    for fn, text in (("report.md", rp.doc.markdown()),
                     ("report.html", rp.doc.html(out, f"smc_tune study {rp.result.study}"))):
        with replaced_whole(out / fn) as tmp:  # written whole, then renamed: never half a report
            tmp.write_text(text)
    return out / "report.md"


@functools.lru_cache(maxsize=64)
def _scenario(name_or_path: str):
    """A scenario file read once per report (figures only read it)."""
    return load_scenario(name_or_path)


def _case_scenario(result: StudyResult, case_name: str):
    """The scenario of a case, redrawn from the result's family and set description."""
    if "[" not in case_name:
        for s in SET_ORDER:
            for p in result.parts(s):
                for sc in p.scenarios or []:
                    if _scenario(sc).name == case_name:
                        return _scenario(sc)
        return _scenario(case_name)
    fam_name, rest = case_name.split("[", 1)
    seed, index = (int(v) for v in rest.rstrip("]").split(":"))
    fam = result.families[fam_name]
    return draw_member(fam, seed, index, PlantConfig(), name=fam_name, base=_scenario(fam.base)).scenario
