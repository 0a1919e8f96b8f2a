"""The deployment parameter file: a ROS 2 parameter file or JSON, written and read back.

The parameters a deployment needs are listed once, in :data:`PARAMETERS`;
the exporter writes exactly those, the ROS 2 node in ``ros/smc_tune_ros`` declares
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

import dataclasses
import json
import math
import os
from pathlib import Path

import yaml

from ..errors import InputError
from ..files import load_yaml, read_text, yaml_line
from .burger import LDS01_RANGE_MIN, LIDAR_OFFSET_X, PATH_U_LIMIT, PATH_W_LIMIT
from .records import GAIN_NAMES, AvoidanceSettings, ControllerSettings, Gains

__all__ = ["PARAMETERS", "OPTIONAL", "PARAMETER_TYPES", "write_ros2", "write_json", "read_parameters",
           "reference_of", "parameters_of", "gains_from_parameters", "settings_from_parameters", "load_gains"]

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
    ("reverse", bool, "drive backwards when the law asks (false: u >= 0; the LiDAR rule watches the front only)"),
    ("avoidance.enabled", bool, "apply the LiDAR avoidance rule"),
    ("avoidance.r_o", float, "trigger distance R_o [m]"),
    ("avoidance.u_avoid", float, "linear velocity while avoiding [m/s]"),
    ("avoidance.w_avoid", float, "angular velocity while avoiding [rad/s]"),
    ("avoidance.sector_deg", float, "front sector width [deg]"),
    ("avoidance.invalid", str, "invalid returns: ignore or too_close"),
    ("avoidance.release", float, "hysteresis release distance [m]"),
    ("avoidance.hold_time", float, "minimum avoidance episode [s]"),
    ("avoidance.turn", str, "turn direction: left or away"),
    ("avoidance.wait", str, "a reference that waits: off, after (each avoidance episode) or during (and after)"),
    ("avoidance.wait_rate", float, "the waiting reference's clock rate, a share of real time"),
    ("avoidance.settle_time", float, "settle window after an avoidance episode [s]"),
    ("avoidance.style", str, "switch (the paper: the rule takes over below r_o), filter (a barrier on the law) or "
                             "detour (the law tracks the reference moved out of a disk round the last return)"),
    ("avoidance.gamma", float, "the barrier filter's rate: the gap to r_o closes no faster than gamma times it [1/s]"),
    ("avoidance.offset", float, "how far beyond r_o the detour's keep-out disk round the last return reaches [m]"),
    ("avoidance.offset_time", float, "the time constant of the detour offset's first-order lag [s]"),
    ("reference.x", list, "x_d(t) = c0 + c1 t + c2 cos(c3 t + c4) [m]"),
    ("reference.y", list, "y_d(t) = c0 + c1 t + c2 cos(c3 t + c4) [m]"),
    ("reference.start", list, "pose (x, y, psi) the reference assumes the robot starts at [m, m, rad]"),
    ("reference.path.knots", list, "a path reference's spline knots (chord length) [m]; [0.0]: no path"),
    ("reference.path.coef_x", list, "its cubic coefficients in x, 4 per segment (highest power first)"),
    ("reference.path.coef_y", list, "its cubic coefficients in y, 4 per segment"),
    ("reference.path.speed", float, "its speed where no limit binds [m/s]"),
    ("reference.path.u_limit", float, "the speed its timing law keeps within [m/s]"),
    ("reference.path.w_limit", float, "the turn rate its timing law keeps within [rad/s]"),
    ("reference.path.closed", bool, "a lap (true) or a path that ends at its last point"),
    ("lidar.offset_x", float, "the LiDAR ahead of the axle centre in the tuning [m] (the Burger's base_scan: -0.032)"),
    ("lidar.range_min", float, "the LiDAR's physical minimum range in the tuning [m] (LDS-01 0.12, LDS-02 0.16)"),
)
#: Parameters an older export may lack.  They take the value an export of the default settings writes
#: (:data:`OPTIONAL`, made from :func:`parameters_of` at the end of this module: the records' defaults).
OPTIONAL_NAMES = ("reference.start", "reverse", "avoidance.wait", "avoidance.wait_rate", "avoidance.settle_time",
                  "avoidance.style", "avoidance.gamma", "avoidance.offset", "avoidance.offset_time",
                  "lidar.offset_x", "lidar.range_min", "reference.path.knots", "reference.path.coef_x",
                  "reference.path.coef_y", "reference.path.speed", "reference.path.u_limit",
                  "reference.path.w_limit", "reference.path.closed")
PARAMETER_TYPES = {name: typ for name, typ, _ in PARAMETERS}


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
            "# load with: ros2 launch smc_tune_ros smc_controller.launch.py params_file:=" + path.name]
    for k, v in (provenance or {}).items():
        head.append(f"# {k}: {v}")
    _atomic_write(path, "\n".join(head) + "\n" + body)
    return path


def write_json(path, flat: dict, *, provenance: dict | None = None) -> Path:
    """Write a flat parameter dictionary (and its provenance) as the JSON form of the parameter file, whole."""
    path = Path(path)
    _atomic_write(path, json.dumps({"parameters": flat, "provenance": provenance or {}}, indent=2) + "\n")
    return path


def _atomic_write(path: Path, text: str) -> None:
    """Write whole or not at all (a temporary file renamed over the target)."""

    tmp = path.with_name(path.name + ".part")
    try:
        tmp.write_text(text)
        os.replace(tmp, path)
    except OSError as exc:
        tmp.unlink(missing_ok=True) if tmp.parent.is_dir() else None
        raise InputError(f"cannot write {path}: {exc.strerror}") from None


def _check_types(flat: dict, source, line=lambda name: None) -> None:
    """Refuse a parameter of the wrong type, name or shape; ``line(name)``: the file's line of a parameter."""
    def at(name):
        n = line(name)
        return f"{source}:{n}" if n else f"{source}"

    for name, v in flat.items():
        typ = PARAMETER_TYPES.get(name)
        if typ is None:
            raise InputError(f"{at(name)}: unknown parameter {name!r}")
        if typ is float and not isinstance(v, float):
            raise InputError(f"{at(name)}: parameter {name} must be a double written with a decimal point, "
                             f"got {v!r}")
        if typ is bool and not isinstance(v, bool):
            raise InputError(f"{at(name)}: parameter {name} must be true or false, got {v!r}")
        if typ is str and not isinstance(v, str):
            raise InputError(f"{at(name)}: parameter {name} must be a string, got {v!r}")
    for n, v in OPTIONAL.items():
        flat.setdefault(n, list(v) if isinstance(v, list) else v)
    for n in ("reference.x", "reference.y", "reference.start"):
        v = flat.get(n)
        want = 3 if n == "reference.start" else 5
        if v is not None and (not isinstance(v, list) or len(v) != want
                              or not all(isinstance(q, (int, float)) and not isinstance(q, bool)
                                         and math.isfinite(q) for q in v)):
            raise InputError(f"{at(n)}: parameter {n} must be a list of {want} finite numbers, got {v!r}")
    for name, v in flat.items():
        if PARAMETER_TYPES.get(name) is float and not math.isfinite(v):
            raise InputError(f"{at(name)}: parameter {name} must be finite, got {v}")
    pk = flat.get("reference.path.knots")
    if pk is not None:
        for n in ("reference.path.knots", "reference.path.coef_x", "reference.path.coef_y"):
            v = flat[n]
            if not isinstance(v, list) or not v or not all(isinstance(q, (int, float)) and not isinstance(q, bool)
                                                           and math.isfinite(q) for q in v):
                raise InputError(f"{at(n)}: parameter {n} must be a list of finite numbers, got {v!r}")
        if len(pk) >= 2 and (len(flat["reference.path.coef_x"]) != 4 * (len(pk) - 1)
                             or len(flat["reference.path.coef_y"]) != 4 * (len(pk) - 1)
                             or any(b <= a for a, b in zip(pk, pk[1:]))):
            raise InputError(f"{at('reference.path.knots')}: a path of {len(pk)} increasing knots needs "
                             f"{4 * (len(pk) - 1)} coefficients per axis")
    missing = [n for n in PARAMETER_TYPES if n not in flat]
    if missing:
        raise InputError(f"{source}: missing parameter(s) {', '.join(missing)}")


def read_parameters(path) -> dict:
    """The flat parameters of an exported file (ROS 2 YAML or JSON)."""
    path = Path(path)
    text = read_text(path)
    line = lambda name: None  # noqa: E731
    if path.suffix == ".json":
        try:
            flat = json.loads(text)["parameters"]
        except (json.JSONDecodeError, KeyError, TypeError, RecursionError):
            raise InputError(f"{path}: not an smc_tune gains JSON file") from None
        if not isinstance(flat, dict):
            raise InputError(f"{path}: 'parameters' must be a mapping of name -> value, got a {type(flat).__name__}")
    else:
        ynode, data = load_yaml(path, text)  # (bounded: no aliases, a nesting and size limit)
        if not isinstance(data, dict) or len(data) != 1:
            raise InputError(f"{path}: expected one node with ros__parameters")
        (node,) = data.values()
        if not isinstance(node, dict) or "ros__parameters" not in node:
            raise InputError(f"{path}: expected '<node>: ros__parameters: ...'")
        if not isinstance(node["ros__parameters"], dict):
            raise InputError(f"{path}: ros__parameters must be a mapping of name -> value, got a "
                             f"{type(node['ros__parameters']).__name__}")
        (node_name,) = data
        flat = _flatten(data[node_name]["ros__parameters"])

        def line(name, root=ynode, first=node_name):
            return yaml_line(root, [first, "ros__parameters", *name.split(".")])
    _check_types(flat, path, line)
    return flat


def reference_of(flat: dict):
    """``t -> (h_d, h_d_dot)`` from the exported reference: a path's spline and timing law when the file holds
    one (``reference.path.*``, :mod:`smc_tune.runtime.pathref`), else the generic closed-form coefficients."""
    if len(flat.get("reference.path.knots") or []) >= 2:
        from .pathref import PathSpline

        sp = PathSpline.from_params({k.split(".")[-1]: flat[k] for k in flat if k.startswith("reference.path.")})

        def path_ref(t):
            h, v = sp.at_time(float(t))
            return (float(h[0, 0]), float(h[1, 0])), (float(v[0, 0]), float(v[1, 0]))

        return path_ref
    cx, cy = flat["reference.x"], flat["reference.y"]

    def ref(t):
        out, vel = [], []
        for p0, v, A, w, f in (cx, cy):
            out.append(p0 + v * t + A * math.cos(w * t + f))
            vel.append(v - A * w * math.sin(w * t + f))
        return tuple(out), tuple(vel)

    return ref


def parameters_of(gains: Gains, settings: ControllerSettings, reference=None, start=(0.0, 0.0, 0.0),
                  lidar=None, path: dict | None = None) -> dict:
    """Flat ``dotted name -> value`` of everything in :data:`~smc_tune.runtime.params.PARAMETERS`.

    The one mapping between the file and the records: a gain or a controller
    setting under its own name, an avoidance setting under ``avoidance.``
    (``avoidance.release`` resolved: R_o without hysteresis), the reference's
    coefficients and start under ``reference.`` (:func:`settings_from_parameters`
    reads them back), and the LiDAR the rule was tuned with under ``lidar.`` (``lidar``: a mapping or record
    with ``offset_x`` and ``range_min``; default the Burger's LDS-01), which a deployment reads to place a scan
    from another frame (:func:`scan_frame`) and to floor its returns.
    """
    av = settings.avoidance
    ref = reference if reference is not None else [[0.0] * 5, [0.0] * 5]
    lid = lidar if isinstance(lidar, dict) else (dataclasses.asdict(lidar) if lidar is not None else {})
    special = {"avoidance.release": av.release_distance, "reference.x": [float(v) for v in ref[0]],
               "reference.y": [float(v) for v in ref[1]], "reference.start": [float(v) for v in start],
               "lidar.offset_x": float(lid.get("offset_x", LIDAR_OFFSET_X)),
               "lidar.range_min": float(lid.get("range_min", LDS01_RANGE_MIN))}
    pth = path or {}  # (a path reference's spline; without one, the file's "no path")
    special.update({"reference.path.knots": [float(v) for v in pth.get("knots", [0.0])],
                    "reference.path.coef_x": [float(v) for v in pth.get("coef_x", [0.0])],
                    "reference.path.coef_y": [float(v) for v in pth.get("coef_y", [0.0])],
                    "reference.path.speed": float(pth.get("speed", 0.0)),
                    "reference.path.u_limit": float(pth.get("u_limit", PATH_U_LIMIT)),
                    "reference.path.w_limit": float(pth.get("w_limit", PATH_W_LIMIT)),
                    "reference.path.closed": bool(pth.get("closed", False))})
    out = {}
    for name, typ, _ in PARAMETERS:
        group, _, field_name = name.rpartition(".")
        if name in special:
            v = special[name]
        elif group == "avoidance":
            v = getattr(av, field_name)
        else:
            v = getattr(gains if name in GAIN_NAMES else settings, name)
        out[name] = float(v) if typ is float else (bool(v) if typ is bool else v)
    return out


def gains_from_parameters(flat: dict) -> Gains:
    """The gains of a flat parameter dictionary (as :func:`parameters_of` writes it)."""
    return Gains(*(flat[n] for n in GAIN_NAMES))


def settings_from_parameters(flat: dict) -> ControllerSettings:
    """The controller settings of a flat parameter dictionary (as :func:`parameters_of` writes it; other groups,
    such as ``reference.`` or a node's ``safety.``, are not settings and are left out)."""
    av = AvoidanceSettings(**{n.partition(".")[2]: v for n, v in flat.items() if n.startswith("avoidance.")})
    fields = {f.name for f in dataclasses.fields(ControllerSettings)} - {"avoidance"}
    return ControllerSettings(**{n: v for n, v in flat.items() if n in fields}, avoidance=av)


def load_gains(path, with_settings: bool = False):
    """Read gains (and, with ``with_settings``, the controller settings) from an exported file.

    >>> import tempfile, os
    >>> from smc_tune.runtime.records import Gains, ControllerSettings
    >>> p = os.path.join(tempfile.mkdtemp(), "g.yaml")
    >>> _ = write_ros2(p, parameters_of(Gains(1, 0.5, 1e-6, 0.01), ControllerSettings()))
    >>> load_gains(p)
    Gains(lambda_p=1.0, lambda_i=0.5, lambda_d=1e-06, k=0.01)
    """
    flat = read_parameters(path)
    try:
        gains = gains_from_parameters(flat)
        return (gains, settings_from_parameters(flat)) if with_settings else gains
    except ValueError as exc:
        raise InputError(f"{path}: {exc}") from None


#: Parameters an older export may lack (:data:`OPTIONAL_NAMES`), and the value they then take.
OPTIONAL = {n: v for n, v in parameters_of(Gains(1.0, 0.5, 1e-6, 0.01), ControllerSettings()).items()
            if n in OPTIONAL_NAMES}
