"""Two controllers on the same draws of the random effects: the paired comparison a user trusts.

One draw of a plant's slip, noise and jitter can move a short path's ISE by a factor of two, so a comparison
with the paper's gains runs both controllers on the same ``n`` draws (common random numbers: draw ``i`` is
keyed ``case_key(seed, i)`` for both) and reports contacts k/N, wins k/N, the ratio of the mean ISEs and its
95 % paired-bootstrap interval.  ``smc-tune simulate --draws N`` prints it; a study's ``analysis.draws`` puts
it in the summary and the report for every obstacle-free case of its held-out sets.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..model.family import draw_keys
from ..model.scenario import load_scenario
from ..runtime.records import Gains
from ..sim import SimConfig, Simulator

__all__ = ["PairedDraws", "paired_draws", "draws_task"]


@dataclass(frozen=True)
class PairedDraws:
    """Two controllers on the same ``n`` draws of the random effects of one scenario (common random numbers:
    draw ``i`` is the same noise, slip and jitter for both), and the verdict a user needs: contacts k/N each,
    wins k/N, the ratio of mean ISEs and its 95 % paired-bootstrap interval (over the draws where neither touched
    anything: a run with a contact has no score)."""

    scenario: str
    profile: str
    seed: int
    ise: np.ndarray
    """(n,) the controller's ISE per draw (NaN where it touched)"""
    base_ise: np.ndarray
    """(n,) the paper's gains' ISE on the same draws"""
    collided: np.ndarray
    base_collided: np.ndarray
    ratio_ci95: tuple | None
    """the 95 % paired-bootstrap interval of mean ISE / the paper's mean ISE (None with fewer than 2 scored draws)"""

    @property
    def n(self) -> int:
        """Draws."""
        return len(self.ise)

    @property
    def scored(self) -> np.ndarray:
        """The draws where neither controller touched anything."""
        return ~self.collided & ~self.base_collided

    @property
    def wins(self) -> int:
        """Scored draws on which the controller's ISE is below the paper's gains'."""
        return int(np.sum(self.ise[self.scored] < self.base_ise[self.scored]))

    @property
    def mean_ratio(self) -> float:
        """Mean ISE over the scored draws, over the paper's gains' there (NaN if none is scored)."""
        ok = self.scored
        return float(np.mean(self.ise[ok]) / np.mean(self.base_ise[ok])) if ok.any() else math.nan

    def text(self) -> str:
        """The verdict in a few lines."""
        ok = self.scored
        head = (f"{self.scenario} on the {self.profile} plant, {self.n} paired draws of the random effects (seed "
                f"{self.seed}): contacts {int(self.collided.sum())}/{self.n}, the paper's gains "
                f"{int(self.base_collided.sum())}/{self.n}")
        if not ok.any():
            return head + "\n  no draw where neither touched: no tracking comparison"
        ci = ("" if self.ratio_ci95 is None else
              f" [95 % CI {self.ratio_ci95[0]:.3f}, {self.ratio_ci95[1]:.3f}]")
        return (head + f"\n  mean ISE {np.mean(self.ise[ok]):.5g} against the paper's gains' "
                f"{np.mean(self.base_ise[ok]):.5g}: ratio {self.mean_ratio:.3f}{ci}; wins {self.wins}/{int(ok.sum())}"
                + (f" (over the {int(ok.sum())} draws where neither touched)" if not ok.all() else ""))

    def to_dict(self) -> dict:
        """JSON-ready numbers (NaN as None)."""
        def num(v):
            return float(v) if np.isfinite(v) else None

        return {"scenario": self.scenario, "profile": self.profile, "seed": self.seed, "draws": self.n,
                "contacts": int(self.collided.sum()), "paper_contacts": int(self.base_collided.sum()),
                "scored": int(self.scored.sum()), "wins": self.wins, "mean_ratio": num(self.mean_ratio),
                "ratio_ci95": None if self.ratio_ci95 is None else [float(x) for x in self.ratio_ci95],
                "ise": [num(v) for v in self.ise], "paper_ise": [num(v) for v in self.base_ise]}


def _ratio_interval(a: np.ndarray, b: np.ndarray, seed: int, n_resamples: int = 2000) -> tuple | None:
    """95 % paired-bootstrap interval (scipy.stats.bootstrap, percentile) of mean(a) / mean(b)."""
    if len(a) < 2:
        return None
    if np.ptp(a) == 0 and np.ptp(b) == 0:
        r = float(np.mean(a) / np.mean(b))
        return (r, r)
    from scipy.stats import bootstrap

    res = bootstrap((a, b), lambda x, y, axis: np.mean(x, axis=axis) / np.mean(y, axis=axis), paired=True,
                    vectorized=True, n_resamples=n_resamples, confidence_level=0.95, method="percentile",
                    random_state=np.random.default_rng(seed))
    return (float(res.confidence_interval.low), float(res.confidence_interval.high))


def paired_draws(gains: Gains, settings, scenario, config: SimConfig, n: int, seed: int = 0, *, base_gains=None,
                 base_settings=None, profile: str = "", engine: str = "auto") -> PairedDraws:
    """``gains`` (under ``settings``) against the paper's gains (``base_gains``, under ``base_settings``: default
    the paper's gains with the default settings, as ``smc-tune simulate`` runs them) on ``n`` draws of the random
    effects of ``scenario``, the same for both: draw ``i`` is keyed ``draw_keys(scenario, n)[i]`` (by its
    content, as a study's ``draws: n`` of it) under the simulator's ``seed``."""
    from ..runtime.records import ControllerSettings
    from ..tuning.baseline import paper_gains

    if n < 1:
        raise InputError("--draws must be at least 1")
    base_gains = paper_gains() if base_gains is None else base_gains
    base_settings = ControllerSettings() if base_settings is None else base_settings
    keys = draw_keys(load_scenario(scenario), n)
    out = []
    for g, cs in ((gains, settings), (base_gains, base_settings)):
        sim = Simulator([scenario] * n, replace(config, controller=cs), seed=seed, keys=keys, engine=engine)
        m = sim.run(g.as_array()[None, :]).metrics
        out.append((np.asarray(m["ise"][0], dtype=float), np.asarray(m["collided"][0]) > 0.5))
    (ise, col), (bise, bcol) = out
    ok = ~col & ~bcol
    return PairedDraws(scenario=sim.scenarios[0].name, profile=profile, seed=seed, ise=ise, base_ise=bise,
                       collided=col, base_collided=bcol, ratio_ci95=_ratio_interval(ise[ok], bise[ok], seed))


def draws_task(study, best, items) -> list:
    """(A study's task) the best row (an ``OptimizerRow``) against the study's baseline gains under the paper's
    rule, over ``study.spec.analysis.draws`` paired draws of each ``(set, part, case)`` in ``items``, each case on
    its own plant: ``[{set, part, **PairedDraws.to_dict()}, ...]``."""
    from ..runtime.law import with_rule
    from ..tuning.baseline import paper_rule

    spec = study.spec
    n, seed = spec.analysis.draws, spec.seed
    base_cfg = spec.sim_config()
    mine = with_rule(base_cfg.controller, best.rule)
    paper = with_rule(base_cfg.controller, paper_rule())
    out = []
    for set_name, part, case in items:
        cfg = replace(base_cfg, plant=case.plant)
        v = paired_draws(best.as_gains(), mine, case.scenario, cfg, n, seed, base_gains=study.baseline_gains(),
                         base_settings=paper, profile=case.setup or Path(spec.config.profile).stem)
        out.append({"set": set_name, "part": part, **v.to_dict()})
    return out
