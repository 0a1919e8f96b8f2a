"""Command line: ``smc-tune``.

A thin layer over the library: parse, call, print.  Bad input ends in one
message on stderr and exit code 2, never a traceback.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from .errors import InputError, Interrupted

__all__ = ["main"]

COMMANDS = ("simulate", "scenarios", "profiles", "study", "validate", "report", "export", "check")


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="smc-tune",
        description="Tune the sliding-mode controller of a TurtleBot3 Burger in simulation.",
        epilog="'smc-tune STUDY.yaml' is short for 'smc-tune study STUDY.yaml'.",
    )
    sub = ap.add_subparsers(dest="command", metavar="COMMAND")

    sp = sub.add_parser("simulate", help="simulate one gain vector on one scenario and print metrics",
                        description="Simulate gains on a scenario and print the metrics.")
    sp.add_argument("--scenario", default="paper_circle", help="shipped scenario name or YAML path")
    sp.add_argument("--gains", default=None,
                    help="lambda_p,lambda_i,lambda_d,k (default: the paper's baseline)")
    sp.add_argument("--gains-file", default=None,
                    help="an exported gains.yaml/gains.json: gains, rule and controller settings")
    sp.add_argument("--family", default=None,
                    help="simulate a family instead of one scenario: a results folder (its study's held-out "
                         "family) or a family YAML file")
    sp.add_argument("--n", type=int, default=50, help="members of the family (default 50)")
    sp.add_argument("--rate", type=float, default=None, help="control rate [Hz] (default 10)")
    sp.add_argument("--profile", default="burger",
                    help="plant profile: a shipped name (burger, ideal) or a YAML path (default burger)")
    sp.add_argument("--seed", type=int, default=0,
                    help="seed of the random effects (noise, slip, jitter) and of the family's members")
    sp.add_argument("--engine", choices=("auto", "numpy", "casadi"), default="auto")
    sp.add_argument("--footprint", choices=("rect", "circle"), default=None)
    sp.add_argument("--json", action="store_true", help="print one JSON object of metrics")

    sub.add_parser("scenarios", help="list the shipped scenarios")
    sub.add_parser("profiles", help="list the shipped plant profiles")

    s = sub.add_parser("study", help="run a study (also: smc-tune STUDY.yaml)",
                       description="Run a study file and write results/<name>/.")
    s.add_argument("study", help="study YAML file")
    s.add_argument("--resume", action="store_true", help="continue from the journal of an interrupted run")
    s.add_argument("--quiet", action="store_true", help="no progress bar and no table")
    s.add_argument("--out", default=None, help="results folder (default: results/<study name>)")
    s = sub.add_parser("report", help="write report.md and report.html of a results folder",
                       description="Write report.md, report.html and figures from results/<study>/.")
    s.add_argument("results", help="a study's results folder")
    s = sub.add_parser("export", help="export tuned gains for deployment",
                       description="Export a study's tuned gains as a ROS 2 parameter file or JSON.")
    s.add_argument("results", help="a study's results folder")
    s.add_argument("--optimizer", default=None, help="which result (default: the best feasible)")
    s.add_argument("--format", choices=("ros2", "json"), default="ros2")
    s.add_argument("--node", default="smc_controller", help="ROS 2 node name (default smc_controller)")
    s.add_argument("--out", default=None, help="output file (default: results/<study>/gains.yaml|json)")
    s.add_argument("--force", action="store_true",
                   help="export a result that fails the study's validation set (marked so in the file)")
    s = sub.add_parser("check", help="re-check an exported controller on a fresh held-out family",
                       description="Simulate the exported controller of a study on fresh members of its "
                                   "held-out family and say whether it holds (exit 0) or not (exit 1).")
    s.add_argument("results", help="a study's results folder")
    s.add_argument("--n", type=int, default=200, help="fresh members (default 200)")
    s.add_argument("--seed", type=int, default=None, help="seed of the fresh set (default: one the study never used)")
    s.add_argument("--gains-file", default=None, help="gains file to check (default: results/<study>/gains.yaml)")
    s.add_argument("--family", default=None, help="which of the study's families (default: its held-out one)")
    s = sub.add_parser("validate", help="check a study file without running it",
                       description="Validate a study file; nothing is written.")
    s.add_argument("study", help="study YAML file")

    return ap


def _cmd_simulate(a) -> int:
    from dataclasses import replace

    from .baseline import paper_gains
    from .controller import ControllerSettings
    from .plant import load_profile
    from .scenario import load_scenario
    from .sim import SimConfig, metric_docs

    if a.gains is not None and a.gains_file is not None:
        raise InputError("give --gains or --gains-file, not both")
    settings = ControllerSettings()
    if a.gains_file is not None:
        from .export import load_gains

        gains, settings = load_gains(a.gains_file, with_settings=True)
    else:
        gains = paper_gains() if a.gains is None else _parse_gains(a.gains)
    plant = load_profile(a.profile)
    try:
        if a.rate is not None:
            settings = replace(settings, control_rate=a.rate)
        cfg = SimConfig(plant=plant, controller=settings)
        if a.footprint is not None:
            cfg = replace(cfg, robot=replace(cfg.robot, footprint=a.footprint))
    except ValueError as exc:
        raise InputError(f"--rate: {exc}") from None
    if not (0 <= a.seed < 2**26):
        raise InputError(f"--seed must be in [0, 2**26), got {a.seed}")
    if a.family is not None:
        return _simulate_family(a, gains, cfg)
    from .sim import simulate

    sc = load_scenario(a.scenario)
    res = simulate([gains], [sc], cfg, engine=a.engine, seed=a.seed)
    row = res.to_json_dict()
    if a.json:
        print(json.dumps(row))
        return 0
    g = gains
    src = f" from {a.gains_file} (rule: turn {settings.avoidance.turn}, R_o {settings.avoidance.r_o:g} m)" \
        if a.gains_file else ""
    print(f"scenario {sc.name}, plant {a.profile}: lambda_p={g.lambda_p:g} lambda_i={g.lambda_i:g} "
          f"lambda_d={g.lambda_d:g} k={g.k:g}{src}  ({res.engine}, {res.n_steps} physics steps, "
          f"{res.wall_time * 1e3:.1f} ms)")
    if row["collided"]:
        print(f"  contact at {row['collision_time']:.2f} s (x={row['collision_x']:.3f}, y={row['collision_y']:.3f}):"
              f" the robot stops there, so the run has no tracking score")
    for k, v in row.items():
        val = "-" if v is None else f"{v:.6g}"
        print(f"  {k:<16} {val:>12}   {metric_docs[k]}")
    return 0


def _simulate_family(a, gains, cfg) -> int:
    """``simulate --family``: the controller on n members of a family, summarised."""
    import yaml
    from pydantic import ValidationError

    from .check import family_from, simulate_cases
    from .errors import format_validation_error, read_text
    from .family import FamilySpec, draw_cases
    from .objective import CostSpec, judge

    p = Path(a.family)
    if p.is_dir():
        from .check import _summary

        name, fam, _ = family_from(_summary(p))
        if fam is None:
            raise InputError(f"{p}: the study has no family")
    else:
        text = read_text(p)
        try:
            node, data = yaml.compose(text), yaml.safe_load(text)
            fam = FamilySpec.model_validate(data)
        except yaml.YAMLError as exc:
            raise InputError(f"{p}: {exc}") from None
        except ValidationError as exc:
            raise InputError(format_validation_error(exc, str(p), node)) from None
        name = p.stem
    if a.n < 1:
        raise InputError("--n must be at least 1")
    cases = draw_cases(fam, a.n, a.seed, cfg.plant, name=name)
    sim, res = simulate_cases(gains.as_array(), cfg.controller, cases, cfg, seed=a.seed)
    v = judge(res.metrics, CostSpec(), sim.scenarios)
    st = v.stats
    m = res.metrics
    if a.json:
        print(json.dumps({"family": name, "n": a.n, "seed": a.seed, "n_collided": int(st["n_collided"][0]),
                          "mean_ise": None if not np.isfinite(st["mean"][0]) else float(st["mean"][0]),
                          "clearance_p5": None if not np.isfinite(st["clearance_p5"][0])
                          else float(st["clearance_p5"][0]),
                          "collided": [bool(c > 0.5) for c in m["collided"][0]]}))
        return 0
    ise = "-" if not np.isfinite(st["mean"][0]) else f"{st['mean'][0]:.4f}"
    print(f"family {name}, {a.n} members from seed {a.seed}, plant {a.profile}: contacts "
          f"{int(st['n_collided'][0])}/{a.n}, mean ISE of the collision-free runs {ise}, 5th-percentile "
          f"clearance {st['clearance_p5'][0]:.3f} m, chattering {st['chattering_rate'][0]:.3f} per s")
    for j, nm in enumerate(sim.names):
        if m["collided"][0, j] > 0.5:
            print(f"  {nm}: contact at {m['collision_time'][0, j]:.1f} s "
                  f"(x={m['collision_x'][0, j]:.3f}, y={m['collision_y'][0, j]:.3f})")
    return 0


def _parse_gains(text):
    from .controller import Gains

    try:
        return Gains.parse(text)
    except ValueError as exc:
        raise InputError(f"--gains: {exc}") from None


def _cmd_scenarios(a) -> int:
    from .scenario import list_scenarios, load_scenario

    for name in list_scenarios():
        print(f"{name:<20} {load_scenario(name).description}")
    return 0


def _cmd_profiles(a) -> int:
    from .plant import list_profiles, read_profile

    for name in list_profiles():
        print(f"{name:<12} {read_profile(name).description}")
    return 0


def _cmd_study(a) -> int:
    from .study import run_study

    run_study(a.study, resume=a.resume, quiet=a.quiet, out=a.out)
    return 0


def _cmd_report(a) -> int:
    from .report import write_report

    print(write_report(a.results))
    return 0


def _cmd_export(a) -> int:
    from .export import export_result

    print(export_result(a.results, optimizer=a.optimizer, fmt=a.format, node=a.node, out=a.out, force=a.force))
    return 0


def _cmd_check(a) -> int:
    from .check import check_result

    res, spec = check_result(a.results, n=a.n, seed=a.seed, gains_file=a.gains_file, family=a.family)
    print(res.text(spec.min_clearance, spec.clearance_quantile))
    return 0 if res.holds else 1


def _cmd_validate(a) -> int:
    from .study import load_study

    st = load_study(a.study)
    sp = st.spec
    n = {s: sum(len(cs) for _, cs in st.sets[s]) for s in ("train", "validation", "test")}
    runs = sum(o.seeds * len(st.variants(o)) for o in sp.optimizers)
    print(f"{a.study}: valid study '{sp.name}' on the {Path(sp.config.profile).stem!r} plant: "
          f"{len(sp.optimizers)} optimizer(s) ({runs} run(s) over seeds and rule variants), "
          f"{n['train']} training, {n['validation']} validation and {n['test']} test case(s), "
          f"{len(sp.sweeps)} sweep(s)")
    return 0


def main(argv=None) -> int:
    """Entry point of ``smc-tune``; returns the exit code."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] not in COMMANDS and not argv[0].startswith("-"):
        argv = ["study"] + argv
    ap = _parser()
    a = ap.parse_args(argv)
    if a.command is None:
        ap.print_help()
        return 2
    handler = {"simulate": _cmd_simulate, "scenarios": _cmd_scenarios, "profiles": _cmd_profiles,
               "study": _cmd_study,
               "validate": _cmd_validate, "report": _cmd_report, "export": _cmd_export,
               "check": _cmd_check}[a.command]
    try:
        return handler(a)
    except Interrupted as exc:
        print(f"smc-tune: {exc}", file=sys.stderr)
        return 130
    except InputError as exc:
        print(f"smc-tune: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("smc-tune: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
