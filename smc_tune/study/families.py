"""The study's sets as cases: each part a family drawn from its seed, or fixed scenarios."""

from __future__ import annotations

from ..family import draw_cases, fixed_cases
from .schema import SET_NAMES, FamilyPart

__all__ = ["draw_sets"]


def draw_sets(study) -> dict:
    """``set name -> [(part label, [Case, ...]), ...]`` for train, validation and test."""
    spec = study.spec
    plant = spec.plant()
    out = {}
    for name in SET_NAMES:
        parts = []
        for part in getattr(spec.sets, name):
            if isinstance(part, FamilyPart):
                cases = draw_cases(spec.families[part.family], part.n, part.seed, plant, name=part.family)
            else:
                cases = fixed_cases(part.scenarios, plant)
            parts.append((part.label, cases))
        out[name] = parts
    return out
