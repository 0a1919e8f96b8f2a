import ast
import json
from pathlib import Path

import pytest
import yaml

from smc_tune import SMCController, load_gains
from smc_tune.errors import InputError
from smc_tune.runtime.params import parameters_of
from smc_tune.runtime.params import PARAMETERS, read_parameters, write_json, write_ros2
from smc_tune.runtime.records import AvoidanceSettings, ControllerSettings, Gains

ROOT = Path(__file__).parent.parent
G = Gains(2.0, 1.0, 0.001, 0.02)
CS = ControllerSettings(sig="sat", phi=0.03, avoidance=AvoidanceSettings(r_o=0.3, release=0.4, turn="away"))
REF = [[0.5, 0.0, 0.5, 0.1, 0.0], [0.5, 0.0, 0.5, 0.1, -1.5707963267948966]]


def test_ros2_file_round_trip_and_doubles_have_a_decimal_point(tmp_path):
    p = write_ros2(tmp_path / "g.yaml", parameters_of(G, CS, REF), node="tb3_smc", provenance={"study": "x"})
    text = p.read_text()
    assert text.startswith("# smc_tune")
    data = yaml.safe_load(text)
    params = data["tb3_smc"]["ros__parameters"]
    assert params["lambda_p"] == 2.0 and isinstance(params["lambda_p"], float)
    assert "lambda_p: 2.0" in text and "lambda_i: 1.0" in text and "control_rate: 10.0" in text
    assert isinstance(params["avoidance"]["r_o"], float)
    # Every double is a YAML float (ROS 2 rejects a double written as an integer).
    for name, typ, _ in PARAMETERS:
        node = params
        for part in name.split("."):
            node = node[part]
        if typ is float:
            assert isinstance(node, float), name
    g, s = load_gains(p, with_settings=True)
    assert g == G and s == ControllerSettings(sig="sat", phi=0.03, avoidance=AvoidanceSettings(
        r_o=0.3, release=0.4, turn="away"))


def test_json_round_trip(tmp_path):
    p = write_json(tmp_path / "g.json", parameters_of(G, CS, REF), provenance={"seed": 3})
    assert json.loads(p.read_text())["provenance"]["seed"] == 3
    assert load_gains(p) == G


def test_the_parameter_list_matches_the_exported_file_exactly(tmp_path):
    p = write_ros2(tmp_path / "g.yaml", parameters_of(G, CS, REF))
    flat = read_parameters(p)
    assert list(flat) == [n for n, _, _ in PARAMETERS]
    for name, typ, _ in PARAMETERS:
        assert isinstance(flat[name], typ), name


def test_the_node_declares_the_exported_parameters_and_imports_the_runtime_only():
    src = (ROOT / "ros" / "smc_tune_ros" / "smc_tune_ros" / "node.py").read_text()
    tree = ast.parse(src)
    imports = [n for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module.startswith("smc_tune")]
    # It imports the runtime only (numpy and PyYAML: tests/test_runtime.py), and the exporter's list from it.
    assert {n.module for n in imports} == {"smc_tune.runtime"}
    assert any(a.name == "PARAMETERS" for n in imports for a in n.names)
    calls = [n for n in ast.walk(tree)
             if isinstance(n, ast.Call) and getattr(n.func, "attr", "") == "declare_parameter"]
    assert len(calls) == 3  # inside the loops over PARAMETERS, its safety parameters and its own
    loops = {getattr(n.iter, "id", "") for n in ast.walk(tree) if isinstance(n, ast.For)}
    assert {"PARAMETERS", "SAFETY", "NODE_PARAMS"} <= loops
    # Its decisions are the tested SafeController's; scans come with the sensor-data QoS of the LDS-01 driver.
    assert "SafeController(" in src and "qos_profile_sensor_data)" in src
    # Every parameter the node reads is one the exporter writes.
    used = {n.slice.value for n in ast.walk(tree) if isinstance(n, ast.Subscript)
            and getattr(n.value, "id", "") == "p" and isinstance(n.slice, ast.Constant)}
    assert used <= {name for name, _, _ in PARAMETERS}


def test_controller_from_file_behaves_like_the_original(tmp_path):
    p = write_ros2(tmp_path / "g.yaml", parameters_of(G, CS, REF))
    a = SMCController.from_file(p)
    from smc_tune.model.scenario import load_scenario

    b = SMCController(G, CS, reference=load_scenario("paper_circle").reference_fn())
    for k in range(20):
        pose = (0.01 * k, 0.002 * k, 0.05 * k)
        assert a.step(0.1 * k, pose) == pytest.approx(b.step(0.1 * k, pose), abs=1e-12)


def test_bad_files_are_clear(tmp_path):
    p = tmp_path / "g.yaml"
    p.write_text("node:\n  ros__parameters:\n    lambda_p: 1\n")
    with pytest.raises(InputError, match="lambda_p must be a double written with a decimal point"):
        load_gains(p)
    with pytest.raises(InputError, match="file not found"):
        load_gains(tmp_path / "none.yaml")


def test_the_gains_file_names_the_set_ups_its_gate_held_on():
    """``gated_set_ups``: each profile of the gate set's parts (the study's for a part without one) with the
    parts it holds there."""
    from smc_tune.results.export import set_ups
    from smc_tune.study.result import PartInfo

    class R:
        class config:
            profile = "burger"

        @staticmethod
        def parts(name):
            return [PartInfo(label="boxes (seed 2)", n=4, cases=[], family="boxes", seed=2),
                    PartInfo(label="cw", n=8, cases=[], scenarios=["cw"], draws=8),
                    PartInfo(label="cw on gazebo", n=1, cases=[], scenarios=["cw"], profile="gazebo"),
                    PartInfo(label="cw on burger_remote", n=4, cases=[], scenarios=["cw"],
                             profile="/x/burger_remote.yaml")]

    assert set_ups(R, "validation") == "burger: boxes (seed 2), cw; gazebo: cw; burger_remote: cw"


def test_cli_export_from_a_study(tmp_path):
    import subprocess
    import sys

    from smc_tune.workflow import run_study

    study = {"name": "ex", "scenarios": {"train": ["point_regulation"]},
             "optimizers": [{"method": "cma-es", "budget": 24, "options": {"popsize": 6}}],
             "analysis": {"report": False, "bound": False, "sensitivity": False}}
    sp = tmp_path / "s.yaml"
    sp.write_text(yaml.safe_dump(study))
    out = tmp_path / "res"
    s = run_study(sp, quiet=True, out=out)
    assert (out / "gains.yaml").exists() and (out / "gains.json").exists()
    proc = subprocess.run([sys.executable, "-m", "smc_tune.cli", "export", str(out), "--format", "json",
                           "--node", "x", "--out", str(tmp_path / "g.json")], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    prov = json.loads((tmp_path / "g.json").read_text())["provenance"]
    assert prov["study"] == "ex" and prov["study_file_sha256"] == s.file_sha256
    assert prov["result"] == "cma-es" and prov["seed"] == 0
    assert prov["gate"] == "passes train" and prov["train_contacts"] == "point_regulation 0/1"
    assert prov["gated_set_ups"] == "burger: point_regulation"
    g = load_gains(tmp_path / "g.json")
    lo, hi = (float(v) for v in prov["stable_rates"].split("rates ")[1].split(" Hz")[0].split("-"))
    for f in (lo, hi):  # the rates where the sampled loop's margin is zero, to the 3 digits written
        assert g.discrete_margin(1 / f) == pytest.approx(0, abs=0.01)
    assert g.lambda_p == pytest.approx(s.optimizers[0].gains["lambda_p"])
