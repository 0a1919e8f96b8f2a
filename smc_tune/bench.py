"""Benchmarks: simulator throughput, and whole studies on one and two cores.

Run ``python -m smc_tune.bench`` (``--help`` for options) for robot-steps per
second on ``paper_circle`` at 100 Hz, ``python -m smc_tune.bench study`` for the
shipped studies at n_jobs = 1 and 2.  It prints, for
B*M = 1, 64 and 1024 rollouts of 9,000 steps each, the throughput of the
compiled engine and of the numpy engine, next to a plain-Python scalar loop of
the same law (the deployable :class:`~smc_tune.controller.SMCController` and
the same robot model, one rollout), and the ratios to that reference.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

import numpy as np

from .controller import ControllerSettings
from .ops import SCALAR
from .scenario import load_scenario
from .sim import SimConfig, Simulator, simulate
from .sim.model import Layout, Structure, control_step, scan_step

PAPER_GAINS = (1.0, 0.5, 1e-6, 0.02)


def scalar_loop(scenario, cfg: SimConfig, gains, seconds: float | None = None) -> tuple[int, float]:
    """Plain-Python reference: the same model code on Python floats, one step at a time.

    Returns ``(steps, wall seconds)``.
    """
    n_box = sum(o.kind == "box" for o in scenario.obstacle_list())
    n_circ = len(scenario.obstacle_list()) - n_box
    S = Structure.of(cfg, n_box, n_circ)
    L = Layout(S)
    P = L.unpack_params([float(v) for v in L.param_matrix([gains], cfg, [scenario])[:, 0]])
    st = {k: float(v) for k, v in L.unpack_state(L.initial_state([scenario], 1)[:, 0]).items()}
    n = int(round(scenario.duration * cfg.controller.control_rate))
    if seconds is not None:
        n = min(n, int(seconds * cfg.controller.control_rate))
    feat = None
    t0 = time.perf_counter()
    for k in range(n):
        if k % S.steps_per_scan == 0:
            feat = scan_step(SCALAR, P, st, S)
        st = control_step(SCALAR, P, st, feat, S)
    return n, time.perf_counter() - t0


def run(sizes=(1, 64, 1024), rate=100.0, repeats=3, numpy_max=1024, threads=2, out=sys.stdout):
    sc = load_scenario("paper_circle")
    cfg = SimConfig(controller=ControllerSettings(control_rate=rate))
    steps_per = int(round(sc.duration * rate))
    # Reference: plain-Python scalar loop.
    n_ref, t_ref = scalar_loop(sc, cfg, PAPER_GAINS, seconds=20.0)
    ref = n_ref / t_ref
    rows = [{"engine": "python-scalar", "rollouts": 1, "steps_per_s": ref, "ratio": 1.0,
             "ms_per_rollout": 1e3 * t_ref / n_ref * steps_per}]
    rng = np.random.default_rng(0)
    # A prepared simulator, as the optimizers use it; the first call compiles (or loads) the kernel.
    sim = Simulator([sc], cfg, engine="casadi", n_threads=threads)
    sim.run([PAPER_GAINS])
    for R in sizes:
        G = np.tile(PAPER_GAINS, (R, 1)) * rng.uniform(0.8, 1.2, size=(R, 4))
        G[:, 2] = 1e-6
        best = math.inf
        for _ in range(repeats):
            best = min(best, sim.run(G).wall_time)
        rows.append({"engine": f"casadi ({threads} threads)", "rollouts": R,
                     "steps_per_s": R * steps_per / best, "ratio": R * steps_per / best / ref,
                     "ms_per_rollout": 1e3 * best / R})
        if R <= numpy_max:
            res = simulate(G, [sc], cfg, engine="numpy")
            rows.append({"engine": "numpy", "rollouts": R, "steps_per_s": R * steps_per / res.wall_time,
                         "ratio": R * steps_per / res.wall_time / ref,
                         "ms_per_rollout": 1e3 * res.wall_time / R})
    print(f"paper_circle with obstacles, {rate:g} Hz, {steps_per} steps per rollout", file=out)
    print(f"{'engine':<22}{'rollouts':>9}{'M steps/s':>12}{'x scalar':>10}{'ms/rollout':>12}", file=out)
    for r in rows:
        print(f"{r['engine']:<22}{r['rollouts']:>9}{r['steps_per_s'] / 1e6:>12.3f}"
              f"{r['ratio']:>10.1f}{r['ms_per_rollout']:>12.3f}", file=out)
    return rows


def run_studies(paths=("studies/paper_circle.yaml", "studies/paper_sweep.yaml"), out=sys.stdout):
    """Each study with n_jobs = 1 and 2: wall times, speed-up, and the optimizers' figures."""
    import tempfile

    import yaml

    from .study import run_study

    rows = []
    for path in paths:
        data = yaml.safe_load(open(path))
        walls = {}
        summaries = {}
        for n_jobs in (1, 2):
            with tempfile.TemporaryDirectory() as tmp:
                p = os.path.join(tmp, "study.yaml")
                d = dict(data, n_jobs=n_jobs)
                d["scenarios"] = {k: [s if "/" not in s else os.path.abspath(s) for s in v]
                                  for k, v in data["scenarios"].items()}
                with open(p, "w") as fh:
                    yaml.safe_dump(d, fh)
                t0 = time.perf_counter()
                summaries[n_jobs] = run_study(p, quiet=True, out=os.path.join(tmp, "out"))
                walls[n_jobs] = time.perf_counter() - t0
        s = summaries[2]
        n_eval = sum(o["n_evaluations"] for o in s["optimizers"]) + sum(
            sw["points"] for sw in s["sweeps"].values())
        print(f"\n{data['name']}: {n_eval} evaluations; n_jobs=1 {walls[1]:.2f} s, n_jobs=2 {walls[2]:.2f} s, "
              f"speed-up {walls[1] / walls[2]:.2f}", file=out)
        feas = [o["train"]["objective"] for o in s["optimizers"] if o["train"]["feasible"]]
        best = min(feas) if feas else None
        print(f"  {'':<16}{'train J':>10}{'test J':>10}{'evals':>7}{'time s':>8}  vs best", file=out)
        for o in [s["baseline"]] + s["optimizers"]:
            j = o["train"]["objective"]
            te = o.get("test", {}).get("objective")
            gap = f"{100 * (j - best) / best:+.1f} %" if best and o["train"]["feasible"] else \
                ("infeasible" if not o["train"]["feasible"] else "")
            print(f"  {o['name']:<16}{j:>10.4f}{(te if te is not None else float('nan')):>10.4f}"
                  f"{o.get('n_evaluations', 0):>7}{o.get('wall_time', 0):>8.2f}  {gap}", file=out)
        same = all(a["gains"] == b["gains"] for a, b in zip(summaries[1]["optimizers"], s["optimizers"]))
        print(f"  identical results for n_jobs 1 and 2: {same}", file=out)
        rows.append({"study": data["name"], "wall_1": walls[1], "wall_2": walls[2],
                     "speedup": walls[1] / walls[2], "identical": same})
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m smc_tune.bench", description=__doc__.split("\n")[0])
    ap.add_argument("what", nargs="?", choices=("sim", "study"), default="sim",
                    help="'sim': simulator throughput (default); 'study': the shipped studies at n_jobs 1 and 2")
    ap.add_argument("--sizes", default="1,64,1024", help="rollout counts, comma-separated")
    ap.add_argument("--rate", type=float, default=100.0, help="control rate [Hz]")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--json", action="store_true", help="print the rows as JSON")
    a = ap.parse_args(argv)
    if a.what == "study":
        rows = run_studies()
        if a.json:
            print(json.dumps(rows, indent=2))
        return 0
    sizes = tuple(int(s) for s in a.sizes.split(","))
    rows = run(sizes, a.rate, a.repeats, threads=a.threads,
               out=sys.stderr if a.json else sys.stdout)
    if a.json:
        print(json.dumps(rows, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
