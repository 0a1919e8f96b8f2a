"""Independent calls on ``n_jobs`` lanes: this process and ``n_jobs - 1`` worker processes.

A study's main process has nothing else to do while its tasks run, and it is
warm: its imports are done (the search libraries, scipy.stats, matplotlib) and
its compiled kernels are loaded, while a new worker spends its first seconds on
both.  So it takes tasks itself: ``n_jobs`` 2 starts one
worker (loky, the process pool under joblib) and the main process begins the
first task at once.  Each lane takes the next call in the given order as soon
as it is free, so a caller that orders its calls longest first gets the
balance of a shared queue.

Calls must be independent and deterministic: which lane runs a call changes
the wall time only.  Every call is pickled for the workers when it joins the
queue, before it runs, so a call the main process runs cannot change what a
worker receives.  A call's result may bring more calls (work that could only
be made from it): they join the queue at once, so that no lane waits for the
others to finish before it can start them.

The one scheduling trick kept, the **warm start**, is here and behind one switch
(:data:`WARM_START`): :func:`start_workers` starts the workers ahead of the
first call, each importing what its first calls need, while this process still
reads its input, and :func:`when_idle` gives a worker that is free with nothing
to take the start of the work that comes after the calls (the imports of a
report's figures).  Measured off and on (``docs/benchmarks.md``), it saves
5-9 % of the paper study's wall time on 2 jobs; off, the workers start with the
first calls and import what each call needs as it runs it.
"""

from __future__ import annotations

import bisect
import contextlib
import os
import pickle
import signal
import threading
from concurrent.futures.process import BrokenProcessPool

__all__ = ["run_lanes", "start_workers", "when_idle", "shutdown_workers"]

#: Thread-pool variables a worker gets, as joblib's loky backend sets them (cores // lanes each).
_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "BLIS_NUM_THREADS",
                "VECLIB_MAXIMUM_THREADS", "NUMBA_NUM_THREADS", "NUMEXPR_NUM_THREADS")
#: The warm start (see above): on unless the environment sets ``SMC_TUNE_WARM_START=0`` (to measure it off).
WARM_START = os.environ.get("SMC_TUNE_WARM_START", "1") != "0"
#: Seconds an idle worker waits for more work before it ends (joblib's default).
IDLE_TIMEOUT = 300


_pool: dict = {}  # the worker pool of this process: {"key": (workers, env), "executor": ...}
_idle: dict = {}  # what a free worker with nothing to take calls: {"call": payload, "given": [executor, n]}


def _executor(n_workers: int, n_lanes: int, modules: tuple = ()):
    """This process's worker pool (loky), made once and kept while its size and settings stay the same
    (``modules``: what a worker imports as it starts, if the pool is made now).

    It is the toolkit's own, not joblib's reusable one, so that a program that
    also uses ``joblib.Parallel`` keeps its pool and ours apart."""
    from joblib.externals.loky import ProcessPoolExecutor

    per = str(max(1, (os.cpu_count() or 1) // n_lanes))
    env = {v: os.environ.get(v, per) for v in _THREAD_VARS}
    key = (n_workers, tuple(sorted(env.items())))
    ex = _pool.get("executor")
    if ex is not None and _pool["key"] != key:
        shutdown_workers()
        ex = None
    if ex is None:
        ex = ProcessPoolExecutor(max_workers=n_workers, timeout=IDLE_TIMEOUT, env=env, initializer=_warm,
                                 initargs=(os.getpid(), tuple(modules) if WARM_START else ()))
        _pool.update(key=key, executor=ex)
    return ex


#: Seconds between a worker's looks at whether the process that started it is still there.
WATCH_PERIOD = 0.5


def _watch_parent(parent: int) -> None:
    """(In a worker) end this worker once ``parent``, the process whose pool it is, is gone: a main process
    killed with SIGKILL cannot stop its workers, and an orphaned worker (about 200 MB) would live on."""
    def watch():
        import time

        while True:
            time.sleep(WATCH_PERIOD)
            try:
                os.kill(parent, 0)
            except ProcessLookupError:
                os._exit(0)
            except PermissionError:  # (another user's process under the same pid: the parent is gone)
                os._exit(0)
            if os.getppid() == 1 and parent != 1:
                os._exit(0)

    threading.Thread(target=watch, name="smc_tune-watch-parent", daemon=True).start()


def _call(payload: bytes):
    fn, args = pickle.loads(payload)
    return fn(*args)


def _warm(parent: int, modules: tuple) -> None:
    """(In a worker, as it starts) watch the parent, then import ``modules``: what its first calls need.

    What the imports made lives as long as the worker, so it is frozen out of the garbage collector's full
    collections (``gc.freeze``: each would walk it all again)."""
    _watch_parent(parent)
    import gc
    import importlib

    for m in modules:
        importlib.import_module(m)
    gc.freeze()


def start_workers(n_jobs: int, modules=()) -> None:
    """Start the ``n_jobs - 1`` workers of :func:`run_lanes` now, each importing ``modules`` as it starts,
    without waiting for them: a worker takes about a second to start and its imports as long again, which it
    can spend while this process still reads its input, rather than once the first calls wait for it.  A
    pool already up with that many workers is kept (and its workers are warm).  Nothing with the warm start
    off (:data:`WARM_START`)."""
    if WARM_START and int(n_jobs) > 1:
        ex = _executor(int(n_jobs) - 1, int(n_jobs), tuple(modules))
        ex.submit(len, ())  # (loky starts its processes with the first call)


def when_idle(fn, *args) -> None:
    """Have each worker, the first time it is free in :func:`run_lanes` with no call to take, call
    ``fn(*args)`` (``fn`` a module-level function; ``None``: nothing, the default).

    For the start of the work that comes after the calls, which a worker would otherwise begin with once that
    work reaches it: a study that writes a report has its workers import matplotlib this way (0.4-0.8 s each)
    while the last calls end, instead of at the report's first figure.  The call is a guess, not a task: its
    result and any error are dropped, and a call given to the worker meanwhile waits for it to end.  Nothing
    with the warm start off (:data:`WARM_START`)."""
    _idle.clear()
    if fn is not None and WARM_START:
        _idle["call"] = pickle.dumps((fn, args), protocol=pickle.HIGHEST_PROTOCOL)


def _give_idle(executor, free: int) -> None:
    """(The feeder, with nothing to hand out) the :func:`when_idle` call to up to ``free`` free workers, as
    many in all as the pool has workers."""
    if "call" not in _idle or free <= 0:
        return
    given = _idle.get("given")
    if given is None or given[0] is not executor:
        given = _idle["given"] = [executor, 0]
    for _ in range(min(free, _pool["key"][0] - given[1])):  # (the pool's size: _executor's key)
        given[1] += 1
        executor.submit(_call, _idle["call"]).add_done_callback(lambda f: f.exception())


def run_lanes(calls, n_jobs: int, on_done, for_workers=None, rank=None) -> None:
    """Run ``calls``, a list of ``(function, args)``, on ``n_jobs`` lanes; ``on_done(k, result)`` for each.

    The lanes take the calls in list order: this process the first, a worker
    the second, and then whichever lane is free the next.  ``on_done`` is called
    as each call ends, from this thread or from the thread that feeds the
    workers, never from two at once; it may return more calls (an iterable of
    ``(function, args)``, numbered on from the last), which join the end of the
    queue, or with ``rank(k)`` (a sort key of call ``k``) go before every waiting
    call of a higher rank: work that could only be made from a result starts as
    soon as that result is in, on whichever lane is free, and the lanes wait for
    it while any call that could still make more is running.  ``n_jobs`` is not
    capped at the number of calls (more may come): a caller that knows there
    will be none caps it.  ``for_workers(args)``, if given, is what a worker
    receives instead of ``args`` (for instance arguments pickled once for all the
    calls); this process always gets ``args`` itself.  Each
    call is pickled for the workers when it joins the queue, before it runs, so a
    call the main process runs cannot change what a worker receives.

    The first error raised by a call or by ``on_done``, in any lane, is raised
    here once this process's own call has ended (a running call cannot be
    stopped); no further call is started after it.  On an interrupt the workers
    keep their current call: :func:`shutdown_workers` ends them.
    """
    from concurrent.futures import FIRST_COMPLETED, Future, wait

    calls = list(calls)
    n_jobs = max(1, int(n_jobs))
    todo: list = []  # the waiting calls, in the order the lanes take them

    def queue(k, ranked=True):
        if rank is None or not ranked:
            todo.append(k)
        else:
            bisect.insort_right(todo, k, key=rank)

    if n_jobs == 1 or not calls:
        todo.extend(range(len(calls)))
        while todo:
            k = todo.pop(0)
            fn, args = calls[k]
            for call in on_done(k, fn(*args)) or ():
                calls.append(call)
                queue(len(calls) - 1)
        return
    prepare = for_workers or (lambda a: a)
    payloads: list = []
    cond = threading.Condition()
    stop = threading.Event()
    failures: list = []
    state = {"active": 0, "wake": Future()}  # calls running in any lane; set when the feeder has news

    def add(new, ranked=True):  # (under the lock, or before the lanes start)
        for fn, args in new:
            payloads.append(pickle.dumps((fn, prepare(args)), protocol=pickle.HIGHEST_PROTOCOL))
            calls.append((fn, args))
            queue(len(calls) - 1, ranked)

    given, calls = calls, []
    add(given, ranked=False)  # (the given calls in their order)
    executor = _executor(n_jobs - 1, n_jobs)

    def news():
        if not state["wake"].done():
            state["wake"].set_result(None)

    def take():
        with cond:
            while not todo and state["active"] and not stop.is_set():
                cond.wait(0.5)  # (a timeout: an interrupt is seen within it)
            if stop.is_set() or not todo:
                return None
            state["active"] += 1
            return todo.pop(0)

    def finish(k, result):
        with cond:
            state["active"] -= 1
            try:
                if not stop.is_set():  # (after an error the caller no longer listens)
                    add(on_done(k, result) or ())
            finally:
                cond.notify_all()
                news()

    def fail(exc):
        failures.append(exc)
        stop.set()
        with cond:
            cond.notify_all()

    def feed():
        running: dict = {}
        try:
            while True:
                with cond:
                    if state["wake"].done():
                        state["wake"] = Future()
                    while len(running) < n_jobs - 1 and todo and not stop.is_set():
                        k = todo.pop(0)
                        state["active"] += 1
                        running[executor.submit(_call, payloads[k])] = k
                    if not todo and not stop.is_set():
                        _give_idle(executor, n_jobs - 1 - len(running))
                    if stop.is_set() or not (running or todo or state["active"]):
                        return
                    waiting = [*running, state["wake"]]
                done, _ = wait(waiting, return_when=FIRST_COMPLETED)
                for f in done:
                    if f in running:
                        finish(running.pop(f), f.result())
        except BaseException as exc:  # the call's own error (or a lost worker): raised in the main thread
            fail(exc)
            if isinstance(exc, BrokenProcessPool) and _pool.get("executor") is executor:
                _pool.clear()  # a worker died (killed, out of memory): a new pool next time

    mine = take()  # this process's first call, before a worker can take it
    feeder = threading.Thread(target=feed, name="smc_tune-lanes", daemon=True)
    feeder.start()
    try:
        k = mine
        while k is not None:
            fn, args = calls[k]
            finish(k, fn(*args))
            k = take()
        feeder.join()
    except BaseException:
        stop.set()
        with cond:
            news()
        raise
    if failures:
        raise failures[0]


def shutdown_workers() -> None:
    """Stop the worker pool, killing its workers at once (SIGKILL: an idle worker has nothing to save).

    The pool outlives a :func:`run_lanes` call: the next call (the next phase,
    the report, the next study in this process) finds its workers warm, with
    their imports done, for up to :data:`IDLE_TIMEOUT` seconds idle.  The
    command line stops it when a command ends (left to the interpreter's exit,
    each idle worker would tear its interpreter down: 0.6 s), a study when it
    fails or is interrupted."""
    ex = _pool.pop("executor", None)
    _pool.pop("key", None)
    if ex is None:
        return
    # The workers are killed first and the pool then finds them gone (loky's path for a broken pool):
    # shutdown(kill_workers=True) with a call still queued trips over its own bookkeeping (a KeyError
    # in loky's manager thread, printed as a traceback).
    for pid in list(getattr(ex, "_processes", {})):
        with contextlib.suppress(OSError):
            os.kill(pid, getattr(signal, "SIGKILL", signal.SIGTERM))
    with contextlib.suppress(Exception):  # a pool whose workers are gone already
        ex.shutdown(wait=True)
