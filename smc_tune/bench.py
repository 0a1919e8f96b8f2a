"""Benchmarks: the kernel's cost per physics step on a study's own workload, and whole studies on one and two cores.

``python -m smc_tune.bench`` (``--help`` for options) measures nanoseconds per
physics step per core on the shipped study's training cases, with its exported
result's gains and rule (:func:`per_step`): one thread and two, alternating,
best of 3, counting only the steps the rollouts ran; ``--profile`` adds where
the time goes stage by stage (:func:`stage_profile`), ``--json`` the rows.

``python -m smc_tune.bench study`` runs the shipped studies at n_jobs = 1 and 2
(``--cold``: each run a new ``smc-tune`` process, with the toolkit's bytecode
compiled first where it is missing, as an installed package has it:
:func:`compile_bytecode`).  ``python -m smc_tune.bench
throughput`` prints rollouts per second on ``paper_circle`` for 1, 64 and 1,024
rollouts: the compiled engine on the ``ideal`` plant at 100 Hz control and on
the ``burger`` profile with range noise, the numpy engine, and a plain-Python
loop of the same model code on floats (the reference of the ratios).

``python -m smc_tune.bench cores`` measures what two cores are worth to the
compiled kernel at that moment (:func:`core_scaling`): on a virtual machine
whose two cores are two hardware threads of one physical core it is well
under 2, and no split of a study's work can beat it.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

from .errors import InputError
from .model.family import case_columns
from .model.plant import load_profile
from .model.scenario import load_scenario
from .runtime.ops import SCALAR
from .runtime.records import N_GAINS, ControllerSettings
from .sim import SimConfig, Simulator, simulate
from .sim.layout import Layout, Structure
from .sim.step import physics_step
from .study import format_summary, load_result, load_study
from .tuning.baseline import paper_gains
from .workflow import run_study

#: The paper's hand-tuned gains with the documented k (smc_tune/model/data/paper_baseline.yaml).
PAPER_GAINS = tuple(paper_gains().as_array())


def scalar_loop(scenario, cfg: SimConfig, gains, seconds: float | None = None) -> tuple[int, float]:
    """Plain-Python reference: the same model code on Python floats, one physics step at a time.

    Returns ``(steps, wall seconds)``.
    """
    n_box = sum(o.kind == "box" for o in scenario.obstacle_list())
    n_circ = len(scenario.obstacle_list()) - n_box
    L = Layout(Structure.of(cfg, n_box, n_circ))
    P = L.unpack_params([float(v) for v in L.param_matrix([gains], cfg, [scenario])[:, 0]])
    st = {k: float(v) for k, v in L.unpack_state(L.initial_state([scenario], 1, cfg)[:, 0]).items()}
    n = int(round(scenario.duration * cfg.physics_rate))
    if seconds is not None:
        n = min(n, int(seconds * cfg.physics_rate))
    t0 = time.perf_counter()
    for _ in range(n):
        st = physics_step(SCALAR, P, st, L.S)
    return n, time.perf_counter() - t0


def _gains(R, rng):
    G = np.tile(PAPER_GAINS, (R, 1)) * rng.uniform(0.8, 1.2, size=(R, N_GAINS))
    G[:, 2] = 1e-6
    return G


def run(sizes=(1, 64, 1024), repeats=3, numpy_max=64, threads=2, out=sys.stdout,
        scenarios=("paper_circle", "paper_circle_free"), profile="burger"):
    """Throughput on the 90 s paper circle, with its two boxes and without.

    Rows: the ``ideal`` plant with 100 Hz control (9,000 steps per rollout, the
    reference configuration), and the ``burger`` profile with range noise (10 Hz
    control on its 100 Hz physics grid), side by side; the plain-Python loop of
    the ideal configuration is the reference of the ratios.  A rollout that
    touches a box stops there (the paper's gains do at about 21 s, and the
    compiled engine skips the rest); without the boxes every rollout runs the
    whole 90 s.
    """
    configs = {
        "ideal, 100 Hz control": SimConfig(controller=ControllerSettings(control_rate=100.0),
                                           plant=load_profile("ideal")),
        f"{Path(profile).stem}, 10 Hz": SimConfig(plant=load_profile(profile)),
    }
    realistic = list(configs)[1]
    ref_cfg = configs["ideal, 100 Hz control"]
    sc0 = load_scenario(scenarios[0])
    steps_per = int(round(sc0.duration * ref_cfg.physics_rate))
    n_ref, t_ref = scalar_loop(sc0, ref_cfg, PAPER_GAINS, seconds=20.0)
    ref = n_ref / t_ref
    rows = [{"engine": "python-scalar", "scenario": sc0.name, "plant": "ideal, 100 Hz control", "rollouts": 1,
             "steps_per_s": ref, "rollouts_per_s": ref / steps_per, "ratio": 1.0,
             "ms_per_rollout": 1e3 * steps_per / ref}]
    rng = np.random.default_rng(0)
    for sc_name in scenarios:
        sc = load_scenario(sc_name)
        for name, cfg in configs.items():
            # A prepared simulator, as the optimizers use it; the first call compiles (or loads) the kernel.
            sim = Simulator([sc], cfg, engine="casadi", n_threads=threads)
            sim.run([PAPER_GAINS])
            steps = int(round(sc.duration * cfg.physics_rate))
            for R in sizes:
                G = _gains(R, rng)
                best = min(sim.run(G).wall_time for _ in range(repeats))
                rows.append({"engine": f"casadi ({threads} threads)", "scenario": sc.name, "plant": name,
                             "rollouts": R, "steps_per_s": R * steps / best, "rollouts_per_s": R / best,
                             "ratio": R * steps / best / ref, "ms_per_rollout": 1e3 * best / R})
            for R in sizes:
                if R <= numpy_max and name.startswith("ideal") and sc_name == scenarios[0]:
                    res = simulate(_gains(R, rng), [sc], cfg, engine="numpy")
                    rows.append({"engine": "numpy", "scenario": sc.name, "plant": name, "rollouts": R,
                                 "steps_per_s": R * steps / res.wall_time, "rollouts_per_s": R / res.wall_time,
                                 "ratio": R * steps / res.wall_time / ref,
                                 "ms_per_rollout": 1e3 * res.wall_time / R})
    ideal = {(r["scenario"], r["rollouts"]): r["rollouts_per_s"] for r in rows
             if r["engine"].startswith("casadi") and r["plant"].startswith("ideal")}
    for r in rows:
        r["vs_ideal"] = (r["rollouts_per_s"] / ideal[r["scenario"], r["rollouts"]]
                         if r["engine"].startswith("casadi") else None)
    print(f"90 s paper circle, {steps_per} steps per rollout; 'x scalar': against the plain-Python loop of the "
          f"ideal plant at 100 Hz; 'vs ideal': rollouts/s against the ideal plant's on the same scenario", file=out)
    print(f"{'engine':<20}{'scenario':<19}{'plant':<24}{'rollouts':>9}{'M steps/s':>11}{'rollouts/s':>12}"
          f"{'x scalar':>10}{'ms/rollout':>12}{'vs ideal':>10}", file=out)
    for r in rows:
        vs = f"{r['vs_ideal']:>10.2f}" if r["vs_ideal"] is not None else f"{'':>10}"
        print(f"{r['engine']:<20}{r['scenario']:<19}{r['plant']:<24}{r['rollouts']:>9}"
              f"{r['steps_per_s'] / 1e6:>11.3f}{r['rollouts_per_s']:>12.1f}{r['ratio']:>10.1f}"
              f"{r['ms_per_rollout']:>12.3f}{vs}", file=out)
    same = _engines_agree(configs[realistic], sc0)
    print(f"{realistic}: compiled and numpy engines bit-identical on every metric: {same}", file=out)
    return rows


def _engines_agree(cfg, sc) -> bool:
    short = sc.model_copy(update={"duration": 25.0})
    G = _gains(3, np.random.default_rng(1))
    a = simulate(G, [short], cfg, engine="numpy").metrics
    b = simulate(G, [short], cfg, engine="casadi").metrics
    return all(np.array_equal(a[k], b[k], equal_nan=True) for k in a)


def study_workload(path="studies/paper_circle.yaml", results=None):
    """The rollouts a study's search runs: its training cases on its plant, with its result's gains and rule.

    Returns ``(name -> (scenarios, plants, keys), SimConfig, gains (4,), what)``: the training cases split into
    those with obstacles (``family``) and the obstacle-free ones (``free``), the study's configuration with the
    rule of its exported result (``results``, default ``results/<name>``; without one, the study's own rule and
    the paper's gains), and a line saying which gains these are.
    """
    study = load_study(path)
    folder = Path(results) if results else Path("results") / study.name
    rule, gains, what = None, np.array(PAPER_GAINS), "the paper's gains, the study's rule (no result found)"
    if (folder / "summary.json").exists():
        res = load_result(folder)
        row = res.best_row
        if row is not None:
            rule, gains, what = dict(row.rule), row.gains_array(), f"the exported result of {folder} ({row.name})"
    cfg = study.spec.sim_config(rule=rule)
    cases = [c for _, part in study.sets["train"] for c in part]
    groups = {"family": [c for c in cases if c.scenario.obstacle_list()],
              "free": [c for c in cases if not c.scenario.obstacle_list()]}
    return ({k: tuple(case_columns(v).values()) for k, v in groups.items() if v},
            cfg, np.asarray(gains, dtype=float), what)


def _steps_run(layout, Z0, Z) -> float:
    """Physics steps the rollouts actually ran (a rollout that ended early counts its steps until then)."""
    k = layout.si["kp"]
    return float(np.sum(Z[k] - Z0[k]))


def per_step(path="studies/paper_circle.yaml", results=None, candidates: int = 4, repeats: int = 3,
             threads: int = 2, out=sys.stdout) -> dict:
    """Nanoseconds per physics step per core of the compiled kernel on a study's own workload.

    ``candidates`` gain rows (the result's, the others within 5 % of it, as a search's population spreads) on
    each training case; single-thread and ``threads``-thread runs alternate ``repeats`` times and the fastest of
    each counts.  Only the steps the rollouts ran are counted (a contact ends a rollout).  Per core: the
    single-thread time over the steps; with ``threads`` the wall time times the threads over the steps (what
    the cores cost together, not a per-core cost when they share a physical core).
    """
    groups, cfg, g0, what = study_workload(path, results)
    rng = np.random.default_rng(0)
    G = np.vstack([g0] + [g0 * rng.uniform(0.95, 1.05, 4) for _ in range(max(0, candidates - 1))])
    rows = {}
    for name, (scs, plants, keys) in groups.items():
        sim = Simulator(scs, cfg, engine="casadi", n_threads=1, plants=plants, keys=keys)
        L = sim.layout
        Pm = L.param_matrix(G, sim.config, sim.scenarios, None, plants=sim.plants, keys=sim.keys, seed=sim.seed)
        Z0 = L.initial_state(sim.scenarios, G.shape[0], sim.config, sim.plants)
        eng = sim._get_engine(False)
        eng.run(Z0, Pm, sim.n_steps)  # (compile or load the kernel)
        best = {1: math.inf, threads: math.inf}
        for _ in range(repeats):
            for n in (1, threads):
                eng.n_threads = n
                t0 = time.perf_counter()
                Z = eng.run(Z0, Pm, sim.n_steps)
                best[n] = min(best[n], time.perf_counter() - t0)
        steps = _steps_run(L, Z0, Z)
        R = Z0.shape[1]
        rows[name] = {"rollouts": R, "cases": len(scs), "candidates": G.shape[0], "steps_run": steps,
                      "steps_scheduled": float(R * sim.n_steps), "ns_per_step_1": 1e9 * best[1] / steps,
                      f"ns_per_step_core_{threads}": 1e9 * best[threads] * threads / steps,
                      "rollouts_per_s_1": R / best[1], f"rollouts_per_s_{threads}": R / best[threads],
                      "speedup": best[1] / best[threads], "obstacles": L.S.n_box + L.S.n_circle}
    print(f"{load_study(path).name}: training cases, {G.shape[0]} gain rows ({what}); compiled kernel, "
          f"fastest of {repeats} alternating runs", file=out)
    print(f"{'cases':<8}{'rollouts':>9}{'steps run':>12}{'ns/step 1 thread':>18}{f'ns/step/core {threads} thr.':>22}"
          f"{'rollouts/s 1':>14}{f'rollouts/s {threads}':>14}{'speed-up':>10}", file=out)
    for name, r in rows.items():
        print(f"{name:<8}{r['rollouts']:>9}{r['steps_run']:>12.0f}{r['ns_per_step_1']:>18.1f}"
              f"{r[f'ns_per_step_core_{threads}']:>22.1f}{r['rollouts_per_s_1']:>14.1f}"
              f"{r[f'rollouts_per_s_{threads}']:>14.1f}{r['speedup']:>10.2f}", file=out)
    if "family" in rows and "free" in rows:
        ratio = rows["family"]["ns_per_step_1"] / rows["free"]["ns_per_step_1"]
        print(f"obstacles in reach cost x{ratio:.2f} of the obstacle-free cases per step", file=out)
    return {"study": load_study(path).name, "gains": what, "repeats": repeats, "threads": threads, "rows": rows}


def stage_profile(path="studies/paper_circle.yaml", results=None, repeats: int = 3, out=sys.stdout) -> dict:
    """Where the batch kernel's time goes on a study's workload, stage by stage (one thread).

    The training cases with obstacles (the result's gains) run on the kernel's profiling build (the same code
    with a timer around each stage of :data:`~smc_tune.sim.lanes.STAGES`, read from the CPU's time-stamp
    counter); the fastest of ``repeats`` runs counts.  Per stage: nanoseconds per physics step of a rollout
    (its share of a block's 4 lanes).  "driver" is the rest of the kernel's step (calls, moving values between
    stages); "outside the steps" the rest of the wall time (the kernel's calls, chunk bookkeeping, packing the
    running rollouts into blocks)."""
    import ctypes

    from .sim.engines import CasadiEngine
    from .sim.lanes import STAGES

    groups, cfg, g0, what = study_workload(path, results)
    scs, plants, keys = groups["family"]
    sim = Simulator(scs, cfg, engine="casadi", n_threads=1, plants=plants, keys=keys)
    L = sim.layout
    G = g0[None, :]
    Pm = L.param_matrix(G, sim.config, sim.scenarios, None, plants=sim.plants, keys=sim.keys, seed=sim.seed)
    Z0 = L.initial_state(sim.scenarios, 1, sim.config, sim.plants)
    eng = CasadiEngine(L, n_threads=1, profile=True)
    lib = eng._lanes[0]
    lib.smc_lanes_ticks.restype = ctypes.c_double
    t0, k0 = time.perf_counter(), lib.smc_lanes_ticks()
    time.sleep(0.2)
    ns_per_tick = (time.perf_counter() - t0) * 1e9 / max(lib.smc_lanes_ticks() - k0, 1.0)
    best = None
    for _ in range(repeats):
        eng.stage_times()
        t0 = time.perf_counter()
        Z = eng.run(Z0, Pm, sim.n_steps)
        wall = time.perf_counter() - t0
        if best is None or wall < best[0]:
            best = (wall, eng.stage_times())
    wall, st = best
    steps = _steps_run(L, Z0, Z)
    per = {k: v * ns_per_tick / steps for k, v in st["stages"].items()}
    kernel = st["total"] * ns_per_tick / steps
    total = wall * 1e9 / steps
    rows = [{"stage": k, "ns_per_step": v} for k, v in per.items()]
    rows.append({"stage": "driver (calls, values between stages)", "ns_per_step": max(0.0, kernel - sum(per.values()))})
    rows.append({"stage": "outside the steps (calls, chunks, Python)", "ns_per_step": max(0.0, total - kernel)})
    print(f"\nwhere the time goes (training cases with obstacles, {what}; one thread, profiling build, "
          f"{steps:.0f} steps run): {total:.1f} ns per physics step", file=out)
    print(f"{'stage':<40}{'ns per step':>13}{'share':>8}", file=out)
    for r in rows:
        print(f"{r['stage']:<40}{r['ns_per_step']:>13.1f}{100 * r['ns_per_step'] / total:>7.1f}%", file=out)
    print(f"(the timers themselves cost a little: this build's {total:.1f} ns against the normal build's above)",
          file=out)
    return {"ns_per_step": total, "stages": rows, "stage_names": list(STAGES)}


_PROBE = None


def _probe_init() -> None:
    """A worker of :func:`core_scaling`: one prepared simulator (its kernel loaded once)."""
    global _PROBE
    cfg = SimConfig(plant=load_profile("burger"))
    _PROBE = Simulator(["paper_circle_free"] * 32, cfg, engine="casadi", n_threads=1)
    _PROBE.run([PAPER_GAINS])


def _probe_run(seconds: float) -> float:
    """Rollouts per second of the compiled kernel on one thread, over about ``seconds``."""
    n, t0 = 0, time.perf_counter()
    while True:
        n += _PROBE.run([PAPER_GAINS]).gains.shape[0] * 32
        t = time.perf_counter() - t0
        if t >= seconds:
            return n / t


def core_scaling(rounds: int = 6, seconds: float = 1.0) -> dict:
    """How much two cores give this machine's compiled kernel: its throughput in two processes at once
    against one process alone (the same work, ``rounds`` alternations of about ``seconds`` each).

    Two cores that are two hardware threads of one physical core (as a virtual machine's often are)
    give a floating-point kernel well under 2x, however the work is split: that is the ceiling of a
    study's 2-job speed-up at the time of the measurement.
    """
    from concurrent.futures import ProcessPoolExecutor

    alone, both = [], []
    with ProcessPoolExecutor(2, initializer=_probe_init) as ex:
        list(ex.map(_probe_run, [0.05, 0.05]))  # both workers up
        for _ in range(rounds):
            alone.append(ex.submit(_probe_run, seconds).result())
            pair = [ex.submit(_probe_run, seconds) for _ in range(2)]
            both.append(sum(f.result() for f in pair))
    return {"ratio": float(np.median(both) / np.median(alone)), "alone": float(np.median(alone)),
            "both": float(np.median(both))}


def run_studies(paths=("studies/paper_circle.yaml", "studies/paper_sweep.yaml"), out=sys.stdout, repeats: int = 2,
                cold: bool = False, probe_rounds: int = 0, probe_seconds: float = 1.0):
    """Each study with n_jobs = 1 and 2: wall times, speed-up, and every row's contacts and ISE per set.

    The two settings alternate ``repeats`` times (1, 2, 1, 2, ...): a shared machine's speed drifts by
    tens of percent within minutes (and its two cores need not run at the same speed), which one run
    of each would read as a speed-up or a slow-down.  Two estimates are given: the fastest run of
    each, and the median over the adjacent pairs (a 1-job run and the 2-job run after it) of their
    ratio, with the lowest and highest pair.

    By default the studies run in this process, as several studies in one Python session do: the
    first 1-job run pays the imports and kernel loads of this process, the first 2-job run those of
    its worker, and later runs of either find them done.  With ``cold`` every run is a new
    ``smc-tune`` process, timed from its start to its end: what a command-line user waits for,
    imports included (the toolkit's bytecode is compiled first where it is missing:
    :func:`compile_bytecode`).

    With ``probe_rounds``, the kernel's own 2-core ratio (:func:`core_scaling`, that many rounds of
    ``probe_seconds``) is measured before and after each study: no study's 2-job speed-up can exceed it, and a
    shared machine's moves by tens of percent within minutes.
    """
    import subprocess
    import tempfile

    import yaml

    rows = []
    compiled, failed = compile_bytecode() if cold else (0, 0)
    if compiled:
        print(f"(compiled the bytecode of {compiled} of the toolkit's modules first, as pip install does: this "
              f"environment did not keep it, and each timed process would compile them again)", file=out)
    if failed:
        print(f"(could not write the bytecode of {failed} of the toolkit's modules: each timed process compiles "
              f"them again, which a user's install does not)", file=out)
    for path in paths:
        data = yaml.safe_load(open(path))
        walls = {1: math.inf, 2: math.inf}
        every = {1: [], 2: []}
        summaries = {}
        probes = [core_scaling(probe_rounds, probe_seconds)["ratio"]] if probe_rounds > 0 else []
        for n_jobs in (1, 2) * max(1, repeats):
            with tempfile.TemporaryDirectory() as tmp:
                p = os.path.join(tmp, "study.yaml")
                d = _absolute_paths(dict(data, n_jobs=n_jobs), os.path.dirname(os.path.abspath(path)))
                with open(p, "w") as fh:
                    yaml.safe_dump(d, fh)
                load_study(p)
                res = os.path.join(tmp, "out")
                t0 = time.perf_counter()
                if cold:
                    proc = subprocess.run([sys.executable, "-m", "smc_tune.cli", p, "--quiet", "--out", res],
                                          capture_output=True, text=True)
                    every[n_jobs].append(time.perf_counter() - t0)
                    if proc.returncode != 0:
                        raise RuntimeError(f"smc-tune {path} (n_jobs {n_jobs}) failed: {proc.stderr.strip()}")
                    summaries[n_jobs] = load_result(res)
                else:
                    summaries[n_jobs] = run_study(p, quiet=True, out=res)
                    every[n_jobs].append(time.perf_counter() - t0)
                walls[n_jobs] = min(every[n_jobs])
        if probe_rounds > 0:
            probes.append(core_scaling(probe_rounds, probe_seconds)["ratio"])
        s = summaries[2]
        n_eval = sum(o.n_evaluations for o in s.optimizers) + sum(sw.points for sw in s.sweeps.values())
        runs = "; ".join(f"n_jobs={k}: " + ", ".join(f"{w:.1f}" for w in every[k]) + " s" for k in (1, 2))
        pairs = [a / b for a, b in zip(every[1], every[2])]
        how = " (each run a new smc-tune process)" if cold else ""
        print(f"\n{data['name']}{how}: {n_eval} evaluations; n_jobs=1 {walls[1]:.2f} s, n_jobs=2 {walls[2]:.2f} s, "
              f"speed-up {walls[1] / walls[2]:.2f} (fastest of each); pair by pair: median "
              f"{float(np.median(pairs)):.2f}, {min(pairs):.2f} to {max(pairs):.2f} over {len(pairs)} pairs "
              f"(every run: {runs})", file=out)
        if probes:
            print(f"  two cores were worth x{probes[0]:.2f} of one for the kernel before these runs and "
                  f"x{probes[1]:.2f} after (bench cores, {probe_rounds} rounds): the ceiling of the speed-up",
                  file=out)
        print(format_summary(s), file=out)
        same = all(a.model_dump_json(include={"test", "gains"}) == b.model_dump_json(include={"test", "gains"})
                   for a, b in zip(summaries[1].optimizers, s.optimizers))  # (as JSON: NaN-aware)
        print(f"  identical results for n_jobs 1 and 2: {same}", file=out)
        rows.append({"study": data["name"], "cold": cold, "wall_1": walls[1], "wall_2": walls[2], "runs_1": every[1],
                     "runs_2": every[2], "speedup": walls[1] / walls[2], "pair_speedups": pairs,
                     "pair_speedup_median": float(np.median(pairs)), "identical": same, "cores": probes})
    return rows


def compile_bytecode(root=None) -> tuple[int, int]:
    """Compile the bytecode of the toolkit's modules (under ``root``, default the installed package) where it is
    missing or older than its source, as ``pip install`` does; ``(compiled, failed)``: how many modules it
    compiled, and how many it could not (a folder it may not write to).

    A cold run times a new process from its start, imports included.  An installed package has its
    bytecode (pip compiles it); an editable install gets it from the first import, unless the environment
    says not to write any (``PYTHONDONTWRITEBYTECODE``, as on this project's machines): then every
    process compiles the toolkit's 16,000 lines again, 0.15 s or more each, which is no user's cold start."""
    import compileall
    import importlib.util

    def stale(p) -> bool:  # (the check the import system makes: the header's source time)
        try:
            with open(importlib.util.cache_from_source(str(p)), "rb") as fh:
                head = fh.read(12)
        except OSError:
            return True
        mtime = (int(p.stat().st_mtime) & 0xFFFFFFFF).to_bytes(4, "little")
        return head != importlib.util.MAGIC_NUMBER + bytes(4) + mtime

    root = Path(root) if root is not None else Path(__file__).resolve().parent
    todo = [p for p in sorted(root.rglob("*.py")) if stale(p)]
    done = sum(bool(compileall.compile_file(str(p), force=True, quiet=2)) for p in todo)
    return done, len(todo) - done


def _absolute_paths(d: dict, root: str) -> dict:
    """A study's relative file references made absolute (it is run from a temporary folder)."""
    def fix(s):
        return os.path.join(root, s) if isinstance(s, str) and ("/" in s or s.endswith((".yaml", ".yml"))) \
            and not os.path.isabs(s) else s

    if "scenarios" in d:
        d["scenarios"] = {k: [fix(s) for s in v] for k, v in d["scenarios"].items()}
    if "sets" in d:
        sets = {}
        for k, v in d["sets"].items():
            parts = v if isinstance(v, list) else [v]
            sets[k] = [dict(p, scenarios=[fix(s) for s in p["scenarios"]]) if "scenarios" in p else p for p in parts]
        d["sets"] = sets
    for f in d.get("families", {}).values():
        f["base"] = fix(f["base"])
    if "config" in d and "profile" in d["config"]:
        d["config"] = dict(d["config"], profile=fix(d["config"]["profile"]))
    return d


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m smc_tune.bench", description=__doc__.split("\n")[0])
    ap.add_argument("what", nargs="?", choices=("sim", "throughput", "study", "cores"), default="sim",
                    help="'sim': ns per physics step per core on a study's own workload (default); 'throughput': "
                         "rollouts/s on the paper circle against the plain-Python loop; 'study': the shipped "
                         "studies at n_jobs 1 and 2; 'cores': the compiled kernel in two processes at once "
                         "against one alone")
    ap.add_argument("--study", default="studies/paper_circle.yaml",
                    help="sim: the study whose training cases, plant and exported result are the workload")
    ap.add_argument("--results", default=None, help="sim: the study's results folder (default results/<name>)")
    ap.add_argument("--candidates", type=int, default=4, help="sim: gain rows per case (default 4)")
    ap.add_argument("--profile", dest="stages", action="store_true",
                    help="sim: also print where the time goes, stage by stage")
    ap.add_argument("--sizes", default="1,64,1024", help="rollout counts, comma-separated")
    ap.add_argument("--repeats", type=int, default=None,
                    help="timed repeats (sim: of each batch, default 3; study: of each n_jobs, alternating, default 2)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--plant", default="burger",
                    help="plant profile of the realistic rows, set beside the ideal plant (default burger)")
    ap.add_argument("--studies", default="studies/paper_circle.yaml,studies/paper_sweep.yaml",
                    help="study: the study files, comma-separated (default: the two shipped ones)")
    ap.add_argument("--cold", action="store_true",
                    help="study: run each study as a new smc-tune process (imports included, the toolkit's "
                         "bytecode compiled first where it is missing, as pip install does), not in this one")
    ap.add_argument("--probe", type=int, default=4, metavar="ROUNDS",
                    help="study: measure the kernel's 2-core ratio (as 'cores' does, ROUNDS rounds of 1 s) before "
                         "and after each study, the ceiling of its speed-up; 0: not (default 4)")
    ap.add_argument("--json", action="store_true", help="print the rows as JSON")
    a = ap.parse_args(argv)
    if a.what == "study":
        paths = tuple(x for x in a.studies.split(",") if x)
        missing = [x for x in paths if not os.path.isfile(x)]
        if missing:
            ap.error(f"no such study file: {', '.join(missing)}")
        rows = run_studies(paths, repeats=a.repeats or 2, cold=a.cold, probe_rounds=a.probe)
        if a.json:
            print(json.dumps(rows, indent=2))
        return 0
    if a.what == "cores":
        r = core_scaling(rounds=a.repeats or 10)
        print(f"compiled kernel, one thread per process: {r['alone']:.0f} rollouts/s alone, {r['both']:.0f} in two "
              f"processes at once: two cores are worth x{r['ratio']:.2f} of one now (medians of "
              f"{a.repeats or 10} alternating rounds of 1 s)")
        if a.json:
            print(json.dumps(r, indent=2))
        return 0
    if a.what == "sim":
        if not os.path.isfile(a.study):
            ap.error(f"no such study file: {a.study}")
        if a.candidates < 1:
            ap.error(f"--candidates must be at least 1, got {a.candidates}")
        out = sys.stderr if a.json else sys.stdout
        r = per_step(a.study, a.results, candidates=a.candidates, repeats=a.repeats or 3, threads=a.threads,
                     out=out)
        if a.stages:
            r["stages"] = stage_profile(a.study, a.results, out=out)
        if a.json:
            print(json.dumps(r, indent=2))
        return 0
    sizes = tuple(int(s) for s in a.sizes.split(","))
    try:
        load_profile(a.plant)
    except InputError as exc:
        ap.error(str(exc))
    rows = run(sizes, a.repeats or 3, threads=a.threads, profile=a.plant,
               out=sys.stderr if a.json else sys.stdout)
    if a.json:
        print(json.dumps(rows, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
