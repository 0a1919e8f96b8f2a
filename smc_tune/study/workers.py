"""The worker processes of a study on the local backend: what each imports as it starts, and when it starts.

A worker takes about a second to start (the interpreter, joblib, the toolkit, the search libraries), and a
command-line study is a new process every time.  So the workers start as early as the study's settings are
known: :func:`start_lanes_early` from a first look at the study file, before the main process imports the
rest of the toolkit (0.4 s) and reads the study; :func:`start_lanes` once the file is valid, which keeps a pool
already started with that many workers.  This module imports nothing of the toolkit but the pool and the
error helpers, so that the first can run before everything else.
"""

from __future__ import annotations

from ..errors import InputError, load_yaml
from ..pool import start_workers

__all__ = ["METHOD_LIBRARIES", "N_JOBS", "BACKEND", "MAX_JOBS", "worker_modules", "worker_imports", "start_lanes",
           "start_lanes_early"]

#: The library each search method runs on (what a worker imports as it starts: :func:`worker_modules`).
METHOD_LIBRARIES = {"nelder-mead": "scipy.optimize", "cma-es": "cma", "casadi": "casadi"}

#: A study's ``n_jobs`` and ``backend`` when its file names none, and the most jobs it may ask for (the schema's
#: default and bound; a test holds them equal).
N_JOBS, BACKEND, MAX_JOBS = 2, "loky", 256

#: The module that every task's call names.
TASKS_MODULE = __name__.rpartition(".")[0] + ".tasks"


def worker_modules(methods) -> tuple:
    """What a worker imports as it starts (:func:`smc_tune.pool.start_workers`), for a study whose searches
    use the methods ``methods``: the tasks module, the methods' libraries (pycma alone takes 1.3 s, with the
    scipy.stats it imports), and cvxpy when there is a search (a candidate off the root condition is projected
    back onto it: :meth:`~smc_tune.tuning.space.SearchSpace.project`); nothing that only the main process or
    the report needs."""
    methods = list(methods)
    libs = {METHOD_LIBRARIES[m] for m in methods if m in METHOD_LIBRARIES}
    return (TASKS_MODULE, *sorted(libs | ({"cvxpy"} if methods else set())))


def worker_imports(spec) -> tuple:
    """:func:`worker_modules` of the validated study settings ``spec``."""
    return worker_modules(o.method for o in spec.optimizers)


def start_lanes(spec) -> None:
    """Start the local backend's workers of the study ``spec`` (with :func:`worker_imports`) now, without
    waiting for them: called as soon as the study file is valid, so that they start while the main process
    draws the sets, rather than when the first tasks wait for them (a pool already up with that many workers,
    as :func:`start_lanes_early` starts it, is kept).  Nothing on one job or on Dask."""
    if spec.backend == "loky" and spec.n_jobs > 1:
        start_workers(spec.n_jobs, worker_imports(spec))


def start_lanes_early(path) -> None:
    """Start the workers that the study file ``path`` asks for, from a first look at its YAML (``n_jobs``,
    ``backend``, the optimizers' methods), before it is validated: what ``smc-tune STUDY`` does first, so that
    a worker's start runs beside the main process's imports and reading of the study.

    A guess, never an error: a file that cannot be read, is not a mapping, or names no number of jobs above
    one on the local backend starts nothing, and the loader then says what is wrong with it (the command
    line stops the pool whatever happens).  The file is read with the loader's own guards
    (:func:`smc_tune.errors.load_yaml`: size, nesting, aliases)."""
    try:
        _, raw = load_yaml(path)
    except InputError:
        return
    if not isinstance(raw, dict):
        return
    n_jobs, backend = raw.get("n_jobs", N_JOBS), raw.get("backend", BACKEND)
    if backend != "loky" or type(n_jobs) is not int or not 1 < n_jobs <= MAX_JOBS:
        return
    optimizers = raw.get("optimizers")
    methods = [o.get("method") for o in optimizers if isinstance(o, dict)] if isinstance(optimizers, list) else []
    start_workers(n_jobs, worker_modules(m for m in methods if isinstance(m, str)))
