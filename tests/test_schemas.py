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
           "profile": sorted((ROOT / "smc_tune/model/profiles").glob("*.yaml")),
           "family": sorted((ROOT / "studies/families").glob("*.yaml"))}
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


@pytest.mark.parametrize("kind", KINDS)
def test_every_settings_object_is_closed_to_unknown_keys_as_validation_is(kind):
    """pydantic 2.13 wrote no ``additionalProperties: false`` for the settings dataclasses, 2.14 does: the shipped
    file must say what validation does (an unknown key is refused) on either, so every object of the schema
    with named properties is closed, and validation agrees for each of them."""
    schema = json_schema(kind)
    objects = {name: d for name, d in schema.get("$defs", {}).items() if "properties" in d}
    objects["(top)"] = schema
    assert objects
    for name, d in objects.items():
        assert d.get("additionalProperties") is False, f"{kind}: {name} is open to unknown keys"
    # The editor's verdict is the loader's: an unknown key inside a settings dataclass (the avoidance rule,
    # the robot) is refused by both.
    if kind == "study":
        from smc_tune.study import schema as study_schema

        data = yaml.safe_load((ROOT / "studies/paper_circle.yaml").read_text())
        data["config"]["controller"]["avoidance"]["colour"] = "red"
        assert list(jsonschema.Draft202012Validator(schema).iter_errors(data))
        with pytest.raises(Exception, match="colour"):
            study_schema.StudySpec.model_validate(data)


@pytest.mark.parametrize("kind", KINDS)
def test_every_property_of_every_schema_is_described(kind):
    """Each field's attribute docstring reaches its schema (an editor's hover, the generated reference): no
    property of any object is left without a description."""
    schema = json_schema(kind)
    objects = {"(top)": schema, **schema.get("$defs", {})}
    bare = [f"{name}.{p}" for name, d in objects.items() for p, v in d.get("properties", {}).items()
            if not (v.get("description") or "").strip()]
    assert not bare, f"no description: {bare}"
    assert sum(len(d.get("properties", {})) for d in objects.values()) > 10


def test_the_field_reference_is_generated_from_the_schemas_and_current():
    """docs/study-file.md is ``python -m smc_tune.schemas --doc``'s output: every field of every kind, with its
    description (its docstring in the code) and default."""
    from smc_tune.schemas import reference_document

    doc = (Path(__file__).parent.parent / "docs" / "study-file.md").read_text()
    assert doc == reference_document(), "run: python -m smc_tune.schemas --doc > docs/study-file.md"
    assert "| `root_margin` | number | `0.05` | delta in 4 ld li <= (1 - delta) lp^2 |" in doc
    for kind in KINDS:
        for name in json_schema(kind)["properties"]:
            assert f"| `{name}` |" in doc
