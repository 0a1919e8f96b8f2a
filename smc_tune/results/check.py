"""Re-checking an exported controller from the command line, on cases it was not tuned on.

``smc-tune check results/NAME`` reads the exported ``gains.yaml`` (gains, rule
and settings) and the study's ``summary.json`` (its plant profile, families and
constraints), draws a **fresh** set of the study's held-out family (a seed none
of the study's sets used), simulates the exported controller there and says
plainly whether it holds: no more contacts than the study allows, the clearance
quantile at least ``min_clearance``.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from tqdm import tqdm

from ..errors import InputError
from ..model.family import draw_cases, fixed_cases
from ..model.plant import load_lidar, load_profile
from ..runtime.params import load_gains
from ..sim import SimConfig, Simulator
from ..study.result import StudyResult, load_result
from ..tuning.objective import draw_groups, judge, reference_on

__all__ = ["check_result", "CheckResult", "simulate_cases", "family_from"]


@dataclass(frozen=True)
class CheckResult:
    holds: bool
    n_cases: int
    n_collided: int
    clearance_q: float
    clearance_p5: float
    mean_ise: float
    reason: str
    family: str
    seed: int
    profile: str = ""
    """the set-up checked on ('' : the study's own plant, with the family's variations)"""

    def text(self, min_clearance: float, q: float) -> str:
        """The verdict in one paragraph: holds or not, contacts k/N, the clearance quantile against its limit, the mean
        ISE."""
        head = "HOLDS" if self.holds else "DOES NOT HOLD"
        ise = "no collision-free case" if not np.isfinite(self.mean_ise) else f"{self.mean_ise:.4f}"
        on = f" on the {self.profile} plant" if self.profile else ""
        return (f"{head} on {self.n_cases} fresh cases of {self.family}{on} (seed {self.seed}): contacts "
                f"{self.n_collided}/{self.n_cases}, {q:g}-quantile of the clearance {self.clearance_q:.3f} m "
                f"(needs {min_clearance} m), 5th-percentile clearance {self.clearance_p5:.3f} m, mean ISE {ise}"
                + ("" if self.holds else f"\n  why: {self.reason}"))


def family_from(result: StudyResult, name: str | None = None):
    """``(name, FamilySpec, seeds used)`` of a study: the named family or its first held-out one."""
    parts = [p for s in ("test", "validation", "train") for p in result.parts(s)]
    used = {p.seed for p in parts if p.seed is not None}
    if name is None:
        name = next((p.family for p in parts if p.family is not None), None)
    if name is None:
        return None, None, used
    if name not in result.families:
        raise InputError(f"no family {name!r} in the study; it has: {', '.join(result.families) or 'none'}")
    return name, result.families[name], used


def simulate_cases(gains, settings, cases, config: SimConfig, seed: int = 0, desc: str | None = None):
    """Metrics of one controller on cases (each with its plant and draws); ``desc``: show a progress bar (in
    physics steps, on standard error) with this label."""
    cfg = replace(config, controller=settings)
    sim = Simulator.of_cases(cases, cfg, seed=seed)
    with tqdm(total=sim.n_steps, desc=desc, unit=" steps", unit_scale=True, disable=desc is None,
              file=sys.stderr, leave=False) as bar:
        return sim, sim.run(np.asarray(gains, dtype=float)[None, :], progress=lambda k: bar.update(k))


def check_result(results_dir, *, n: int = 200, seed: int | None = None, gains_file=None,
                 family: str | None = None, profile: str | None = None, quiet: bool = True) -> tuple:
    """Re-score the exported controller on a fresh family set; returns ``(CheckResult, CostSpec)``.

    ``profile``: check on that set-up instead of the study's plant (a shipped profile's name, such as
    ``gazebo`` or ``burger_remote``, or a profile file): its plant and LiDAR for every member, with the
    family's layouts and start spread but not its plant variations (the set-up is what is checked)."""
    results_dir = Path(results_dir)
    result = load_result(results_dir)
    gf = Path(gains_file) if gains_file else results_dir / "gains.yaml"
    if not gf.exists():
        raise InputError(f"{gf}: no exported gains (the study exported none: its best failed validation; "
                         f"'smc-tune export --force' writes one)")
    gains, settings = load_gains(gf, with_settings=True)
    name, fam, used = family_from(result, family)
    plant, lidar = result.config.plant_config(), result.config.lidar_config()
    if profile is not None:
        plant, lidar = load_profile(profile), load_lidar(profile)
        if fam is not None:
            fam = fam.model_copy(update={"plant": {}})
    if seed is None:
        seed = max(used, default=0) + 1000  # a seed no set of the study used
    elif seed in used:
        raise InputError(f"--seed {seed} is one the study's sets used ({sorted(used)}): give a fresh one")
    if fam is None:
        names = [sc for s in ("test", "validation", "train") for p in result.parts(s) for sc in (p.scenarios or [])]
        cases = fixed_cases(names, plant)
        name = "the study's fixed scenarios"
    else:
        if n < 1:
            raise InputError("--n must be at least 1")
        cases = draw_cases(fam, n, seed, plant, name=name)
    config = SimConfig(robot=result.config.robot_config(), lidar=lidar, plant=plant)
    sim, res = simulate_cases(gains.as_array(), settings, cases, config, seed=seed,
                              desc=None if quiet else f"check on {len(cases)} cases")
    spec = result.objective
    ref = reference_on(cases, replace(config, controller=result.config.controller_settings()),
                       result.baseline.gains_array(), spec, seed)
    v = judge(res.metrics, spec, sim.scenarios, ref, draw_groups(sim.scenarios, [c.plant for c in cases]))
    st = v.stats
    out = CheckResult(holds=bool(v.feasible[0]), n_cases=len(cases), n_collided=int(st["n_collided"][0]),
                      clearance_q=float(st["clearance_q"][0]), clearance_p5=float(st["clearance_p5"][0]),
                      mean_ise=float(st["mean"][0]), reason=v.reason[0], family=name, seed=seed,
                      profile="" if profile is None else Path(str(profile)).stem)
    return out, spec
