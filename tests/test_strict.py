"""A boolean where a number belongs is refused everywhere (smc_tune.model.strict): in every numeric field of
every model, found by walking their annotations, and through the command line in the fields a hostile user
tried."""

import copy
import dataclasses
import typing

import pytest
import yaml

from smc_tune.model.strict import bool_where_number

NUMBERS = (int, float)


def _models():
    from smc_tune.runtime.records import AvoidanceSettings, ControllerSettings
    from smc_tune.model.family import FamilySpec, ObstacleGenerator, StartSpread
    from smc_tune.model.lidar import LidarConfig
    from smc_tune.model.plant import PlantConfig, Profile
    from smc_tune.model.robot import RobotConfig
    from smc_tune.model.scenario import Scenario
    from smc_tune.study import schema
    from smc_tune.tuning.optimize import CMAOptions, NelderMeadOptions

    out = [AvoidanceSettings, ControllerSettings, FamilySpec, ObstacleGenerator, StartSpread, LidarConfig,
           PlantConfig, Profile, RobotConfig, Scenario, CMAOptions, NelderMeadOptions]
    out += [v for v in vars(schema).values() if isinstance(v, type) and issubclass(v, schema._Strict)
            and v is not schema._Strict]
    return out


def _numeric_fields(model):
    hints = typing.get_type_hints(model)
    names = [f.name for f in dataclasses.fields(model)] if dataclasses.is_dataclass(model) else list(model.model_fields)
    for name in names:
        ann = hints[name]
        if typing.get_origin(ann) is tuple:
            args = typing.get_args(ann)
            if args and args[0] in NUMBERS:
                yield name, [True] + [0.0] * (len(args) - 1 if args[-1] is not Ellipsis else 1)
            continue
        args = [a for a in (typing.get_args(ann) or (ann,)) if a is not type(None)]
        if bool not in args and any(a in NUMBERS for a in args):
            yield name, True


@pytest.mark.parametrize("model", _models(), ids=lambda m: m.__name__)
def test_every_numeric_field_of_every_model_refuses_a_boolean(model):
    fields = list(_numeric_fields(model))
    for name, bad in fields:
        assert bool_where_number(model, {name: bad}) is not None, f"{model.__name__}.{name}"
        assert bool_where_number(model, {name: 0.5 if bad is True else [0.5] * len(bad)}) is None
    if model.__name__ in ("PlantConfig", "ControllerSettings", "RobotConfig", "LidarConfig", "ObstacleGenerator"):
        assert fields  # (the walk finds them)


BASE = {"name": "b", "seed": 0, "config": {"profile": "ideal", "controller": {"avoidance": {"r_o": 0.2}}},
        "families": {"f": {"base": "paper_circle",
                           "obstacles": {"count": [2, 3], "kind": "box", "size": [0.08, 0.12], "window": [0.15, 0.9],
                                         "lateral": [-0.04, 0.04]},
                           "start": {"x": [-0.03, 0.03]}, "plant": {"cmd_latency": [0.02, 0.05]}}},
        "sets": {"train": [{"family": "f", "n": 2, "seed": 1}], "test": [{"family": "f", "n": 2, "seed": 3}]},
        "objective": {"epsilon": 0.0, "max_avoid_per_obstacle": 15},
        "search": {"bounds": {"lambda_p": [0.05, 20.0], "lambda_i": [0.005, 10.0], "lambda_d": [1e-7, 1.0],
                              "k": [1e-4, 0.5]}, "rule": {"r_o": [0.12, 0.5]}},
        "optimizers": [{"method": "cma-es", "budget": 10, "tune_rule": True, "options": {"sigma0": 0.3}}]}


def _set(path, value):
    def f(d):
        node = d
        for k in path[:-1]:
            node = node.setdefault(k, {}) if isinstance(k, str) else node[k]
        node[path[-1]] = value
    return f


@pytest.mark.parametrize("path,value,needle", [
    (("families", "f", "obstacles", "count"), [True, 3], "count[0] must be a number, got true"),
    (("families", "f", "obstacles", "lateral"), [False, 0.04], "lateral[0] must be a number, got false"),
    (("families", "f", "start", "x"), [False, 0.03], "x[0] must be a number"),
    (("families", "f", "plant", "cmd_latency"), [False, 0.05], "cmd_latency[0] must be a number"),
    (("config", "plant"), {"cmd_latency": True}, "cmd_latency must be a number, got true"),
    (("config", "controller", "a"), True, "controller.a must be a number"),
    (("config", "controller", "avoidance", "r_o"), True, "avoidance.r_o must be a number"),
    (("config", "robot"), {"wheel_radius": True}, "robot.wheel_radius must be a number"),
    (("config", "lidar"), {"range_max": True}, "lidar.range_max must be a number"),
    (("objective", "epsilon"), False, "epsilon must be a number, got false"),
    (("objective", "max_avoid_per_obstacle"), True, "max_avoid_per_obstacle must be a number"),
    (("search", "bounds", "lambda_p"), [True, 20.0], "lambda_p[0] must be a number"),
    (("optimizers", 0, "options", "sigma0"), True, "sigma0: Value error, must be a number"),
    (("start",), [True, 0.5, 0.01, 0.01], "[0] must be a number"),
])
def test_a_study_with_a_boolean_for_a_number_is_refused_by_name(tmp_path, capsys, path, value, needle):
    from smc_tune.cli import main

    d = copy.deepcopy(BASE)
    _set(path, value)(d)
    p = tmp_path / "s.yaml"
    p.write_text(yaml.safe_dump(d))
    assert main(["validate", str(p)]) == 2
    err = capsys.readouterr().err
    assert needle in err and "Traceback" not in err
    ok = tmp_path / "ok.yaml"
    ok.write_text(yaml.safe_dump(BASE))
    assert main(["validate", str(ok)]) == 0


def test_scenario_and_profile_files_refuse_a_boolean_for_a_number(tmp_path, capsys):
    from pathlib import Path

    from smc_tune.cli import main

    sc = tmp_path / "sc.yaml"
    sc.write_text("name: x\nduration: true\nstart: {x: 0.0, y: 0.0, psi: 0.0}\n"
                  "reference: {kind: point, target: [1.0, 0.0]}\n")
    assert main(["simulate", "--scenario", str(sc)]) == 2
    assert "duration must be a number, got true" in capsys.readouterr().err
    text = (Path(__file__).parent.parent / "smc_tune" / "model" / "profiles" / "burger.yaml").read_text()
    pr = tmp_path / "pr.yaml"
    pr.write_text(text.replace("\n  cmd_latency: 0.03\n", "\n  cmd_latency: true\n"))
    assert "cmd_latency: true" in pr.read_text()
    assert main(["simulate", "--profile", str(pr)]) == 2
    assert "cmd_latency must be a number, got true" in capsys.readouterr().err
