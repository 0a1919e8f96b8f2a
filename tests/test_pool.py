"""smc_tune.pool.run_lanes: this process and n_jobs - 1 workers take the calls in order, every result once."""

import math
import os
import time

import pytest

from smc_tune.pool import run_lanes, shutdown_workers


def _run(calls, n_jobs):
    got = {}

    def done(k, r):
        assert k not in got  # every call once
        got[k] = r

    run_lanes(calls, n_jobs, done)
    return got


def test_two_lanes_are_this_process_and_one_worker_and_every_result_comes_back():
    # Call 0 (this process's) sleeps, so the worker surely takes call 1; the rest go to whichever is free.
    calls = [(time.sleep, (0.5,)), (os.getpid, ())] + [(os.getpid, ())] * 6 + [(math.factorial, (k,)) for k in
                                                                              range(12)]
    got = _run(calls, 2)
    assert sorted(got) == list(range(len(calls)))
    assert got[1] != os.getpid()  # a worker's
    assert {got[k] for k in range(1, 8)} <= {os.getpid(), got[1]}  # no third process: 2 lanes
    assert [got[8 + k] for k in range(12)] == [math.factorial(k) for k in range(12)]
    shutdown_workers()


def test_one_lane_runs_everything_here_in_order():
    seen = []
    run_lanes([(os.getpid, ())] * 3 + [(math.factorial, (5,))], 1, lambda k, r: seen.append((k, r)))
    assert seen == [(0, os.getpid()), (1, os.getpid()), (2, os.getpid()), (3, 120)]


def test_workers_get_the_thread_limits_joblib_gives():
    got = _run([(time.sleep, (0.5,)), (os.getenv, ("OMP_NUM_THREADS",))], 2)
    assert got[1] == os.environ.get("OMP_NUM_THREADS", str(max(1, (os.cpu_count() or 1) // 2)))
    shutdown_workers()


@pytest.mark.parametrize("n_jobs", [1, 2])
def test_an_error_in_any_lane_is_raised_here(n_jobs):
    # Call 1 fails (in the worker, with two lanes); nothing after the error is reported as done.
    with pytest.raises(ValueError, match="math domain error"):
        run_lanes([(time.sleep, (0.3,)), (math.sqrt, (-1.0,))], n_jobs, lambda k, r: None)
    with pytest.raises(ValueError, match="math domain error"):  # this process's own call
        run_lanes([(math.sqrt, (-1.0,)), (time.sleep, (0.3,))], n_jobs, lambda k, r: None)
    shutdown_workers()


def test_the_pool_outlives_a_call_until_it_is_shut_down():
    """The next call finds the same worker, warm (imports done); shutdown_workers kills it (SIGKILL)."""
    import signal

    from smc_tune import pool

    first = _run([(time.sleep, (0.5,)), (os.getpid, ())], 2)[1]
    again = _run([(time.sleep, (0.5,)), (os.getpid, ())], 2)[1]
    assert again == first != os.getpid()
    procs = list(pool._pool["executor"]._processes.values())
    assert [p.pid for p in procs] == [first]
    shutdown_workers()
    assert [p.exitcode for p in procs] == [-signal.SIGKILL]
    assert _run([(time.sleep, (0.5,)), (os.getpid, ())], 2)[1] not in (first, os.getpid())  # a new one
    shutdown_workers()


def test_a_worker_that_dies_is_an_error_here_and_the_next_call_gets_a_new_pool():
    from concurrent.futures.process import BrokenProcessPool

    with pytest.raises(BrokenProcessPool):
        run_lanes([(time.sleep, (0.5,)), (os._exit, (3,))], 2, lambda k, r: None)
    assert _run([(time.sleep, (0.5,)), (math.factorial, (6,))], 2)[1] == 720
    shutdown_workers()


def test_joblib_keeps_its_own_pool_beside_ours():
    from joblib import Parallel, delayed

    ours = _run([(time.sleep, (0.5,)), (os.getpid, ())], 2)[1]
    assert Parallel(n_jobs=2, backend="loky")(delayed(math.factorial)(k) for k in range(5)) == [1, 1, 2, 6, 24]
    assert _run([(time.sleep, (0.5,)), (os.getpid, ())], 2)[1] == ours  # ours untouched by joblib's
    shutdown_workers()


def _children(pid: int) -> list:
    out = []
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                with open(f"/proc/{d}/stat") as fh:
                    fields = fh.read().rsplit(")", 1)[1].split()
                if int(fields[1]) == pid:
                    out.append(int(d))
            except (OSError, IndexError, ValueError):
                pass
    return out


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/status") as fh:
            state = next(ln for ln in fh if ln.startswith("State:"))
        return "Z" not in state.split()[1]  # (a zombie has ended; nothing may reap it in a container)
    except (OSError, StopIteration):
        return False


@pytest.mark.skipif(not os.path.isdir("/proc"), reason="reads processes from /proc")
def test_workers_end_when_the_main_process_is_killed():
    """SIGKILL of the main process cannot stop its workers: each watches it and ends within a second."""
    import signal
    import subprocess
    import sys
    import time

    code = ("import time\nfrom smc_tune.pool import run_lanes\n"
            "run_lanes([(time.sleep, (60,)), (time.sleep, (60,))], 2, lambda k, r: None)\n")
    main = subprocess.Popen([sys.executable, "-c", code])
    try:
        workers = []
        for _ in range(200):  # (the worker starts and takes the second call)
            workers = [p for p in _children(main.pid) if _alive(p)]
            if workers:
                break
            time.sleep(0.1)
        assert workers, "no worker started"
        time.sleep(1.0)
        workers = [p for p in _children(main.pid) if _alive(p)]  # (the workers and loky's resource tracker)
        os.kill(main.pid, signal.SIGKILL)
        main.wait()
        t_kill = time.monotonic()
        while time.monotonic() - t_kill < 2.0 and any(_alive(p) for p in workers):
            time.sleep(0.05)
        assert not any(_alive(p) for p in workers), "a process of the run outlived its main process by 2 s"
    finally:
        if main.poll() is None:
            main.kill()


def test_a_call_made_from_a_result_runs_at_once_on_the_free_lane():
    """on_done may return more calls: one made from the worker's result runs on the worker while this process's
    call still sleeps (it need not wait for the others), and its own follow-up after it; every result once."""
    got, order = {}, []

    def done(k, r):
        got[k] = r
        order.append(k)
        if k == 1:
            return [(os.getpid, ())]  # call 2, made from call 1's result
        if k == 2:
            return [(math.factorial, (r % 5,))]  # call 3, from call 2's
        return None

    _run([(time.sleep, (0.5,)), (os.getpid, ())], 2)  # (the worker up first: its start is not what is tested)
    run_lanes([(time.sleep, (1.0,)), (os.getpid, ())], 2, done)
    assert sorted(got) == [0, 1, 2, 3]
    assert got[2] == got[1] != os.getpid()  # on the worker: this process was still asleep
    assert got[3] == math.factorial(got[2] % 5)
    assert order.index(2) < order.index(0) and order.index(3) < order.index(0)  # done before the sleep ended
    shutdown_workers()


def test_on_one_lane_the_calls_made_from_results_run_after_the_given_ones_in_order():
    seen = []

    def done(k, r):
        seen.append((k, r))
        return [(math.factorial, (4,))] if k == 0 else None

    run_lanes([(math.factorial, (3,)), (math.factorial, (5,))], 1, done)
    assert seen == [(0, 6), (1, 120), (2, 24)]


@pytest.mark.parametrize("n_jobs", [1, 2])
def test_an_error_in_on_done_is_raised_here_and_nothing_else_starts(n_jobs):
    started = []

    def done(k, r):
        started.append(k)
        raise KeyError("made badly")

    with pytest.raises(KeyError, match="made badly"):
        run_lanes([(math.factorial, (3,)), (time.sleep, (0.3,)), (math.factorial, (4,))], n_jobs, done)
    assert len(started) == 1
    shutdown_workers()


def test_started_workers_import_what_they_are_given_before_the_first_call():
    """start_workers returns at once; the worker it starts has imported the named modules when the first call
    reaches it (colorsys: a module nothing else here imports), and run_lanes uses that same worker."""
    from smc_tune import pool

    shutdown_workers()
    t = time.perf_counter()
    pool.start_workers(2, ("colorsys",))
    assert time.perf_counter() - t < 0.5  # (it does not wait for the worker)
    # (call 1 always goes to the worker: the feeder hands it over as the lanes start)
    got = _run([(time.sleep, (0.5,)), (eval, ("(__import__('os').getpid(), 'colorsys' in __import__('sys').modules)",))],
               2)
    pid, imported = got[1]
    assert imported and pid != os.getpid()
    assert [p.pid for p in pool._pool["executor"]._processes.values()] == [pid]
    pool.start_workers(2, ("wave",))  # a pool already up is kept
    assert [p.pid for p in pool._pool["executor"]._processes.values()] == [pid]
    pool.start_workers(1)  # one lane: nothing to start
    shutdown_workers()


def test_a_worker_freezes_what_its_start_made_and_this_process_freezes_nothing():
    """What a worker's imports made is out of its garbage collector's full collections (gc.freeze); run_lanes
    leaves this process's collector alone (a program that calls it keeps its own)."""
    import gc

    shutdown_workers()
    before = gc.get_freeze_count()
    got = _run([(time.sleep, (0.3,)), (gc.get_freeze_count, ())], 2)
    assert got[1] > 1000  # (the worker's modules, functions and classes)
    assert gc.get_freeze_count() == before
    shutdown_workers()


@pytest.mark.parametrize("n_jobs", [1, 2])
def test_with_a_rank_a_call_made_from_a_result_goes_before_the_waiting_calls_of_a_higher_rank(n_jobs):
    """Calls 0-3 given (in their order, whatever their rank); call 4, made from call 0's result with rank 0, is
    taken before the waiting calls of rank 1 (on one lane: next)."""
    ranks = {0: 0, 1: 1, 2: 1, 3: 1, 4: 0}
    order = []

    def done(k, r):
        order.append(k)
        return [(math.factorial, (3,))] if k == 0 else None

    run_lanes([(time.sleep, (0.2,))] + [(math.factorial, (k,)) for k in (1, 2, 3)], n_jobs, done, rank=ranks.get)
    assert sorted(order) == [0, 1, 2, 3, 4]
    if n_jobs == 1:
        assert order == [0, 4, 1, 2, 3]
    shutdown_workers()


def test_a_worker_free_with_nothing_to_take_makes_the_idle_call_once_and_its_errors_are_dropped(tmp_path):
    """when_idle: the worker that finds the queue empty makes the call once for the pool's life (here: appends a
    line to a file), while the calls' results are the calls' alone; a failing idle call changes nothing; None
    stops it."""
    from smc_tune import pool

    shutdown_workers()
    mark = tmp_path / "idle.txt"
    pool.when_idle(eval, f"open({str(mark)!r}, 'a').write('idle\\n')")
    try:
        for _ in range(2):
            got = _run([(time.sleep, (0.4,)), (math.factorial, (4,))], 2)
            assert got == {0: None, 1: 24}
        time.sleep(0.2)
        assert mark.read_text() == "idle\n"  # (once for the pool's one worker)
        pool.when_idle(eval, "1 / 0")  # re-armed, and failing: dropped
        assert _run([(time.sleep, (0.4,)), (math.factorial, (5,))], 2) == {0: None, 1: 120}
        pool.when_idle(None)
        mark.unlink()
        pool.when_idle(None)
        assert _run([(time.sleep, (0.4,)), (math.factorial, (3,))], 2) == {0: None, 1: 6}
        time.sleep(0.2)
        assert not mark.exists()
    finally:
        pool.when_idle(None)
        shutdown_workers()


def test_with_the_warm_start_switched_off_nothing_starts_ahead_and_the_calls_still_run(tmp_path):
    """``SMC_TUNE_WARM_START=0``: start_workers starts no worker, when_idle keeps no call, and run_lanes starts
    its workers with the first calls (the same results)."""
    import subprocess
    import sys

    code = ("from smc_tune import pool\n"
            "assert pool.WARM_START is False\n"
            "pool.start_workers(2, ('colorsys',)); assert 'executor' not in pool._pool\n"
            "pool.when_idle(print, 'idle'); assert not pool._idle\n"
            "got = {}\n"
            "pool.run_lanes([(pow, (2, 3)), (pow, (3, 2))], 2, lambda k, r: got.__setitem__(k, r))\n"
            "assert got == {0: 8, 1: 9}, got\n"
            "pool.shutdown_workers()\n")
    env = {**os.environ, "SMC_TUNE_WARM_START": "0"}
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
