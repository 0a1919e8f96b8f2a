"""Selection, the validation gate, intervals against the baseline, and the plain-text summary.

The best result is chosen on the **validation** set among the results that pass
it (every validation part feasible under the study's constraints); the test
set is reported only.  A colliding run has a contact, never a score: every
comparison is made on the runs that have one, and collision counts are given
as ``k/N``.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .result import SET_ORDER, Gate, Spread, StudyResult

__all__ = ["gate", "choose", "select_runs", "seed_spread", "bootstrap_differences", "format_summary", "fmt_j",
           "set_objective", "non_dominated", "front_point", "mark_front", "FRONT_OBJECTIVES", "FRONT_RULE"]

#: The trade-off's objectives (FrontPoint field, sense): free-path tracking and chattering against the
#: baseline, the family's tracking, the clearance held.
FRONT_OBJECTIVES = (("free_track", "min"), ("family_ise", "min"), ("clearance_p5", "max"), ("chattering", "min"))
#: How the default export is picked among the points that pass.
FRONT_RULE = ("The default export is the point that passes the gate's set with the lowest objective there (the "
              "mean of its parts' objectives); it is on the front unless another point matches it in every "
              "objective of the front and beats it in one. `smc-tune export RESULTS --pick N` exports point N.")


def set_objective(scores: dict | None) -> float:
    """Mean of a set's part objectives (NaN if a part has none)."""
    if not scores:
        return math.nan
    vals = [p.objective for p in scores.values()]
    return float(np.mean(vals)) if all(v is not None and math.isfinite(v) for v in vals) else math.nan


def gate(scores: dict | None, on: str) -> Gate:
    """Whether a row with these part scores on the set ``on`` passes it (every part feasible), and why not."""
    parts = scores or {}
    bad = [f"{label}: {p.reason}" for label, p in parts.items() if not p.feasible]
    return Gate(on=on, passed=bool(parts) and not bad, reason="; ".join(bad))


def _key(item, on: str):
    v = set_objective(item.scores(on))
    return (0 if item.gate.passed else 1, v if math.isfinite(v) else math.inf)


def select_runs(items: list, on: str):
    """Of items with a ``gate`` and ``scores(set)`` (candidates, runs), the one to show: the lowest ``on``
    objective among those that pass, else the least bad."""
    return min(items, key=lambda r: _key(r, on))


def choose(rows: list, on: str):
    """The best row that passes the gate on ``on`` (None if none does)."""
    ok = [r for r in rows if r.gate.passed and math.isfinite(set_objective(r.scores(on)))]
    return min(ok, key=lambda r: set_objective(r.scores(on))) if ok else None


def non_dominated(values) -> np.ndarray:
    """Mask of the rows of ``values`` (n, k), every column to be minimised, that no other row dominates (at
    least as good in every column, better in one).  NaN counts as the worst value.

    >>> non_dominated(np.array([[1.0, 2.0], [2.0, 1.0], [2.0, 2.0], [1.0, 2.0]])).tolist()
    [True, True, False, True]
    """
    v = np.where(np.isnan(np.asarray(values, dtype=float)), np.inf, np.asarray(values, dtype=float))
    le = (v[:, None, :] <= v[None, :, :]).all(axis=2)  # le[j, i]: j at least as good as i everywhere
    lt = (v[:, None, :] < v[None, :, :]).any(axis=2)
    dominated = (le & lt).any(axis=0)
    return ~dominated


def front_point(index: int, name: str, gains: dict, rule: dict, scores: dict, passed: bool) -> dict:
    """A :class:`~smc_tune.study.result.FrontPoint`'s fields from a row's or candidate's part scores on the gate's
    set (``on_front`` left False: :func:`non_dominated` over the passing points sets it)."""
    parts = list(scores.values())
    obstacle = [p for p in parts if _finite(p.avoid_per_obstacle)]

    def pick(attr, how, among=parts):
        vals = [getattr(p, attr) for p in among if _finite(getattr(p, attr))]
        return float(how(vals)) if vals else None

    n_col = sum(int(p.n_collided) for p in parts)
    n = sum(int(p.n_cases) for p in parts)
    return dict(index=index, name=name, gains=dict(gains), rule=dict(rule or {}), passed=bool(passed), on_front=False,
                contacts=f"{n_col}/{n}", free_track=pick("track_ratio", max), family_ise=pick("ise_mean", np.mean, obstacle),
                clearance_p5=None if any(p.n_collided > 0 and not _finite(p.clearance_p5) for p in parts)
                else pick("clearance_p5", min), chattering=pick("smooth_ratio", max),
                switch_ratio=pick("switch_ratio", max), toggles=pick("avoid_per_obstacle", np.mean, obstacle),
                w_rate_obstacles=pick("tv_w_rate", np.mean, obstacle), extra_path=pick("extra_path", np.mean),
                rejoin_time=pick("rejoin_time", np.mean), progress_min=pick("progress_min", min),
                objective=set_objective(scores) if parts else None)


def _finite(v) -> bool:
    return v is not None and math.isfinite(v)


def mark_front(points: list) -> list:
    """``points`` (front_point dicts) with ``on_front`` set among those that pass, by :data:`FRONT_OBJECTIVES`."""
    for p in points:
        p["on_front"] = False
    ok = [p for p in points if p["passed"]]
    if ok:
        cols = [[(p[k] if p[k] is not None else math.nan) * (1.0 if sense == "min" else -1.0)
                 for k, sense in FRONT_OBJECTIVES] for p in ok]
        for p, f in zip(ok, non_dominated(np.array(cols))):
            p["on_front"] = bool(f)
    return points


def seed_spread(runs: list) -> Spread:
    """Best, median and worst training J at the end of an optimizer's runs (feasible ones), and the count."""
    vals = sorted(r.final_fun for r in runs if r.final_feasible and r.final_fun is not None
                  and math.isfinite(r.final_fun))
    if not vals:
        return Spread(n_runs=len(runs), n_feasible=0)
    return Spread(n_runs=len(runs), n_feasible=len(vals), best=vals[0], median=float(np.median(vals)),
                  worst=vals[-1], spread=vals[-1] - vals[0])


def bootstrap_differences(row_part: dict, base_part: dict, n_resamples: int, seed: int) -> dict:
    """95 % paired bootstrap intervals (scipy.stats.bootstrap, percentile) on one part's cases.

    (scipy.stats is imported here, on the workers that compute the intervals: its import takes about
    0.4 s, which the main process would otherwise spend between two phases.)

    * ``collision_rate``: row minus baseline, over all cases;
    * ``ise``: row minus baseline over the cases where neither touched an obstacle
      (None, with the count, when there are fewer than two such cases);
    * ``row_ise``: the row's own mean ISE over its collision-free cases.
    """
    from scipy.stats import bootstrap

    rc = np.asarray(row_part["cases"]["collided"]) > 0.5
    bc = np.asarray(base_part["cases"]["collided"]) > 0.5
    ri = np.asarray(row_part["cases"]["ise"], dtype=float)
    bi = np.asarray(base_part["cases"]["ise"], dtype=float)
    rng = np.random.default_rng(seed)

    def ci(samples, paired):
        if n_resamples <= 0 or len(samples[0]) < 2:
            return None
        if all(np.ptp(s) == 0 for s in samples):
            d = float(np.mean(samples[0]) - (np.mean(samples[1]) if len(samples) > 1 else 0.0))
            return [d, d]
        stat = (lambda a, b, axis: np.mean(a, axis=axis) - np.mean(b, axis=axis)) if len(samples) == 2 \
            else (lambda a, axis: np.mean(a, axis=axis))
        r = bootstrap(tuple(samples), stat, paired=paired, vectorized=True, n_resamples=n_resamples,
                      confidence_level=0.95, method="percentile", random_state=rng)
        return [float(r.confidence_interval.low), float(r.confidence_interval.high)]

    out = {"collision_rate": {"value": float(rc.mean() - bc.mean()),
                              "ci95": ci([rc.astype(float), bc.astype(float)], True)}}
    both = ~rc & ~bc
    n_both = int(both.sum())
    if n_both >= 2:
        out["ise"] = {"value": float(np.mean(ri[both] - bi[both])), "n": n_both,
                      "ci95": ci([ri[both], bi[both]], True)}
    else:
        out["ise"] = {"value": None, "n": n_both, "ci95": None}
    ok = ~rc
    out["row_ise"] = ({"value": float(ri[ok].mean()), "n": int(ok.sum()), "ci95": ci([ri[ok]], False)}
                      if ok.sum() >= 1 else {"value": None, "n": 0, "ci95": None})
    return out


def fmt_j(v, width: int = 10) -> str:
    """An objective, or 'contact' where a run touched an obstacle (it has no score)."""
    if v is None or not math.isfinite(v):
        return f"{'contact':>{width}}"
    return f"{v:>{width}.4f}"


def _cell(part, width: int = 18) -> str:
    if part is None:
        return f"{'-':>{width}}"
    j = part.objective
    js = "contact" if j is None or not math.isfinite(j) else f"{j:.3f}"
    return f"{js + ' ' + part.collisions:>{width}}"


def format_summary(result: StudyResult) -> str:
    """A plain-text table of a result: objective and contacts ``k/N`` per set, the gate, the best."""
    first = {s: (result.parts(s)[0] if result.parts(s) else None) for s in SET_ORDER}
    shown = [s for s in SET_ORDER if first[s]]
    lines = [f"study {result.study}: {result.wall_time:.1f} s on {result.n_jobs} job(s), "
             f"plant {Path(str(result.config.profile)).stem}",
             "J (mean ISE over the collision-free cases) and contacts k/N; " +
             "; ".join(f"{s}: {first[s].label} ({first[s].n} cases)" for s in shown)]
    lines.append(f"{'':<26}" + "".join("  " + f"{s + ' J, contacts':>18}" for s in shown)
                 + f"{'p5 clear':>10}{'evals':>7}  gate")
    for r in result.rows():
        cells = "".join("  " + _cell(r.scores(s).get(first[s].label)) for s in shown)
        tp = r.scores("test").get(first["test"].label) if first["test"] else None
        p5 = tp.clearance_p5 if tp else None
        p5s = f"{p5:>10.3f}" if p5 is not None and math.isfinite(p5) else f"{'-':>10}"
        g = r.gate
        verdict = "pass" if g and g.passed else f"FAIL ({g.on if g else '?'}: {g.reason if g else ''})"
        lines.append(f"{r.name:<26}{cells}{p5s}{getattr(r, 'n_evaluations', 0):>7}  {verdict}")
    extra = [f"  {s} {p.label}: " + ", ".join(f"{r.name} {_cell(r.scores(s).get(p.label), 0).strip()}"
                                             for r in result.rows())
             for s in ("validation", "test") for p in result.parts(s)[1:]]
    if extra:
        lines += ["other parts:", *extra]
    for o in result.optimizers:
        sp = o.spread
        if sp.n_runs > 1:
            tail = (f"best {sp.best:.4f}, median {sp.median:.4f}, worst {sp.worst:.4f}" if sp.n_feasible
                    else "none feasible")
            lines.append(f"  {o.label}: {sp.n_runs} runs (seeds x variants), {sp.n_feasible} feasible on train; "
                         f"train J {tail}; stop: {o.stop_reason}")
    if result.best:
        lines.append(f"best (chosen on {result.gate_set}): {result.best}; exported")
    else:
        lines.append(f"no result passes the {result.gate_set} gate: nothing exported "
                     f"(smc-tune export --force writes one anyway)")
    return "\n".join(lines)
