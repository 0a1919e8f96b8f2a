"""The examples in the docstrings run (numpydoc examples as doctests)."""

import doctest
import importlib

import pytest

MODULES = ["smc_tune.model.controller", "smc_tune.model.scenario", "smc_tune.sim", "smc_tune.model.family", "smc_tune.tuning.objective",
           "smc_tune.tuning.gradient"]


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name):
    mod = importlib.import_module(name)
    res = doctest.testmod(mod, optionflags=doctest.NORMALIZE_WHITESPACE)
    assert res.attempted > 0
    assert res.failed == 0
