"""The runtime a node on the robot imports (smc_tune.runtime): numpy and PyYAML only, Python 3.10."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
BLOCKED = ("casadi", "cvxpy", "scipy", "matplotlib", "pydantic", "rosbags", "cma", "joblib", "tqdm", "dask")

#: Imports the runtime and drives a SafeController for a few control periods, with the tuning stack blocked.
SCRIPT = r"""
import importlib.abc, sys
BLOCKED = {blocked!r}

class Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCKED:
            raise ImportError(f"{{name}} is blocked: the runtime must not need it")
        return None

sys.meta_path.insert(0, Block())
from smc_tune.runtime import MODULES, SafeController, SafetyConfig, SMCController, read_parameters, reference_of
from smc_tune.runtime import gains_from_parameters, settings_from_parameters
p = read_parameters({gains!r})
ctrl = SMCController(gains_from_parameters(p), settings_from_parameters(p), reference=reference_of(p))
safe = SafeController(ctrl, start=p["reference.start"], safety=SafetyConfig())
out = []
for k in range(5):
    t = 0.1 * k
    safe.on_odom(t, (0.0, 0.0, 0.0))
    safe.on_scan(t, [3.0] * 360)
    out.append(safe.command(t))
assert all(r is None for _, _, r in out), out
loaded = sorted(m for m in sys.modules if m.startswith("smc_tune"))
assert set(loaded) <= set(MODULES), loaded
print("ok", sys.version_info[:2], out[-1][:2])
"""


def _run(python, env=None):
    code = SCRIPT.format(blocked=BLOCKED, gains=str(ROOT / "results" / "paper_circle" / "gains.yaml"))
    return subprocess.run([python, "-c", code], capture_output=True, text=True, cwd=ROOT,
                          env={**os.environ, "PYTHONPATH": str(ROOT), **(env or {})})


def test_the_runtime_runs_with_the_tuning_stack_blocked():
    proc = _run(sys.executable)
    assert proc.returncode == 0 and proc.stdout.startswith("ok"), proc.stderr[-2000:]


def test_the_runtime_sources_need_python_3_10_at_most():
    """vermin reads the sources (syntax and standard-library use) for the oldest Python that runs them."""
    from smc_tune.runtime import MODULES

    files = []
    for m in MODULES:
        p = ROOT.joinpath(*m.split("."))
        files.append(str(p / "__init__.py") if p.is_dir() else str(p.with_suffix(".py")))
    vermin = shutil.which("vermin", path=str(Path(sys.executable).parent)) or shutil.which("vermin")
    assert vermin, "vermin is in the test extra: pip install '.[test]'"
    proc = subprocess.run([vermin, "--no-tips", "--violations", "-t=3.10-", *files], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    proc = subprocess.run([vermin, "--no-tips", *files], capture_output=True, text=True)
    line = next(ln for ln in proc.stdout.splitlines() if ln.startswith("Minimum required versions"))
    major, minor = (int(v) for v in line.split(":")[1].strip().split("."))
    assert (major, minor) <= (3, 10), line


def _python310():
    """A Python 3.10 that has numpy and PyYAML ($SMC_TUNE_PY310, or one on this machine), else None."""
    for cand in (os.environ.get("SMC_TUNE_PY310"), shutil.which("python3.10"),
                 os.path.expanduser("~/.pyenv/versions/3.10.13/bin/python")):
        if cand and os.path.exists(cand):
            proc = subprocess.run([cand, "-c", "import numpy, yaml"], capture_output=True)
            if proc.returncode == 0:
                return cand
    return None


@pytest.mark.skipif(_python310() is None, reason="no Python 3.10 with numpy and PyYAML on this machine")
def test_the_runtime_runs_on_python_3_10_with_numpy_and_pyyaml_alone():
    proc = _run(_python310())
    assert proc.returncode == 0 and "(3, 10)" in proc.stdout, proc.stderr[-2000:]
