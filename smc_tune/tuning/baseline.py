"""The paper's hand-tuned gains, shipped as data, and how k was chosen.

``python -m smc_tune.tuning.baseline`` re-runs the sweep over k documented in
``smc_tune/model/data/paper_baseline.yaml`` and prints the figures quoted there.
"""

from __future__ import annotations

from importlib import resources

import numpy as np
import yaml

from ..runtime.law import rule_values
from ..runtime.records import ControllerSettings, Gains
from ..sim import SimConfig, simulate

__all__ = ["paper_gains", "paper_rule", "paper_start_point", "k_sweep"]


def _data() -> dict:
    return yaml.safe_load((resources.files("smc_tune.model") / "data" / "paper_baseline.yaml").read_text())


def paper_gains() -> Gains:
    """The paper's hand-tuned gains with the documented k."""
    return Gains(**_data()["gains"])


def paper_rule() -> dict:
    """The paper's avoidance rule as written (section 3.2: R_o 0.15 m, 0.05 m/s and 0.5 rad/s while avoiding,
    turning left, the reference running on), under the names a row's rule takes: the records' defaults, whatever
    a study sets for its own rule (a study's ``controller.avoidance`` is the start of its tuned rule, not the
    paper's)."""
    return rule_values(ControllerSettings())


def paper_start_point() -> Gains:
    """The paper's starting point for its hand tuning (1, 1, 0.1) with the same k."""
    return Gains(**_data()["start_point"])


def k_sweep(ks=(0.0, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1), scenario="paper_circle"):
    """Tracking-phase figures (9-19 s) of the paper's gains for several k."""
    g = paper_gains()
    G = np.array([[g.lambda_p, g.lambda_i, g.lambda_d, k] for k in ks])
    r = simulate(G, [scenario], traces=True, config=SimConfig())
    tr = r.traces
    t = tr["t"][0, 0]
    m = (t >= 9) & (t < 19)
    rows = []
    for b, k in enumerate(ks):
        w = tr["w"][b, 0][m]
        e = np.hypot(tr["ex"][b, 0], tr["ey"][b, 0])[m]
        rows.append({"k": k, "w_median": float(np.median(w)), "w_p10": float(np.percentile(w, 10)),
                     "w_p90": float(np.percentile(w, 90)), "e_max_tracking": float(e.max()),
                     "ex_peak": float(np.abs(tr["ex"][b, 0]).max()),
                     "tv_w": float(r.metrics["tv_w"][b, 0]), "ise": float(r.metrics["ise"][b, 0])})
    return rows


if __name__ == "__main__":
    for row in k_sweep():
        print("  ".join(f"{k}={v:.4g}" for k, v in row.items()))
