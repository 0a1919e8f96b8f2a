"""Export tuned gains for deployment: a ROS 2 parameter file or JSON, and read them back.

The parameters a deployment needs are listed once, in :data:`PARAMETERS`;
the exporter writes exactly those, the example node in ``examples/`` declares
exactly those, and :func:`load_gains` reads them back.

ROS 2 parameter files (rclpy/rclcpp); ``/**`` applies them to the node whatever its name
(``--node NAME`` writes a named one)::

    /**:
      ros__parameters:
        lambda_p: 1.0
        avoidance:
          r_o: 0.15          # nested keys are the dotted name avoidance.r_o

A double written as ``1`` (an integer) is rejected by ROS 2, so every double is
written with a decimal point.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
from pathlib import Path

import yaml

from . import __version__
from .controller import AvoidanceSettings, ControllerSettings, Gains
from .errors import InputError, read_text, yaml_error

__all__ = ["PARAMETERS", "parameters_of", "write_ros2", "write_json", "load_gains", "export_result"]

#: (dotted name, type, description).  Types are those of ROS 2 parameters.
PARAMETERS = (
    ("lambda_p", float, "proportional gain of the sliding surface"),
    ("lambda_i", float, "integral gain [1/s]"),
    ("lambda_d", float, "derivative gain [s]"),
    ("k", float, "switching gain [m/s]"),
    ("a", float, "offset of the tracked point ahead of the axle [m]"),
    ("sig", str, "switching function: sign, sat or tanh"),
    ("phi", float, "boundary layer of sat/tanh"),
    ("control_rate", float, "control loop rate [Hz]"),
    ("u_max", float, "largest commanded linear velocity [m/s]"),
    ("w_max", float, "largest commanded angular velocity [rad/s]"),
    ("derivative_filter_tau", float, "low-pass time constant of the error derivatives [s]"),
    ("anti_windup", bool, "freeze the integral while avoiding or saturated"),
    ("avoidance.enabled", bool, "apply the LiDAR avoidance rule"),
    ("avoidance.r_o", float, "trigger distance R_o [m]"),
    ("avoidance.u_avoid", float, "linear velocity while avoiding [m/s]"),
    ("avoidance.w_avoid", float, "angular velocity while avoiding [rad/s]"),
    ("avoidance.sector_deg", float, "front sector width [deg]"),
    ("avoidance.invalid", str, "invalid returns: ignore or too_close"),
    ("avoidance.release", float, "hysteresis release distance [m]"),
    ("avoidance.hold_time", float, "minimum avoidance episode [s]"),
    ("avoidance.turn", str, "turn direction: left or away"),
    ("reference.x", list, "x_d(t) = c0 + c1 t + c2 cos(c3 t + c4) [m]"),
    ("reference.y", list, "y_d(t) = c0 + c1 t + c2 cos(c3 t + c4) [m]"),
    ("reference.start", list, "pose (x, y, psi) the reference assumes the robot starts at [m, m, rad]"),
)
#: Parameters an older export may lack, and the value they then take.
OPTIONAL = {"reference.start": [0.0, 0.0, 0.0]}
PARAMETER_TYPES = {name: typ for name, typ, _ in PARAMETERS}


def parameters_of(gains: Gains, settings: ControllerSettings, reference=None, start=(0.0, 0.0, 0.0)) -> dict:
    """Flat ``dotted name -> value`` of everything in :data:`PARAMETERS`."""
    av = settings.avoidance
    flat = {"lambda_p": gains.lambda_p, "lambda_i": gains.lambda_i, "lambda_d": gains.lambda_d,
            "k": gains.k, "a": settings.a, "sig": settings.sig, "phi": settings.phi,
            "control_rate": settings.control_rate, "u_max": settings.u_max, "w_max": settings.w_max,
            "derivative_filter_tau": settings.derivative_filter_tau, "anti_windup": settings.anti_windup,
            "avoidance.enabled": av.enabled, "avoidance.r_o": av.r_o, "avoidance.u_avoid": av.u_avoid,
            "avoidance.w_avoid": av.w_avoid, "avoidance.sector_deg": av.sector_deg,
            "avoidance.invalid": av.invalid, "avoidance.release": av.release_distance,
            "avoidance.hold_time": av.hold_time, "avoidance.turn": av.turn}
    ref = reference if reference is not None else [[0.0] * 5, [0.0] * 5]
    flat["reference.x"] = [float(v) for v in ref[0]]
    flat["reference.y"] = [float(v) for v in ref[1]]
    flat["reference.start"] = [float(v) for v in start]
    out = {}
    for name, typ, _ in PARAMETERS:
        v = flat[name]
        out[name] = float(v) if typ is float else (bool(v) if typ is bool else v)
    return out


def _nest(flat: dict) -> dict:
    out: dict = {}
    for name, v in flat.items():
        node = out
        *parents, leaf = name.split(".")
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = v
    return out


def _flatten(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flatten(v, key + "."))
        else:
            out[key] = v
    return out


class _RosDumper(yaml.SafeDumper):
    """Doubles always carry a decimal point (or an exponent with one)."""


def _float_repr(dumper, value: float):
    if math.isnan(value) or math.isinf(value):
        raise ValueError("ROS 2 parameters must be finite")
    text = repr(float(value))
    if "e" in text or "E" in text:
        mant, exp = text.lower().split("e")
        if "." not in mant:
            mant += ".0"
        text = f"{mant}e{exp}"
    elif "." not in text:
        text += ".0"
    return dumper.represent_scalar("tag:yaml.org,2002:float", text)


def _list_repr(dumper, value):
    return dumper.represent_sequence("tag:yaml.org,2002:seq", value, flow_style=True)


_RosDumper.add_representer(float, _float_repr)
_RosDumper.add_representer(list, _list_repr)


def write_ros2(path, flat: dict, *, node: str = "/**", provenance: dict | None = None) -> Path:
    """Write a ROS 2 parameter file (``--ros-args --params-file``)."""
    path = Path(path)
    body = yaml.dump({node: {"ros__parameters": _nest(flat)}}, Dumper=_RosDumper, sort_keys=False,
                     default_flow_style=False)
    head = ["# smc_tune: tuned sliding-mode controller gains for a TurtleBot3 Burger",
            "# load with: ros2 run <pkg> <node> --ros-args --params-file " + path.name]
    for k, v in (provenance or {}).items():
        head.append(f"# {k}: {v}")
    _atomic_write(path, "\n".join(head) + "\n" + body)
    return path


def write_json(path, flat: dict, *, provenance: dict | None = None) -> Path:
    path = Path(path)
    _atomic_write(path, json.dumps({"parameters": flat, "provenance": provenance or {}}, indent=2) + "\n")
    return path


def _atomic_write(path: Path, text: str) -> None:
    """Write whole or not at all (a temporary file renamed over the target)."""
    import os

    tmp = path.with_name(path.name + ".part")
    try:
        tmp.write_text(text)
        os.replace(tmp, path)
    except OSError as exc:
        tmp.unlink(missing_ok=True) if tmp.parent.is_dir() else None
        raise InputError(f"cannot write {path}: {exc.strerror}") from None


def _check_types(flat: dict, source) -> None:
    for name, v in flat.items():
        typ = PARAMETER_TYPES.get(name)
        if typ is None:
            raise InputError(f"{source}: unknown parameter {name!r}")
        if typ is float and not isinstance(v, float):
            raise InputError(f"{source}: parameter {name} must be a double written with a decimal point, "
                             f"got {v!r}")
        if typ is bool and not isinstance(v, bool):
            raise InputError(f"{source}: parameter {name} must be true or false, got {v!r}")
        if typ is str and not isinstance(v, str):
            raise InputError(f"{source}: parameter {name} must be a string, got {v!r}")
    for n, v in OPTIONAL.items():
        flat.setdefault(n, list(v))
    for n in ("reference.x", "reference.y", "reference.start"):
        v = flat.get(n)
        want = 3 if n == "reference.start" else 5
        if v is not None and (not isinstance(v, list) or len(v) != want
                              or not all(isinstance(q, (int, float)) and not isinstance(q, bool)
                                         and math.isfinite(q) for q in v)):
            raise InputError(f"{source}: parameter {n} must be a list of {want} finite numbers, got {v!r}")
    for name, v in flat.items():
        if PARAMETER_TYPES.get(name) is float and not math.isfinite(v):
            raise InputError(f"{source}: parameter {name} must be finite, got {v}")
    missing = [n for n in PARAMETER_TYPES if n not in flat]
    if missing:
        raise InputError(f"{source}: missing parameter(s) {', '.join(missing)}")


def read_parameters(path) -> dict:
    """The flat parameters of an exported file (ROS 2 YAML or JSON)."""
    path = Path(path)
    text = read_text(path)
    if path.suffix == ".json":
        try:
            flat = json.loads(text)["parameters"]
        except (json.JSONDecodeError, KeyError, TypeError):
            raise InputError(f"{path}: not an smc_tune gains JSON file") from None
    else:
        try:
            data = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            raise yaml_error(path, exc) from None
        if not isinstance(data, dict) or len(data) != 1:
            raise InputError(f"{path}: expected one node with ros__parameters")
        (node,) = data.values()
        if not isinstance(node, dict) or "ros__parameters" not in node:
            raise InputError(f"{path}: expected '<node>: ros__parameters: ...'")
        flat = _flatten(node["ros__parameters"])
    _check_types(flat, path)
    return flat


def load_gains(path, with_settings: bool = False):
    """Read gains (and, with ``with_settings``, the controller settings) from an exported file.

    >>> import tempfile, os
    >>> from smc_tune.controller import Gains, ControllerSettings
    >>> p = os.path.join(tempfile.mkdtemp(), "g.yaml")
    >>> _ = write_ros2(p, parameters_of(Gains(1, 0.5, 1e-6, 0.01), ControllerSettings()))
    >>> load_gains(p)
    Gains(lambda_p=1.0, lambda_i=0.5, lambda_d=1e-06, k=0.01)
    """
    flat = read_parameters(path)
    try:
        gains = Gains(flat["lambda_p"], flat["lambda_i"], flat["lambda_d"], flat["k"])
        if not with_settings:
            return gains
        av = AvoidanceSettings(enabled=flat["avoidance.enabled"], r_o=flat["avoidance.r_o"],
                               u_avoid=flat["avoidance.u_avoid"], w_avoid=flat["avoidance.w_avoid"],
                               sector_deg=flat["avoidance.sector_deg"], invalid=flat["avoidance.invalid"],
                               release=flat["avoidance.release"], hold_time=flat["avoidance.hold_time"],
                               turn=flat["avoidance.turn"])
        cs = ControllerSettings(a=flat["a"], sig=flat["sig"], phi=flat["phi"],
                                control_rate=flat["control_rate"], u_max=flat["u_max"], w_max=flat["w_max"],
                                derivative_filter_tau=flat["derivative_filter_tau"],
                                anti_windup=flat["anti_windup"], avoidance=av)
    except ValueError as exc:
        raise InputError(f"{path}: {exc}") from None
    return gains, cs


def reference_of(flat: dict):
    """``t -> (h_d, h_d_dot)`` from the exported generic reference coefficients."""
    cx, cy = flat["reference.x"], flat["reference.y"]

    def ref(t):
        out, vel = [], []
        for p0, v, A, w, f in (cx, cy):
            out.append(p0 + v * t + A * math.cos(w * t + f))
            vel.append(v - A * w * math.sin(w * t + f))
        return tuple(out), tuple(vel)

    return ref


def _find_row(summary: dict, name: str):
    rows = summary["optimizers"] + summary.get("combinations", [])
    for r in rows:
        if r["name"] == name:
            return r
    raise InputError(f"no result {name!r} in the summary; there are: {', '.join(r['name'] for r in rows)}")


def export_result(results_dir, *, optimizer: str | None = None, fmt: str = "ros2",
                  node: str = "/**", out=None, force: bool = False) -> Path:
    """Export a study's tuned gains: the best result that passes validation, by default.

    A result that fails the study's gate (its validation set, or its training set
    when the study has none) is refused with an :class:`InputError` naming why,
    unless ``force``; the file then says so in its provenance.
    """
    results_dir = Path(results_dir)
    spath = results_dir / "summary.json"
    try:
        summary = json.loads(spath.read_text())
    except FileNotFoundError:
        raise InputError(f"{results_dir}: no summary.json (run the study first)") from None
    except json.JSONDecodeError:
        raise InputError(f"{spath}: not a valid summary (run the study again)") from None
    if fmt not in ("ros2", "json"):
        raise InputError(f"--format must be ros2 or json, got {fmt!r}")
    gate_set = summary.get("gate_set", "validation")
    if optimizer is not None:
        row = _find_row(summary, optimizer)
    elif summary.get("best"):
        row = _find_row(summary, summary["best"])
    else:
        opts = summary["optimizers"]
        if not force:
            why = "; ".join(f"{o['name']}: {o['gate']['reason']}" for o in opts)
            raise InputError(f"{spath}: no result passes the {gate_set} set, so nothing is exported ({why}); "
                             f"--force exports the least bad one anyway")
        row = min(opts, key=lambda o: (o["gate"]["passed"] is False,
                                       *[p["n_collided"] for p in (o.get(gate_set) or {}).values()]))
    passed = bool(row.get("gate", {}).get("passed"))
    if not passed and not force:
        raise InputError(f"{row['name']} fails the {gate_set} set ({row['gate']['reason']}): it is not exported; "
                         f"--force exports it anyway")
    from .controller import with_rule

    cfg = dict(summary["config"]["controller"])
    cfg["avoidance"] = AvoidanceSettings(**cfg["avoidance"])
    settings = with_rule(ControllerSettings(**cfg), row.get("rule") or {})
    gains = Gains(**row["gains"])
    ref = summary["reference"]["coefficients"]
    flat = parameters_of(gains, settings, ref, summary["reference"].get("start", OPTIONAL["reference.start"]))

    def counts(set_name):
        return ", ".join(f"{lb} {p['collisions']}" for lb, p in (row.get(set_name) or {}).items()) or "-"

    prov = {"study": summary["study"], "study_file_sha256": summary["file_sha256"],
            "toolkit_version": __version__,
            "date": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
            "result": row["name"], "method": row.get("method", ""), "seed": row.get("seed", ""),
            "run": row.get("run", ""), "plant_profile": Path(str(summary["config"].get("profile", ""))).stem,
            "train_contacts": counts("train"), "validation_contacts": counts("validation"),
            "test_contacts": counts("test"),
            "gate": (f"passes {gate_set}" if passed else f"FAILS {gate_set}, exported with --force: "
                     f"{row['gate']['reason']}"),
            "reference": "of the training scenario: " + summary["reference"]["scenario"]}
    if out is None:
        out = results_dir / ("gains.yaml" if fmt == "ros2" else "gains.json")
    if fmt == "ros2":
        return write_ros2(out, flat, node=node, provenance=prov)
    return write_json(out, flat, provenance=prov)
