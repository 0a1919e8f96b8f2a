"""JSON Schemas of the toolkit's files (study, scenario, profile, family), generated from their pydantic models.

``smc-tune schema study`` prints one; the shipped files are in this folder (``study.json``, ``scenario.json``,
``profile.json``, ``family.json``: a family file for ``smc-tune simulate --family``), and every shipped YAML file names its schema on its first line for an editor::

    # yaml-language-server: $schema=../smc_tune/schemas/study.json

The schema states the shapes and types; the checks that need the whole file (the root condition over the bounds,
disjoint seeds, a rate the plant can take) are ``smc-tune validate``'s.  ``python -m smc_tune.schemas`` writes
the files again (a test checks that they are current), and ``python -m smc_tune.schemas --doc`` prints the field
reference (``docs/study-file.md``) generated from them: every field's description is its docstring in the code.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

from pydantic.json_schema import GenerateJsonSchema

__all__ = ["KINDS", "json_schema", "schema_text", "SCHEMA_DIR", "reference", "reference_document"]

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


def _cell(text: str) -> str:
    return " ".join(str(text).split()).replace("|", "\\|")


def _type(p: dict, kind: str) -> str:
    """A property's type, as a reader says it (a record's name links to its table)."""
    if "$ref" in p:
        name = p["$ref"].rsplit("/", 1)[-1]
        return f"[{name}](#{kind}-{name.lower()})"
    if "const" in p:
        return f"`{json.dumps(p['const'])}`"
    if "enum" in p:
        return " or ".join(f"`{json.dumps(v)}`" for v in p["enum"])
    for key in ("anyOf", "oneOf"):
        if key in p:
            return " or ".join(_type(x, kind) for x in p[key])
    t = p.get("type")
    if t == "array":
        if "prefixItems" in p:
            return "[" + ", ".join(_type(x, kind) for x in p["prefixItems"]) + "]"
        return f"list of {_type(p.get('items', {}), kind)}"
    if t == "object":
        extra = p.get("additionalProperties")
        return f"mapping of name to {_type(extra, kind)}" if isinstance(extra, dict) else "mapping"
    return {"number": "number", "integer": "whole number", "string": "text", "boolean": "true or false",
            "null": "null"}.get(t, "any")


def _reached(schema: dict) -> list:
    """The records of a schema in the order a reader meets them: the top, then each as it is first named."""
    defs = schema.get("$defs", {})
    order, todo = [], [("(top)", schema)]
    while todo:
        name, d = todo.pop(0)
        if name in (n for n, _ in order):
            continue
        order.append((name, d))
        for ref in re.findall(r'"\$ref": "#/\$defs/([^"]+)"', json.dumps(d)):
            if ref in defs and ref not in (n for n, _ in order):
                todo.append((ref, defs[ref]))
    return order


def reference(kind: str) -> str:
    """A file kind's field reference in Markdown, from its JSON Schema: a table per record with each field's
    type, default and description (``python -m smc_tune.schemas --doc``)."""
    schema = json_schema(kind)
    out = [f"## The {kind} file", ""]
    for name, d in _reached(schema):
        if "properties" not in d:
            continue
        title, anchor = (f"{kind} file", f"{kind}-file") if name == "(top)" else (name, f"{kind}-{name.lower()}")
        out += [f'<a id="{anchor}"></a>', "", f"### {title}", ""]
        if d.get("description") and name != "(top)":
            out += [_cell(d["description"]), ""]
        out += ["| field | type | default | what it is |", "|---|---|---|---|"]
        required = set(d.get("required", ()))
        for p, v in d["properties"].items():
            if p in required:
                default = "required"
            elif "default" not in v:
                default = ""
            elif "$ref" in v and isinstance(v["default"], dict):
                default = "its fields' defaults"  # (the record's own table gives them)
            else:
                default = f"`{_cell(json.dumps(v['default']))}`"
            out.append(f"| `{p}` | {_type(v, kind)} | {default} | {_cell(v.get('description', ''))} |")
        out.append("")
    return "\n".join(out)


def reference_document() -> str:
    """``docs/study-file.md``: every file kind's reference, generated (a test holds the shipped one current)."""
    head = ["# The toolkit's files, field by field", "",
            "Generated from the JSON Schemas by `python -m smc_tune.schemas --doc > docs/study-file.md`; each "
            "description is the field's docstring in the code. The checks that need the whole file (the root "
            "condition over the bounds, disjoint seeds, a rate the plant can take) are `smc-tune validate`'s.",
            "", "Contents: " + ", ".join(f"[{k} file](#the-{k}-file)" for k in KINDS) + ".", ""]
    return "\n".join(head + [reference(k) for k in KINDS]).rstrip("\n") + "\n"
