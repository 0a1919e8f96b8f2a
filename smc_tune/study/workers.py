"""The worker processes of a study on the local backend: what each imports as it starts, and when it starts.

A worker takes about a second to start (the interpreter, joblib, the toolkit, the search libraries).  So a
study's workers start as soon as its file is valid (:func:`start_lanes`), while the main process still draws
the sets, each importing what its first tasks need (:func:`worker_imports`).
"""

from __future__ import annotations

from ..pool import start_workers
from ..tuning.optimize import METHODS

__all__ = ["TASKS_MODULE", "worker_modules", "worker_imports", "start_lanes"]

#: The module that every task's call names.
TASKS_MODULE = __name__.rpartition(".")[0] + ".tasks"


def worker_modules(methods) -> tuple:
    """What a worker imports as it starts (:func:`smc_tune.pool.start_workers`), for a study whose searches
    use the methods ``methods``: the tasks module, the methods' libraries (:attr:`Method.library
    <smc_tune.tuning.optimize.Method.library>`), and cvxpy when there is a search (a candidate off the root
    condition is projected back onto it: :meth:`~smc_tune.tuning.space.SearchSpace.project`); nothing that only
    the main process or the report needs."""
    methods = list(methods)
    libs = {METHODS[m].library for m in methods if m in METHODS}
    return (TASKS_MODULE, *sorted(libs | ({"cvxpy"} if methods else set())))


def worker_imports(spec) -> tuple:
    """:func:`worker_modules` of the validated study settings ``spec``."""
    return worker_modules(o.method for o in spec.optimizers)


def start_lanes(spec) -> None:
    """Start the local backend's workers of the study ``spec`` (with :func:`worker_imports`) now, without
    waiting for them: called as soon as the study file is valid, so that they start while the main process
    draws the sets, rather than when the first tasks wait for them (a pool already up with that many workers
    is kept).  Nothing on one job or on Dask."""
    if spec.backend == "loky" and spec.n_jobs > 1:
        start_workers(spec.n_jobs, worker_imports(spec))
