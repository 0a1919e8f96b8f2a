"""The examples in the docstrings run (numpydoc examples as doctests), and every public name has a docstring."""

import doctest
import importlib
import inspect
import pkgutil

import pytest

import smc_tune

def _with_examples() -> list:
    """Every module of the package whose docstrings hold an example (found, not listed)."""
    out = []
    for m in pkgutil.walk_packages(smc_tune.__path__, "smc_tune."):
        mod = importlib.import_module(m.name)
        if any(t.examples for t in doctest.DocTestFinder().find(mod)):
            out.append(m.name)
    return out


MODULES = _with_examples()


def test_the_examples_are_found_in_the_modules_that_have_them():
    assert {"smc_tune.runtime.controller", "smc_tune.sim", "smc_tune.study.result"} <= set(MODULES)


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name):
    mod = importlib.import_module(name)
    res = doctest.testmod(mod, optionflags=doctest.NORMALIZE_WHITESPACE)
    assert res.attempted > 0
    assert res.failed == 0


def _public(mod):
    """The functions and classes a module exports, and the public methods and properties of its classes."""
    for n in getattr(mod, "__all__", []):
        o = getattr(mod, n, None)
        if inspect.isfunction(o) or inspect.isclass(o):
            yield f"{mod.__name__}.{n}", o
        if inspect.isclass(o) and o.__module__ == mod.__name__:
            for an, a in vars(o).items():
                if not an.startswith("_") and (inspect.isfunction(a) or isinstance(a, property)):
                    yield f"{mod.__name__}.{n}.{an}", a.fget if isinstance(a, property) else a


def test_every_public_module_function_and_class_has_a_docstring():
    names = [m.name for m in pkgutil.walk_packages(smc_tune.__path__, "smc_tune.")]
    assert "smc_tune.study.result" in names and "smc_tune.runtime.controller" in names
    missing = []
    for name in names:
        mod = importlib.import_module(name)
        if not (mod.__doc__ or "").strip():
            missing.append(name)
        missing += [n for n, o in _public(mod) if not (o.__doc__ or "").strip()]
    assert not missing, f"no docstring: {missing}"
