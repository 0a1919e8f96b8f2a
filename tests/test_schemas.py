"""The JSON Schemas of the toolkit's files: current, honoured by every shipped file, named on its first line."""

import json
import re
from pathlib import Path

import jsonschema
import pytest
import yaml

from smc_tune.cli import main
from smc_tune.schemas import KINDS, SCHEMA_DIR, json_schema, schema_text

ROOT = Path(__file__).parent.parent
SHIPPED = {"study": sorted((ROOT / "studies").glob("*.yaml")),
           "scenario": sorted((ROOT / "smc_tune/model/scenarios").glob("*.yaml"))
           + sorted((ROOT / "studies/scenarios").glob("*.yaml")),
           "profile": sorted((ROOT / "smc_tune/model/profiles").glob("*.yaml"))}
FILES = [pytest.param(k, f, id=f"{k}:{f.stem}") for k, fs in SHIPPED.items() for f in fs]


@pytest.mark.parametrize("kind", KINDS)
def test_the_shipped_schema_is_the_models_own_and_the_command_prints_it(kind, capsys):
    assert (SCHEMA_DIR / f"{kind}.json").read_text() == schema_text(kind), "run python -m smc_tune.schemas"
    assert main(["schema", kind]) == 0
    assert json.loads(capsys.readouterr().out) == json_schema(kind)
    jsonschema.Draft202012Validator.check_schema(json_schema(kind))


@pytest.mark.parametrize("kind,path", FILES)
def test_every_shipped_file_is_valid_under_its_schema_and_names_it(kind, path):
    first = path.read_text().splitlines()[0]
    m = re.fullmatch(r"# yaml-language-server: \$schema=(\S+)", first)
    assert m, f"{path}: the first line names no schema"
    assert (path.parent / m.group(1)).resolve() == (SCHEMA_DIR / f"{kind}.json").resolve()
    data = yaml.safe_load(path.read_text())
    jsonschema.Draft202012Validator(json_schema(kind)).validate(data)
    # Not vacuous: an unknown key and a string for a number are schema errors too.
    bad = {**data, "colour": "red"}
    assert list(jsonschema.Draft202012Validator(json_schema(kind)).iter_errors(bad))
    num = next(k for k, v in data.items() if isinstance(v, (int, float)) and not isinstance(v, bool)) \
        if any(isinstance(v, (int, float)) and not isinstance(v, bool) for v in data.values()) else None
    if num is not None:
        assert list(jsonschema.Draft202012Validator(json_schema(kind)).iter_errors({**data, num: "fast"}))
