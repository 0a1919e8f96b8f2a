"""The examples in the docstrings run (numpydoc examples as doctests)."""

import doctest
import importlib

import pytest

MODULES = ["smc_tune.controller", "smc_tune.scenario", "smc_tune.sim", "smc_tune.family", "smc_tune.objective",
           "smc_tune.gradient"]


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name):
    mod = importlib.import_module(name)
    res = doctest.testmod(mod, optionflags=doctest.NORMALIZE_WHITESPACE)
    assert res.attempted > 0
    assert res.failed == 0
