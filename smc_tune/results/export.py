"""Export a study's tuned gains for deployment: the gated choice, written as a ROS 2 parameter file or JSON
(the file format is :mod:`smc_tune.runtime.params`)."""

from __future__ import annotations

import datetime as _dt
from pathlib import Path

from .._version import __version__
from ..errors import InputError
from ..runtime.law import with_rule
from ..runtime.params import parameters_of
from ..runtime.params import write_json, write_ros2
from ..runtime.records import Gains
from ..study.result import load_result

__all__ = ["export_result"]


def export_result(results_dir, *, optimizer: str | None = None, fmt: str = "ros2",
                  node: str = "/**", out=None, force: bool = False, pick: int | None = None) -> Path:
    """Export a study's tuned gains: the best result that passes validation, by default.

    A result that fails the study's gate (its validation set, or its training set
    when the study has none) is refused with an :class:`InputError` naming why,
    unless ``force``; the file then says so in its provenance.  ``pick = N``
    exports point N of the report's trade-off table (the study result's ``front``)
    instead, under the same gate.
    """
    results_dir = Path(results_dir)
    if fmt not in ("ros2", "json"):
        raise InputError(f"--format must be ros2 or json, got {fmt!r}")
    if pick is not None and optimizer is not None:
        raise InputError("give --pick or --optimizer, not both")
    result = load_result(results_dir)
    gate_set = result.gate_set
    if pick is not None:
        return _export_point(result, results_dir, pick, fmt, node, out, force)
    if optimizer is not None:
        row = result.row(optimizer)
    elif result.best:
        row = result.best_row
    else:
        if not force:
            why = "; ".join(f"{o.name}: {o.gate.reason}" for o in result.optimizers)
            raise InputError(f"{results_dir / 'summary.json'}: no result passes the {gate_set} set, so nothing is "
                             f"exported ({why}); --force exports the least bad one anyway")
        row = min(result.optimizers, key=lambda o: (o.gate.passed is False,
                                                    *[p.n_collided for p in o.scores(gate_set).values()]))
    passed = bool(row.gate and row.gate.passed)
    if not passed and not force:
        raise InputError(f"{row.name} fails the {gate_set} set ({row.gate.reason}): it is not exported; "
                         f"--force exports it anyway")
    def counts(set_name):
        return ", ".join(f"{lb} {p.collisions}" for lb, p in row.scores(set_name).items()) or "-"

    prov = {"result": row.name, "method": getattr(row, "method", ""), "seed": getattr(row, "seed", ""),
            "run": getattr(row, "run", ""), "train_contacts": counts("train"),
            "validation_contacts": counts("validation"), "test_contacts": counts("test"),
            "gate": (f"passes {gate_set}" if passed else f"FAILS {gate_set}, exported with --force: "
                     f"{row.gate.reason if row.gate else 'not gated'}"),
            "gated_set_ups": set_ups(result, gate_set)}
    return _write(result, results_dir, row.as_gains(), row.rule, prov, fmt, node, out)


def set_ups(result, set_name: str) -> str:
    """The set-ups (plant profiles) a set's parts run on, each with the parts it holds there: what a gate
    on that set vouches for, e.g. ``"burger: circle_boxes (seed 2), circle_cw_free; gazebo: circle_cw_free"``."""
    study = Path(str(result.config.profile)).stem
    on: dict = {}
    for p in result.parts(set_name):
        where = Path(p.profile).stem if p.profile else study
        on.setdefault(where, []).append(p.label.removesuffix(f" on {where}"))
    return "; ".join(f"{k}: {', '.join(v)}" for k, v in on.items()) or "-"


def _write(result, results_dir: Path, gains: Gains, rule: dict | None, provenance: dict, fmt: str, node: str,
           out) -> Path:
    """The parameter file of ``gains`` under ``rule`` (the study's settings and reference), with the study's
    provenance and ``provenance``'s lines."""
    settings = with_rule(result.config.controller_settings(), rule or {})
    ref = result.reference
    flat = parameters_of(gains, settings, ref.coefficients, ref.start, lidar=result.config.lidar,
                         path=ref.path)
    prov = {"study": result.study, "study_file_sha256": result.file_sha256, "toolkit_version": __version__,
            "date": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
            "plant_profile": Path(str(result.config.profile)).stem, **provenance,
            "stable_rates": "without wheel lag (Gazebo) the sampled loop is stable at control rates "
                            "{:.3g}-{:.3g} Hz".format(*gains.stable_rates()),
            "reference": "of the training scenario: " + ref.scenario}
    if out is None:
        out = results_dir / ("gains.yaml" if fmt == "ros2" else "gains.json")
    if fmt == "ros2":
        return write_ros2(out, flat, node=node, provenance=prov)
    return write_json(out, flat, provenance=prov)


def _export_point(result, results_dir: Path, pick: int, fmt: str, node: str, out, force: bool) -> Path:
    """Export point ``pick`` of the trade-off (``result.front``), gated on the study's gate set."""
    if isinstance(pick, bool) or not 0 <= pick < len(result.front):
        raise InputError(f"--pick {pick}: the trade-off table of {results_dir} has points 0-{len(result.front) - 1}"
                         if result.front else f"--pick: {results_dir / 'summary.json'} has no trade-off table "
                         f"(a study with no validated candidate)")
    p = result.front[pick]
    gate_set = result.gate_set
    if not p.passed and not force:
        raise InputError(f"point {pick} ({p.name}) fails the {gate_set} set ({p.contacts} contacts or another "
                         f"constraint): it is not exported; --force exports it anyway")
    prov = {"result": f"trade-off point {pick}: {p.name}" + (" (on the front)" if p.on_front else ""),
            f"{gate_set}_contacts": p.contacts, "test_contacts": "not scored (check it: smc-tune check)",
            "gate": (f"passes {gate_set}" if p.passed else f"FAILS {gate_set}, exported with --force"),
            "gated_set_ups": set_ups(result, gate_set)}
    return _write(result, results_dir, Gains(**p.gains), p.rule, prov, fmt, node, out)
