"""The package's floors: no import circle, and no module importing a floor above its own.

Every ``import`` and ``from ... import`` of every module counts, at the top of
the module or inside a function.  The order of the floors is written once, here.
"""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent / "smc_tune"

#: The floors, lowest first: a module may import its own floor and those below it.
LAYERS = (
    ("base", ("smc_tune._version", "smc_tune.errors", "smc_tune.files", "smc_tune.pool")),
    ("runtime", ("smc_tune.runtime",)),  # what a node on the robot imports: the model's deployable part
    ("model", ("smc_tune.model",)),
    ("simulator", ("smc_tune.sim",)),
    ("tuning", ("smc_tune.tuning",)),
    ("study", ("smc_tune.study",)),
    ("results", ("smc_tune.results",)),
    ("recordings", ("smc_tune.recordings",)),
    ("application", ("smc_tune.workflow", "smc_tune.cli", "smc_tune.bench", "smc_tune")),
)


def _modules() -> dict:
    out = {}
    for p in ROOT.rglob("*.py"):
        parts = p.relative_to(ROOT.parent).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        out[name] = p
    return out


MODULES = _modules()


def _layer(module: str) -> int:
    best, depth = None, -1
    for i, (_, prefixes) in enumerate(LAYERS):
        for pre in prefixes:
            if (module == pre or module.startswith(pre + ".")) and len(pre) > depth:
                best, depth = i, len(pre)
    assert best is not None, f"{module} belongs to no floor: add it to LAYERS"
    return best


def _imports(module: str) -> set:
    """The package's modules that ``module`` imports (top level and inside functions)."""
    path = MODULES[module]
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            # ``from pkg import submodule`` imports the submodule
            targets = [f"{target}.{a.name}" if f"{target}.{a.name}" in MODULES else target for a in node.names]
        else:
            continue
        for t in targets:
            while t and t not in MODULES:
                t = t.rpartition(".")[0]
            if t and t != module:
                found.add(t)
    return found


GRAPH = {m: _imports(m) for m in MODULES}


def test_the_walker_sees_imports_inside_functions():
    assert "smc_tune.results.report" in GRAPH["smc_tune.cli"]  # (the CLI imports its commands' modules lazily)
    assert "smc_tune.runtime.law" in GRAPH["smc_tune.sim.step"]


@pytest.mark.parametrize("module", sorted(MODULES))
def test_no_module_imports_a_floor_above_its_own(module):
    mine = _layer(module)
    up = sorted(t for t in GRAPH[module] if _layer(t) > mine and not module.startswith(t + "."))
    assert not up, f"{module} ({LAYERS[mine][0]}) imports {up} from a floor above"


def test_the_runtime_folder_imports_nothing_of_the_toolkit_but_its_floor():
    """What a node on the robot loads is the folder ``smc_tune/runtime`` and the modules it names as below it."""
    from smc_tune.runtime import BELOW

    for module in (m for m in MODULES if m == "smc_tune.runtime" or m.startswith("smc_tune.runtime.")):
        outside = sorted(t for t in GRAPH[module] if not t.startswith("smc_tune.runtime") and t not in BELOW)
        assert not outside, f"{module} imports {outside}: a node on the robot would need them"


def test_no_import_circle():
    # A package's __init__ importing its own submodules is no circle (the submodule does not import it back).
    edges = {m: {t for t in ts if not t.startswith(m + ".") and not m.startswith(t + ".")} for m, ts in GRAPH.items()}
    state, stack = {}, []

    def visit(m):
        state[m] = "open"
        stack.append(m)
        for t in sorted(edges[m]):
            if state.get(t) == "open":
                cycle = stack[stack.index(t):] + [t]
                pytest.fail("import circle: " + " -> ".join(cycle))
            if t not in state:
                visit(t)
        stack.pop()
        state[m] = "done"

    for m in sorted(edges):
        if m not in state:
            visit(m)


def test_no_function_over_80_lines_where_a_study_is_run():
    """study/, results/ and tuning/ read as steps: no function there is over 80 lines."""
    import ast

    root = Path(__file__).resolve().parent.parent / "smc_tune"
    long = []
    for folder in ("study", "results", "tuning"):
        for p in sorted((root / folder).rglob("*.py")):
            for node in ast.walk(ast.parse(p.read_text())):
                if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    n = node.end_lineno - node.lineno + 1
                    if n > 80:
                        long.append(f"{p.relative_to(root)}:{node.lineno} {node.name} ({n} lines)")
    assert not long, long
