"""JSON Schemas of the toolkit's files (study, scenario, profile, family), generated from their pydantic models.

``smc-tune schema study`` prints one; the shipped files are in this folder (``study.json``, ``scenario.json``,
``profile.json``, ``family.json``: a family file for ``smc-tune simulate --family``), and every shipped YAML file names its schema on its first line for an editor::

    # yaml-language-server: $schema=../smc_tune/schemas/study.json

The schema states the shapes and types; the checks that need the whole file (the root condition over the bounds,
disjoint seeds, a rate the plant can take) are ``smc-tune validate``'s.  ``python -m smc_tune.schemas`` writes
the files again (a test checks that they are current).
"""

from __future__ import annotations

import json
from pathlib import Path

from pydantic.json_schema import GenerateJsonSchema

__all__ = ["KINDS", "json_schema", "schema_text", "SCHEMA_DIR"]

SCHEMA_DIR = Path(__file__).parent
KINDS = ("study", "scenario", "profile", "family")


def _model(kind: str):
    if kind == "study":
        from ..study.schema import StudySpec

        return StudySpec
    if kind == "scenario":
        from ..model.scenario import Scenario

        return Scenario
    if kind == "profile":
        from ..model.plant import Profile

        return Profile
    if kind == "family":
        from ..model.family import FamilySpec

        return FamilySpec
    raise ValueError(f"unknown file kind {kind!r}; known: {', '.join(KINDS)}")


class _Generate(GenerateJsonSchema):
    """pydantic's generator, with every dataclass closed to unknown keys.

    The settings dataclasses (``AvoidanceSettings``, ``RobotConfig``, ...) refuse an unknown key when validated
    (``__init__`` has no such argument), but only pydantic 2.14 and later write that into the schema; this states
    it on every version, so the shipped files do not depend on the installed pydantic.
    """

    def dataclass_schema(self, schema):
        out = super().dataclass_schema(schema)
        if out.get("type") == "object":
            out.setdefault("additionalProperties", False)
        return out


def json_schema(kind: str) -> dict:
    """The JSON Schema (draft 2020-12) of a file kind."""
    schema = _model(kind).model_json_schema(schema_generator=_Generate)
    if kind == "study":
        # ``scenarios: {train: [...], ...}`` is the short form of ``sets`` (fixed scenarios only): either one.
        props = schema["properties"]
        props["scenarios"] = {
            "title": "Scenarios", "type": "object", "additionalProperties": False,
            "description": "short for sets of fixed scenarios: set name -> list of scenario names or paths",
            "properties": {s: {"type": "array", "items": {"type": "string"}}
                           for s in ("train", "validation", "test")}}
        required = [r for r in schema.get("required", []) if r != "sets"]
        schema["required"] = required
        schema["oneOf"] = [{"required": ["sets"]}, {"required": ["scenarios"]}]
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", **schema}


def schema_text(kind: str) -> str:
    """The schema as the shipped file holds it."""
    return json.dumps(json_schema(kind), indent=1, sort_keys=True) + "\n"


def write_all() -> None:
    """Write the shipped schema files again (``python -m smc_tune.schemas``)."""
    for k in KINDS:
        (SCHEMA_DIR / f"{k}.json").write_text(schema_text(k))
        print(f"wrote {SCHEMA_DIR / f'{k}.json'}")
