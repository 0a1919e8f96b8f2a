"""Command line: ``smc-tune``.

A thin layer over the library: parse, call, print.  Bad input ends in one
message on stderr and exit code 2, never a traceback.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
from pathlib import Path

import numpy as np

from ._version import __version__
from .errors import InputError, Interrupted

__all__ = ["main"]

COMMANDS = ("simulate", "scenarios", "profiles", "optimizers", "schema", "study", "validate", "report", "export", "check",
            "calibrate", "record", "compare")


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="smc-tune",
        description="Tune the sliding-mode controller of a TurtleBot3 Burger in simulation.",
        epilog="'smc-tune STUDY.yaml' is short for 'smc-tune study STUDY.yaml'.\n\n"
               "example:\n  smc-tune studies/paper_circle.yaml && smc-tune export results/paper_circle\n\n"
               "exit codes:\n  0    done (check: the controller holds)\n"
               "  1    check: the controller does not hold; an internal error (a traceback: please report it)\n"
               "  2    bad input: one message naming what is wrong, nothing written\n"
               "  130  interrupted (Ctrl-C): a study keeps its journal, continue with --resume\n"
               "  143  terminated (SIGTERM): as 130",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = ap.add_subparsers(dest="command", metavar="COMMAND")

    def add(name, help, description=None, example=""):
        return sub.add_parser(name, help=help, description=description or help, epilog="example:\n" + example,
                              formatter_class=argparse.RawDescriptionHelpFormatter)

    sp = add("simulate", "simulate one gain vector on one scenario and print metrics",
             "Simulate gains on a scenario (or a family) and print the metrics.",
             "  smc-tune simulate --gains-file results/paper_circle/gains.yaml --scenario figure_eight\n"
             "  smc-tune simulate --gains 1,0.5,1e-6,0.01 --family results/paper_circle --n 200\n"
             "  smc-tune simulate --gains-file results/paper_circle/gains.yaml --scenario figure_eight --draws 12")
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
                    help="plant profile: a shipped name (burger, burger_remote, burger_lds02, gazebo, ideal) or a "
                         "YAML path (default burger, as smc_tune.simulate in Python)")
    sp.add_argument("--seed", type=_seed, default=0,
                    help="seed of the random effects (noise, slip, jitter) and of the family's members")
    sp.add_argument("--engine", choices=("auto", "numpy", "casadi"), default="auto",
                    help="the compiled lane kernel (casadi, what auto takes) or the numpy reference; they agree "
                         "to the last bit")
    sp.add_argument("--footprint", choices=("rect", "circle"), default=None,
                    help="the robot's footprint for contacts (default: the study's, a rectangle)")
    sp.add_argument("--draws", type=int, default=1,
                    help="compare with the paper's gains over this many paired draws of the random effects (the "
                         "same noise, slip and jitter for both; 12 is a sound start): contacts, wins k/N, the "
                         "mean ISE ratio and its 95 %% paired-bootstrap interval (default 1: one run's metrics)")
    sp.add_argument("--json", action="store_true", help="print one JSON object of metrics")

    add("scenarios", "list the shipped scenarios", example="  smc-tune scenarios")
    add("profiles", "list the shipped plant profiles", example="  smc-tune profiles")
    add("optimizers", "list the search methods with their options, defaults and meanings",
        "List every search method a study's optimizers may name (method:), its library, and each of its options "
        "(options:) with its default and meaning.", "  smc-tune optimizers")
    s = add("schema", "print the JSON Schema of a study, scenario, profile or family file (for an editor)",
            "Print the JSON Schema of a file kind: an editor (VS Code's YAML extension) then validates and "
            "completes the file (shipped files name it on their first line: # yaml-language-server: $schema=...).",
            "  smc-tune schema study > study.schema.json")
    s.add_argument("kind", choices=("study", "scenario", "profile", "family"), help="which file kind")
    s.add_argument("--doc", action="store_true", help="the kind's field reference in Markdown instead "
                   "(every field's type, default and meaning)")

    s = add("study", "run a study (also: smc-tune STUDY.yaml)", "Run a study file and write results/<name>/.",
            "  smc-tune studies/paper_circle.yaml\n  smc-tune studies/paper_circle.yaml --resume")
    s.add_argument("study", help="study YAML file")
    s.add_argument("--resume", action="store_true", help="continue from the journal of an interrupted run")
    s.add_argument("--quiet", action="store_true", help="no progress bar and no table")
    s.add_argument("--out", default=None, help="results folder (default: results/<study name>)")
    s = add("report", "write report.md and report.html of a results folder",
            "Write report.md, report.html and figures from results/<study>/.",
            "  smc-tune report results/paper_circle")
    s.add_argument("results", help="a study's results folder")
    s = add("export", "export tuned gains for deployment",
            "Export a study's tuned gains as a ROS 2 parameter file or JSON.",
            "  smc-tune export results/paper_circle\n  smc-tune export results/paper_circle --pick 2 --out pick2.yaml")
    s.add_argument("results", help="a study's results folder")
    s.add_argument("--optimizer", default=None, help="which result (default: the best feasible)")
    s.add_argument("--pick", type=int, default=None, metavar="N",
                   help="export point N of the report's trade-off table instead (it must pass the gate too)")
    s.add_argument("--format", choices=("ros2", "json"), default="ros2",
                   help="a ROS 2 parameter file (--params-file, the default) or JSON")
    s.add_argument("--node", default="/**", type=_node_name,
                   help="ROS 2 node name the parameters are for (default /**: any node, whatever its name)")
    s.add_argument("--out", default=None, help="output file (default: results/<study>/gains.yaml|json)")
    s.add_argument("--force", action="store_true",
                   help="export a result that fails the study's validation set (marked so in the file)")
    s = add("check", "re-check an exported controller on a fresh held-out family",
            "Simulate the exported controller of a study on fresh members of its held-out family and say "
            "whether it holds (exit 0) or not (exit 1).",
            "  smc-tune check results/paper_circle --n 200\n  smc-tune check results/paper_circle --profile gazebo")
    s.add_argument("results", help="a study's results folder")
    s.add_argument("--n", type=int, default=200, help="fresh members (default 200)")
    s.add_argument("--seed", type=_seed, default=None, help="seed of the fresh set (default: one the study never used)")
    s.add_argument("--gains-file", default=None, help="gains file to check (default: results/<study>/gains.yaml)")
    s.add_argument("--family", default=None, help="which of the study's families (default: its held-out one)")
    s.add_argument("--profile", default=None,
                   help="check on this set-up's plant and LiDAR instead of the study's (a shipped profile: gazebo, "
                        "burger, burger_remote, burger_lds02, ideal; or a profile file); the family's layouts and "
                        "start spread, without its plant variations")
    s = add("calibrate", "fit a plant profile to a ROS 2 recording (rosbag2)",
            "Fit the plant parameters a rosbag2 recording of the robot determines (command latency, wheel lag, "
            "limits, truncation, wheel and track scales, slip, odometry and scan timing, range noise) and write "
            "a profile.",
            "  smc-tune calibrate calib_run --out profiles/myrobot.yaml --truth-topic /mocap/burger/pose")
    s.add_argument("bag", help="the bag folder (sqlite3 or MCAP storage)")
    s.add_argument("--out", required=True, help="profile file to write, e.g. profiles/myrobot.yaml")
    s.add_argument("--base", default="burger", help="profile whose values the bag cannot determine (default burger)")
    _topic_args(s)
    s.add_argument("--boot", type=int, default=200, help="bootstrap resamples for the intervals (default 200)")
    s.add_argument("--seed", type=_seed, default=0, help="seed of the bootstrap")
    s = add("record", "write simulated runs as ROS 2 recordings (rosbag2)",
            "Simulate a controller and write the run as a rosbag2 folder with the robot's topics (/cmd_vel, "
            "/odom, /tf, /scan), the ground truth, the reference (nav_msgs/Path) and the obstacles (MarkerArray).",
            "  smc-tune record --gains-file results/paper_circle/gains.yaml --scenario paper_circle --out run1\n"
            "  ros2 bag play run1 --clock   # with use_sim_time in RViz")
    s.add_argument("results", nargs="?", default=None,
                   help="a study's results folder: one bag per row of its summary, on a held-out case")
    s.add_argument("--out", required=True, help="bag folder to write (with a results folder: a folder of bags)")
    s.add_argument("--gains-file", default=None, help="exported gains file (gains, rule and settings)")
    s.add_argument("--gains", default=None, help="lambda_p,lambda_i,lambda_d,k (default: the paper's)")
    s.add_argument("--scenario", default="paper_circle", help="shipped scenario name or YAML path")
    s.add_argument("--case", type=int, default=0,
                   help="with a results folder: which member of its test family (default 0)")
    s.add_argument("--profile", default="burger", help="plant profile name or file (default burger)")
    s.add_argument("--seed", type=_seed, default=0, help="seed of the plant's random draws")
    s.add_argument("--storage", choices=("mcap", "sqlite3"), default="mcap",
                   help="the bag's storage: MCAP (the default of Jazzy, Foxglove) or sqlite3 (Humble's default)")
    s.add_argument("--bag-version", type=int, choices=(8, 9), default=8,
                   help="rosbag2 metadata version: 8 (default) plays on Humble and later, 9 on Jazzy and later")
    s.add_argument("--start", default="0",
                   help="when the bag's clock starts: 'now' (wall-clock stamps: RViz and Foxglove without "
                        "--clock) or seconds since 1970 (default 0: the run's own clock; play it with "
                        "ros2 bag play --clock and use_sim_time)")
    s = add("compare", "how well a profile predicts a recording",
            "Replay a recording's commands through a profile's plant (open loop) and, with --gains-file and "
            "--scenario, the controller in the loop from the recorded start; report and plot the prediction "
            "error of the pose.",
            "  smc-tune compare calib_run --profile profiles/myrobot.yaml --truth-topic /mocap/burger/pose")
    s.add_argument("bag", help="the bag folder")
    s.add_argument("--profile", required=True, help="plant profile name or file (e.g. a calibrated one)")
    s.add_argument("--gains-file", default=None, help="the controller of a closed-loop recording")
    s.add_argument("--scenario", default=None, help="the scenario of a closed-loop recording")
    s.add_argument("--seed", type=_seed, default=0, help="seed of the closed-loop simulation's draws")
    s.add_argument("--out", default=None, help="folder for report.md, compare.png, compare.json "
                                               "(default: compare-<bag name>)")
    _topic_args(s)
    s = add("validate", "check a study file without running it",
            "Validate a study file with the checks a run makes; nothing is written.",
            "  smc-tune validate studies/paper_circle.yaml")
    s.add_argument("study", help="study YAML file")

    return ap


def _cmd_simulate(a) -> int:
    from dataclasses import replace

    from .model.plant import load_lidar, load_profile
    from .model.scenario import load_scenario
    from .sim import SimConfig, metric_docs

    gains, settings = _controller_of(a)
    plant = load_profile(a.profile)
    try:
        if a.rate is not None:
            settings = replace(settings, control_rate=a.rate)
        cfg = SimConfig(plant=plant, lidar=load_lidar(a.profile), controller=settings)
        if a.footprint is not None:
            cfg = replace(cfg, robot=replace(cfg.robot, footprint=a.footprint))
    except ValueError as exc:
        raise InputError(f"{'--rate: ' if a.rate is not None else ''}{exc}") from None
    if not (0 <= a.seed < 2**26):
        raise InputError(f"--seed must be in [0, 2**26), got {a.seed}")
    if a.family is not None:
        return _simulate_family(a, gains, cfg)
    from .sim import simulate

    sc = load_scenario(a.scenario)
    if a.draws != 1:
        return _simulate_draws(a, gains, cfg, sc)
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


def _simulate_draws(a, gains, cfg, sc) -> int:
    """``simulate --draws N``: the controller against the paper's gains over N paired draws."""
    from .study.draws import paired_draws

    if a.draws < 1:
        raise InputError(f"--draws must be at least 1, got {a.draws}")
    v = paired_draws(gains, cfg.controller, sc, cfg, a.draws, a.seed, profile=Path(str(a.profile)).stem,
                     engine=a.engine)
    print(json.dumps(v.to_dict()) if a.json else v.text())
    return 0


def _simulate_family(a, gains, cfg) -> int:
    """``simulate --family``: the controller on n members of a family, summarised."""
    from pydantic import ValidationError

    from .files import format_validation_error, load_yaml
    from .model.family import FamilySpec, draw_cases
    from .model.scenario import resolve_beside
    from .results.check import family_from, simulate_cases
    from .tuning.objective import CostSpec, judge

    p = Path(a.family)
    if p.is_dir():
        from .study.result import load_result

        name, fam, _ = family_from(load_result(p))
        if fam is None:
            raise InputError(f"{p}: the study has no family")
    else:
        node, data = load_yaml(p)
        try:
            fam = FamilySpec.model_validate(data)
        except ValidationError as exc:
            raise InputError(format_validation_error(exc, str(p), node)) from None
        fam = fam.model_copy(update={"base": resolve_beside(p, fam.base)})  # as a study reads it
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


def _controller_of(a):
    """``(gains, settings)`` of ``--gains-file`` (its rule and settings too) or ``--gains`` (the paper's)."""
    from .runtime.records import ControllerSettings
    from .tuning.baseline import paper_gains

    if a.gains is not None and a.gains_file is not None:
        raise InputError("give --gains or --gains-file, not both")
    if a.gains_file is not None:
        from .runtime.params import load_gains

        return load_gains(a.gains_file, with_settings=True)
    return (paper_gains() if a.gains is None else _parse_gains(a.gains)), ControllerSettings()


def _parse_gains(text):
    from .runtime.records import Gains

    try:
        return Gains.parse(text)
    except ValueError as exc:
        raise InputError(f"--gains: {exc}") from None


def _cmd_scenarios(a) -> int:
    from .model.scenario import list_scenarios, load_scenario

    for name in list_scenarios():
        print(f"{name:<20} {load_scenario(name).description}")
    return 0


def _cmd_schema(a) -> int:
    from .schemas import reference, schema_text

    sys.stdout.write(reference(a.kind) if a.doc else schema_text(a.kind))
    return 0


def _cmd_optimizers(a) -> int:
    from .tuning.optimize import describe_methods

    sys.stdout.write(describe_methods())
    return 0


def _cmd_profiles(a) -> int:
    from .model.plant import list_profiles, read_profile

    for name in list_profiles():
        print(f"{name:<12} {read_profile(name).description}")
    return 0


def _cmd_study(a) -> int:
    from .workflow import run_study

    run_study(a.study, resume=a.resume, quiet=a.quiet, out=a.out)
    return 0


def _cmd_report(a) -> int:
    from .results.report import write_report

    print(write_report(a.results))
    return 0


def _topic_args(s) -> None:
    s.add_argument("--cmd-topic", default="/cmd_vel", help="geometry_msgs Twist or TwistStamped (default /cmd_vel)")
    s.add_argument("--odom-topic", default="/odom", help="nav_msgs/Odometry (default /odom)")
    s.add_argument("--scan-topic", default="/scan", help="sensor_msgs/LaserScan (default /scan)")
    s.add_argument("--truth-topic", default=None,
                   help="ground-truth pose: PoseStamped, Odometry or /tf (default: none)")
    s.add_argument("--truth-frame", default=None, help="with --truth-topic /tf: the robot's child frame")


def _read_bag(a):
    from .recordings.bag import read_bag

    return read_bag(a.bag, cmd_topic=a.cmd_topic, odom_topic=a.odom_topic, scan_topic=a.scan_topic,
                    truth_topic=a.truth_topic, truth_frame=a.truth_frame)


def _cmd_calibrate(a) -> int:
    from .model.plant import load_lidar, load_profile
    from .recordings.calibrate import calibrate, write_profile

    if a.boot < 20:
        raise InputError("--boot must be at least 20")
    out = Path(a.out)
    if out.suffix not in (".yaml", ".yml"):
        raise InputError(f"--out {out}: a profile file ends in .yaml")
    base = load_profile(a.base)
    rec = _read_bag(a)
    from tqdm import tqdm

    with tqdm(total=4, desc=f"calibrate {Path(a.bag).name}", unit=" stages", file=sys.stderr, leave=False) as bar:
        cal = calibrate(rec, base, n_boot=a.boot, seed=a.seed,
                        progress=lambda stage: (bar.set_postfix_str(stage), bar.update(1)))
    path = write_profile(cal, out, lidar=load_lidar(a.base))
    print(f"{a.bag}: {rec.duration:.1f} s, {len(rec.cmd['t'])} commands, {len(rec.odom['t'])} odometry messages"
          + (f", {len(rec.scan['t'])} scans" if rec.scan is not None else "")
          + (", ground truth" if rec.truth is not None else ""))
    for k, e in cal.estimates.items():
        print(f"  {k:<18} {e.text()}")
    und = cal.undetermined
    if und:
        print(f"not determined by this bag (kept at the {a.base} profile's values): {', '.join(und)}")
    print(f"profile written to {path} (use it as config.profile: {path} in a study, or --profile {path})")
    return 0


def _node_name(text: str) -> str:
    """``--node``: ``/**``, or a ROS 2 node name (optionally with its namespace: ``/ns/name``), as rcl accepts it."""
    if text == "/**" or re.fullmatch(r"(/?[A-Za-z_][A-Za-z0-9_]*)+", text or "") and "__" not in text:
        return text
    raise argparse.ArgumentTypeError(f"not a ROS 2 node name: {text!r} (letters, digits and underscores, not "
                                     f"starting with a digit, optionally /namespace/; or /** for any node)")


def _seed(text: str) -> int:
    """``--seed``: a whole number in [0, 2**26), as every seed of the toolkit (argparse: one message, exit 2)."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a whole number in [0, 2**26), got {text!r}") from None
    if not 0 <= v < 2**26:
        raise argparse.ArgumentTypeError(f"must be a whole number in [0, 2**26), got {v}")
    return v


def _cmd_record(a) -> int:
    from .model.plant import load_lidar, load_profile
    from .model.scenario import load_scenario
    from .recordings.record import record_run
    from .sim import SimConfig

    if a.results is not None:
        return _record_results(a)
    gains, settings = _controller_of(a)
    plant = load_profile(a.profile)
    sc = load_scenario(a.scenario)
    try:
        cfg = SimConfig(plant=plant, lidar=load_lidar(a.profile), controller=settings)
    except ValueError as exc:
        raise InputError(f"--profile {a.profile}: {exc}") from None
    path, run = record_run(a.out, gains.as_array(), sc, cfg, seed=a.seed,
                           storage=a.storage, version=a.bag_version, start=_start_of(a.start))
    _say_recorded(path, sc.name, run)
    return 0


def _start_of(text: str) -> float:
    """``--start``: 'now' (the wall clock, whole seconds) or seconds since 1970."""
    import math
    import time

    if str(text).strip().lower() == "now":
        return float(int(time.time()))
    try:
        v = float(text)
    except ValueError:
        raise InputError(f"--start must be 'now' or seconds since 1970, got {text!r}") from None
    if not (math.isfinite(v) and 0.0 <= v < 2**31):
        raise InputError(f"--start must be 'now' or seconds since 1970 in [0, 2**31), got {text!r}")
    return v


def _say_recorded(path, case, run) -> None:
    m = run.metrics
    what = (f"contact at {m['collision_time']:.1f} s" if m["collided"] > 0.5 else f"ISE {m['ise']:.4g}")
    print(f"{path}: {case}, {run.t[-1]:.1f} s ({what}); play it with `ros2 bag play {path} --clock` (and "
          f"use_sim_time:=true) or open it in Foxglove")


def _record_results(a) -> int:
    """One bag per row of a study's summary, on member ``--case`` of its test family."""
    from .runtime.law import with_rule
    from .model.family import draw_member
    from .recordings.record import record_run
    from .results.check import family_from
    from .sim import SimConfig
    from .study.result import load_result

    res = Path(a.results)
    result = load_result(res)
    name, fam, _ = family_from(result)
    if fam is None:
        raise InputError(f"{res}: the study has no family to take a case from; record one scenario with --scenario")
    seed_part = next(p.seed for s in ("test", "validation", "train") for p in result.parts(s) if p.family == name)
    if a.case < 0:
        raise InputError("--case must be 0 or more")
    case = draw_member(fam, seed_part, a.case, result.config.plant_config(), name=name)
    base = result.config.controller_settings()
    start = _start_of(a.start)
    out = Path(a.out)
    if out.exists():
        raise InputError(f"{out} exists already: bags are never overwritten (remove it or choose another --out)")
    from tqdm import tqdm

    done = []
    rows = [r for r in result.rows() if r is not result.baseline_ideal]  # (the ideal one: the baseline elsewhere)
    for row in tqdm(rows, desc=f"record {len(rows)} bags", unit=" bags", file=sys.stderr, leave=False):
        cfg = SimConfig(robot=result.config.robot_config(), lidar=result.config.lidar_config(), plant=case.plant,
                        controller=with_rule(base, row.rule or {}))
        safe = re.sub(r"[^A-Za-z0-9._-]+", "_", row.name).strip("_")
        path, run = record_run(out / safe, row.gains_array(), case.scenario, cfg, seed=result.seed,
                               plant=case.plant, key=case.key, storage=a.storage, version=a.bag_version,
                               start=start)
        _say_recorded(path, case.scenario.name, run)
        done.append(path)
    if not done:
        raise InputError(f"{res}: the summary has no row with gains")
    return 0


def _cmd_compare(a) -> int:
    from .model.plant import load_lidar, load_profile
    from .recordings.compare import compare, summary_text, write_compare

    plant = load_profile(a.profile)
    closed = None
    if (a.gains_file is None) != (a.scenario is None):
        raise InputError("a closed-loop comparison needs both --gains-file and --scenario")
    if a.gains_file is not None:
        from .runtime.params import load_gains
        from .model.scenario import load_scenario

        gains, settings = load_gains(a.gains_file, with_settings=True)
        closed = (gains.as_array(), settings, load_scenario(a.scenario), a.seed)
    rec = _read_bag(a)
    res = compare(rec, plant, profile_name=str(a.profile), closed_loop=closed, lidar=load_lidar(a.profile))
    out = write_compare(res, rec, a.out or f"compare-{Path(a.bag).resolve().name}")
    print(summary_text(res))
    print(f"\nwritten: {out}/report.md, compare.png, compare.json")
    return 0


def _cmd_export(a) -> int:
    from .results.export import export_result

    print(export_result(a.results, optimizer=a.optimizer, fmt=a.format, node=a.node, out=a.out, force=a.force,
                        pick=a.pick))
    return 0


def _cmd_check(a) -> int:
    from .results.check import check_result

    res, spec = check_result(a.results, n=a.n, seed=a.seed, gains_file=a.gains_file, family=a.family,
                             profile=a.profile, quiet=False)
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
               "optimizers": _cmd_optimizers, "schema": _cmd_schema,
               "study": _cmd_study,
               "validate": _cmd_validate, "report": _cmd_report, "export": _cmd_export,
               "check": _cmd_check, "calibrate": _cmd_calibrate, "record": _cmd_record,
               "compare": _cmd_compare}[a.command]
    import signal

    from . import errors

    def on_signal(signum, frame):  # SIGTERM ends a run as Ctrl-C does: journal kept, message, resume hint
        errors.interrupted = True
        if signum == signal.SIGTERM:
            errors.received_signal = "SIGTERM"
        raise KeyboardInterrupt

    try:
        signal.signal(signal.SIGTERM, on_signal)
        signal.signal(signal.SIGINT, on_signal)
    except ValueError:  # not the main thread (an embedding program): leave its handlers alone
        pass
    code_of = lambda: 143 if errors.received_signal == "SIGTERM" else 130
    try:
        try:
            _check_out(getattr(a, "out", None))
            return handler(a)
        finally:
            from .pool import shutdown_workers

            shutdown_workers()  # at once: an idle pool left to the interpreter's exit takes 0.6 s to stop
    except Interrupted as exc:
        print(f"smc-tune: {exc}", file=sys.stderr)
        return code_of()
    except InputError as exc:
        print(f"smc-tune: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("smc-tune: " + ("terminated (SIGTERM)" if errors.received_signal == "SIGTERM" else "interrupted"),
              file=sys.stderr)
        return code_of()
    except BrokenPipeError:  # output piped into `head`: stop quietly (and let the exit's flush go nowhere)
        try:
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        except OSError:
            pass
        return 0
    except OSError as exc:  # a file-system error the command did not name itself: the file and the reason
        where = exc.filename or "a file"
        print(f"smc-tune: error: cannot use {where}: {exc.strerror or exc}", file=sys.stderr)
        return 2


def _check_out(out) -> None:
    """An ``--out`` path is one a file system and the toolkit's own readers take: not empty, no control
    character (a newline in a file name breaks every line-based tool), no component longer than 255 bytes."""
    if out is None:
        return
    if not out.strip():
        raise InputError("--out is empty: give a file or folder name")
    bad = [c for c in out if ord(c) < 32 or ord(c) == 127]
    if bad:
        raise InputError(f"--out {out!r} holds a control character ({bad[0]!r}): give a plain path")
    long = [p for p in Path(out).parts if len(p.encode()) > 255]
    if long:
        raise InputError(f"--out: the name {long[0][:40]!r}... is {len(long[0].encode())} bytes long (at most 255)")


def script() -> int:
    """The ``smc-tune`` program (and ``python -m smc_tune.cli``): :func:`main`, then an exit that skips the
    interpreter's last garbage collections over every object of the process (``gc.freeze``: 0.3 s of a
    study's 0.4 s exit here; the process ends and the system takes its memory back).  Every file is closed
    and the ``atexit`` handlers still run.  Not for a program that calls :func:`main` and goes on."""
    import gc

    code = main()
    gc.freeze()
    return code


if __name__ == "__main__":
    raise SystemExit(script())
