"""Numbers are numbers: a boolean where a number belongs is refused, wherever it sits in an input file.

YAML reads ``true`` as a boolean, and Python's ``bool`` is an ``int``, so without a check ``count: [true, 3]``
becomes (1, 3) and ``cmd_latency: true`` a latency of one second.  :func:`bool_where_number` walks a value
against its type (numbers, tuples, lists, mappings, unions, dataclasses, models) and names the first boolean
in a numeric place; :func:`refuse_bools` is the ``field_validator("*", mode="before")`` every input model uses.

:data:`STRICT` is the one configuration of every input file's model, and :class:`StrictModel` the base that
carries it with that check: unknown keys refused, no NaN or infinity, and each field's attribute docstring
its description, in ``help()``, an editor's hover and the shipped JSON Schemas alike.
"""

from __future__ import annotations

import dataclasses
import functools
import types
import typing
from typing import Any, Literal, Union, get_args, get_origin, get_type_hints

from pydantic import BaseModel, ConfigDict, field_validator

__all__ = ["bool_where_number", "bool_message", "refuse_bools", "STRICT", "StrictModel"]

#: The configuration of every input file's model: an unknown key is an error, NaN and infinity are refused,
#: and a field's attribute docstring is its description (help, hover, JSON Schema).
STRICT = ConfigDict(extra="forbid", allow_inf_nan=False, use_attribute_docstrings=True)

_NUMBERS = (int, float)


def _numeric(ann) -> bool:
    return ann in _NUMBERS


def _union_args(ann):
    origin = get_origin(ann)
    if origin is Union or (hasattr(types, "UnionType") and origin is types.UnionType):
        return [a for a in get_args(ann) if a is not type(None)]
    return None


@functools.lru_cache(maxsize=None)
def _hints(cls) -> dict | None:
    """A dataclass's or model's resolved field types, once per class (resolving them costs a compile per field,
    and a drawn family walks the same few classes thousands of times); None if they cannot be resolved."""
    try:
        return get_type_hints(cls)
    except Exception:  # noqa: BLE001 (a type whose hints cannot be resolved is not checked)
        return None


def bool_where_number(ann, value) -> str | None:
    """Where in ``value`` a boolean stands for a number of type ``ann``: ``""`` (the value itself), a path such
    as ``"[0]"`` or ``".cmd_latency"``, or None if there is none."""
    if ann is Any or ann is None:
        return None
    if get_origin(ann) is typing.Annotated:
        return bool_where_number(get_args(ann)[0], value)
    union = _union_args(ann)
    if union is not None:
        if isinstance(value, bool):
            return "" if any(_numeric(a) for a in union) and bool not in union else None
        for a in union:
            found = bool_where_number(a, value)
            if found is not None:
                return found
        return None
    if isinstance(value, bool):
        return "" if _numeric(ann) else None
    origin, args = get_origin(ann), get_args(ann)
    if origin is Literal:
        return None
    if origin in (tuple, list, set, frozenset) and isinstance(value, (list, tuple)):
        for i, item in enumerate(value):
            if origin is tuple and args and not (len(args) == 2 and args[1] is Ellipsis):
                if i >= len(args):
                    break
                sub = args[i]
            else:
                sub = args[0] if args else Any
            found = bool_where_number(sub, item)
            if found is not None:
                return f"[{i}]{found}"
        return None
    if origin is dict and isinstance(value, dict) and len(args) == 2:
        for k, item in value.items():
            found = bool_where_number(args[1], item)
            if found is not None:
                return f".{k}{found}"
        return None
    if isinstance(ann, type) and isinstance(value, dict) and (dataclasses.is_dataclass(ann)
                                                              or hasattr(ann, "model_fields")):
        hints = _hints(ann)
        if hints is None:
            return None
        for k, item in value.items():
            if k in hints:
                found = bool_where_number(hints[k], item)
                if found is not None:
                    return f".{k}{found}"
    return None


def bool_message(where: str, value, name: str = "") -> str:
    """The message for a boolean at ``where`` (a path from :func:`bool_where_number`) in ``value``."""
    bad = value
    for step in _steps(where):
        bad = bad[step]
    path = (name + where) if name else where.lstrip(".")
    return f"{path + ' ' if path else ''}must be a number, got {str(bad).lower()}"


def refuse_bools(cls, v, info):
    """``field_validator("*", mode="before")``: ``seed: true`` is not the number 1, nor ``count: [true, 3]`` the
    range (1, 3)."""
    field = cls.model_fields.get(info.field_name)
    if field is not None:
        where = bool_where_number(field.annotation, v)
        if where is not None:
            raise ValueError(bool_message(where, v))
    return v


def _steps(path: str):
    """``"[0].x[1]"`` -> ``[0, "x", 1]``."""
    out, i = [], 0
    while i < len(path):
        if path[i] == "[":
            j = path.index("]", i)
            out.append(int(path[i + 1:j]))
            i = j + 1
        elif path[i] == ".":
            j = i + 1
            while j < len(path) and path[j] not in ".[":
                j += 1
            out.append(path[i + 1:j])
            i = j
        else:
            i += 1
    return out


class StrictModel(BaseModel):
    """The base of the input files' models: :data:`STRICT`, and a boolean where a number belongs refused at
    its field (:func:`refuse_bools`)."""

    model_config = STRICT

    @field_validator("*", mode="before")
    @classmethod
    def _no_bool_for_numbers(cls, v, info):
        """``seed: true`` is not the number 1, nor ``count: [true, 3]`` a range."""
        return refuse_bools(cls, v, info)
