"""Command line: ``smc-tune``.

A thin layer over the library: parse, call, print.  Bad input ends in one
message on stderr and exit code 2, never a traceback.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from .errors import InputError, Interrupted

__all__ = ["main"]

COMMANDS = ("simulate", "scenarios", "profiles", "study", "validate", "report", "export")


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
    sp.add_argument("--rate", type=float, default=None, help="control rate [Hz] (default 10)")
    sp.add_argument("--profile", default="burger",
                    help="plant profile: a shipped name (burger, ideal) or a YAML path (default burger)")
    sp.add_argument("--seed", type=int, default=0, help="seed of the random effects (noise, slip, jitter)")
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
    s = sub.add_parser("validate", help="check a study file without running it",
                       description="Validate a study file; nothing is written.")
    s.add_argument("study", help="study YAML file")

    return ap


def _cmd_simulate(a) -> int:
    from dataclasses import replace

    from .baseline import paper_gains
    from .plant import load_profile
    from .scenario import load_scenario
    from .sim import SimConfig, metric_docs, simulate

    gains = paper_gains() if a.gains is None else _parse_gains(a.gains)
    sc = load_scenario(a.scenario)
    plant = load_profile(a.profile)
    cfg = SimConfig(plant=plant)
    try:
        if a.rate is not None:
            cfg = replace(cfg, controller=replace(cfg.controller, control_rate=a.rate))
        if a.footprint is not None:
            cfg = replace(cfg, robot=replace(cfg.robot, footprint=a.footprint))
    except ValueError as exc:
        raise InputError(f"--rate: {exc}") from None
    res = simulate([gains], [sc], cfg, engine=a.engine, seed=a.seed)
    row = res.to_json_dict()
    if a.json:
        print(json.dumps(row))
        return 0
    g = gains
    print(f"scenario {sc.name}, plant {a.profile}: lambda_p={g.lambda_p:g} lambda_i={g.lambda_i:g} "
          f"lambda_d={g.lambda_d:g} k={g.k:g}  ({res.engine}, {res.n_steps} physics steps, "
          f"{res.wall_time * 1e3:.1f} ms)")
    if row["collided"]:
        print(f"  contact at {row['collision_time']:.2f} s (x={row['collision_x']:.3f}, y={row['collision_y']:.3f}):"
              f" the robot stops there, so the run has no tracking score")
    for k, v in row.items():
        val = "-" if v is None else f"{v:.6g}"
        print(f"  {k:<16} {val:>12}   {metric_docs[k]}")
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

    print(export_result(a.results, optimizer=a.optimizer, fmt=a.format, node=a.node, out=a.out))
    return 0


def _cmd_validate(a) -> int:
    from .study import load_study

    st = load_study(a.study)
    sp = st.spec
    print(f"{a.study}: valid study '{sp.name}' on the {Path(sp.config.profile).stem!r} plant: "
          f"{len(sp.optimizers)} optimizer(s), "
          f"{len(sp.scenarios.train)} training and {len(sp.scenarios.test)} held-out scenario(s), "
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
               "validate": _cmd_validate, "report": _cmd_report, "export": _cmd_export}[a.command]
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
