"""Two engines that run :func:`~smc_tune.sim.step.physics_step` over many rollouts.

Both evaluate the same model functions (written once against an ``ops``
back-end, :mod:`smc_tune.runtime.ops`), with every realism option, and agree to
the last bit (``tests/test_sim.py``).

* :class:`NumpyEngine` evaluates one physics step on arrays of rollouts per
  Python iteration (the control law only where some rollout is at a control
  instant).  It is the reference.
* :class:`CasadiEngine` runs the lane kernel (:mod:`.lanes`): the SX functions of
  a step's stages (:meth:`CasadiEngine.stages`), their C from CasADi rewritten for
  4 rollouts at once, compiled once with the system C compiler (cached on disk),
  called on blocks of rollouts by a thread pool; traces from the same kernel.
"""

from __future__ import annotations

import functools
import hashlib
import math
import os
import shutil
import subprocess
import tempfile
import threading
from dataclasses import dataclass
from types import SimpleNamespace
from pathlib import Path

import numpy as np

from ..model.lidar import combine_features
from ..runtime.ops import NP, casadi_ops
from .lanes import LANES, STAGES, driver_source, lane_source
from .layout import Layout
from .sensors import (
    FAR_FEATURES,
    beam_may_hit,
    beam_obstacle_range,
    beam_own_features,
    beam_turn,
    carry_names,
    in_wedge,
    obstacle_seen,
    obstacle_slots,
    obstacle_window_features,
    odometry_publish,
    raycast_start,
    rolling_window,
    scan_accumulate,
    scan_now,
    scan_publish,
    scan_publish_now,
)
from .step import TRACE_KEYS, control_event, control_now, obstacle_clearance, physics_step, plant_step, trace_row

__all__ = ["NumpyEngine", "CasadiEngine", "StopRule", "kernel_cache_dir", "machine_tag"]

#: Physics steps advanced per call of the compiled kernel (between two looks at which rollouts still run).
CHUNK_STEPS = 500
#: A thread's share of the blocks is taken in this many parts (see :meth:`CasadiEngine._run_blocks`).
GRAIN = 8


def _traced(step, layout: Layout, Pm, Z0, n_steps: int, every: int | None = None):
    """Run ``step(Z) -> Z`` (one physics step) ``n_steps`` times; trace rows at the control instants
    (or every ``every`` physics steps)."""
    every = _trace_every(layout, Pm, every)
    befores, afters = [], []
    Z = Z0
    for k in range(n_steps):
        before = Z
        Z = step(Z)
        if k % every == 0:
            befores.append(before)
            afters.append(Z)
    return Z, _trace_rows(layout, Pm, befores, afters)


def _trace_every(layout: Layout, Pm, every: int | None) -> int:
    """Physics steps between trace rows: ``every``, or the control period (the same for every rollout)."""
    n_ctrl = int(round(float(Pm[layout.pi["n_ctrl"], 0])))
    if not np.all(Pm[layout.pi["n_ctrl"]] == n_ctrl):
        raise ValueError("traces need one control period (in physics steps) for every rollout")
    return every or n_ctrl


def _trace_rows(layout: Layout, Pm, befores, afters) -> dict:
    """The rows of every sampled step at once (states before and after it): (state, time, rollout) arrays,
    the same elementwise numbers."""
    row = trace_row(layout.unpack_params(Pm), layout.S, layout.unpack_state(np.stack(befores, axis=1)),
                    layout.unpack_state(np.stack(afters, axis=1)))
    return {k: row[k] for k in TRACE_KEYS}


class NumpyEngine:
    """Vectorised numpy rollouts (reference engine): every part of every step, on every rollout."""

    name = "numpy"

    def __init__(self, layout: Layout):
        self.layout = layout

    def _step(self, P, Z):
        L = self.layout
        st = L.unpack_state(Z)
        # The law only where some rollout is at a control instant (the same result, faster).
        skip_law = not np.any(control_now(NP, P, st))
        skip_scan = not (L.S.avoidance and np.any(scan_now(NP, P, st, L.S)))
        return np.array(L.pack_state(physics_step(NP, P, st, L.S, skip_law=skip_law, skip_scan=skip_scan)))

    def run(self, Z0, Pm, n_steps, *, traces=False, progress=None, stop_groups=None, every=None):
        """Advance the state columns ``Z0`` by ``n_steps`` physics steps.

        Returns the final state (and, with ``traces``, a dict of (n_control, R)
        arrays sampled at the control instants: see :func:`.model.trace_row`).
        With ``stop_groups`` see :func:`stop_decided_groups`.
        """
        Pm = np.array(Pm, dtype=float)
        P = self.layout.unpack_params(Pm)
        Z = np.array(Z0, dtype=float)
        self.stopped = np.zeros(Z.shape[1], bool)
        self.raced = np.zeros(Z.shape[1], bool)
        with np.errstate(all="ignore"):
            if traces:
                return _traced(lambda z: self._step(P, z), self.layout, Pm, Z, n_steps, every)
            for k in range(n_steps):
                Z = self._step(P, Z)
                if (k + 1) % CHUNK_STEPS == 0:
                    if progress is not None:
                        progress(CHUNK_STEPS)
                    if stop_groups is not None and stop_decided_groups(
                            self.layout, Z, Pm[self.layout.pi["t_stop"]], stop_groups, self.stopped, self.raced):
                        P = self.layout.unpack_params(Pm)
        return Z


@dataclass(frozen=True)
class StopRule:
    """When a candidate is certainly infeasible before its rollouts end, so that they may stop.

    Every test reads quantities that only grow or only shrink as a rollout goes
    on (contacts, divergence, the smallest clearance so far, the total variation
    of w, the avoidance episodes), so what it decides from part of a run holds
    for the whole run.  ``None`` disables a test.

    Attributes
    ----------
    allowed : int
        Contacts allowed (more: infeasible).
    clearance : float, optional
        The clearance quantile must be at least this [m] ...
    below : int
        ... so it fails once this many collision-free rollouts (beyond the
        contacts still allowed) have come closer: the order statistic the
        quantile takes is then below it.
    tv_w_rate, avoid_per_obstacle : float, optional
        Limits of the means over cases of ``tv_w / duration`` and ``n_avoid /
        obstacles``; what has accumulated so far bounds them from below.
    durations, n_obstacles : tuple
        Per case.
    cost_bound : float, optional
        Racing: a candidate whose mean cost over its cases (the sum of ``cost_rows``, an integral that only
        grows) has passed this bound can no longer end below it; its rollouts stop too, marked ``raced``.
        Only exact when no contact is allowed (a contact ends a candidate's chances anyway).
    cost_rows : tuple
        The state rows whose sum is a case's cost so far.
    """

    allowed: int
    clearance: float | None = None
    below: int = 1
    tv_w_rate: float | None = None
    avoid_per_obstacle: float | None = None
    durations: tuple = ()
    n_obstacles: tuple = ()
    cost_bound: float | None = None
    cost_rows: tuple = ("ise_x", "ise_y")

    def dominated(self, layout, Z, M: int) -> np.ndarray:
        """(B,) whether each candidate's mean cost so far is already above ``cost_bound`` (racing)."""
        if self.cost_bound is None:
            return np.zeros(Z.shape[1] // M, bool)
        c = sum(Z[layout.si[r]] for r in self.cost_rows).reshape(-1, M)
        return c.sum(axis=1) / M > self.cost_bound

    def decided(self, layout, Z, M: int) -> np.ndarray:
        """(B,) whether each candidate (rollouts ``b*M .. b*M + M - 1`` of the state columns ``Z``) is
        certainly infeasible already."""
        si = layout.si
        col = (Z[si["collided"]] > 0.5).reshape(-1, M)
        n_col = col.sum(axis=1)
        out = (n_col > self.allowed) | ((Z[si["diverged"]] > 0.5).reshape(-1, M).sum(axis=1) > 0)
        if self.clearance is not None:
            close = ((Z[si["clear_min"]] < self.clearance).reshape(-1, M) & ~col).sum(axis=1)
            out |= close - (self.allowed - n_col) >= self.below
        if self.tv_w_rate is not None:
            dur = np.maximum(np.asarray(self.durations, dtype=float), 1e-9)
            low = (Z[si["tv_w"]].reshape(-1, M) / dur).mean(axis=1)
            out |= low > self.tv_w_rate * (1.0 + 1e-9)
        if self.avoid_per_obstacle is not None:
            nob = np.asarray(self.n_obstacles, dtype=float)
            if (nob > 0).any():
                low = (Z[si["n_avoid"]].reshape(-1, M)[:, nob > 0] / nob[nob > 0]).mean(axis=1)
                out |= low > self.avoid_per_obstacle * (1.0 + 1e-9)
        return out


def stop_decided_groups(layout, Z, t_stop, groups, stopped, raced=None) -> bool:
    """End the rest of a candidate's rollouts once it is certainly infeasible.

    ``groups = (B, M, rule)``: rollout ``b*M + m`` is candidate ``b`` on case
    ``m``, and ``rule`` a :class:`StopRule`.  Its other rollouts end here
    (``t_stop`` set in the past: frozen, as a contact freezes a rollout) and are
    marked in ``stopped``.  Called between chunks of ``CHUNK_STEPS`` steps, so
    the outcome depends on the candidate alone, never on the batch.  Returns
    whether any rollout was stopped now.
    """
    B, M, rule = groups
    col = Z[layout.si["collided"]] > 0.5
    dec = rule.decided(layout, Z, M)
    dom = rule.dominated(layout, Z, M) & ~dec
    rows = np.repeat(dec | dom, M) & ~col & ~stopped
    if not rows.any():
        return False
    t_stop[rows] = -1.0
    stopped |= rows
    if raced is not None:
        raced |= rows & np.repeat(dom, M)
    return True


_pools: dict = {}


def _threads(n: int):
    """This process's pool of ``n`` threads that call the lane kernel (ctypes lets go of the GIL)."""
    from concurrent.futures import ThreadPoolExecutor

    with _lock:
        pool = _pools.get(n)
        if pool is None:
            pool = _pools[n] = ThreadPoolExecutor(n, thread_name_prefix="smc-lanes")
        return pool


def fn_sx(ca, name: str, ins: list, outs: list):
    """An SX function of one output vector."""
    return ca.Function(name, ins, [ca.vertcat(*outs)])


def _running(layout, z) -> np.ndarray:
    """(R,) whether each row of ``z`` (state then parameters) is still running: the kernel's ``alive``."""
    si, pi, nS = layout.si, layout.pi, layout.n_state
    dead = (z[:, si["collided"]] > 0.5) | (z[:, si["diverged"]] > 0.5)
    dead |= z[:, si["kp"]] * z[:, nS + pi["dtp"]] >= z[:, nS + pi["t_stop"]]
    return ~dead


# ---------------------------------------------------------------------------
# Compiled engine
# ---------------------------------------------------------------------------

_SOURCES = ("runtime/ops.py", "runtime/records.py", "runtime/law.py", "runtime/pathref.py", "model/rng.py",
            "model/robot.py", "model/plant.py", "model/geometry.py", "model/lidar.py", "sim/layout.py",
            "sim/sensors.py", "sim/step.py", "sim/engines.py", "sim/lanes.py")
_CFLAGS = ("-O3", "-march=native", "-ffp-contract=off", "-fno-math-errno", "-fno-trapping-math", "-fPIC",
           "-shared")  # no FMA contraction: the same IEEE arithmetic as numpy, to the last bit
_lock = threading.Lock()
_loaded: dict = {}


def kernel_cache_dir() -> Path:
    """Where compiled kernels are kept: ``$SMC_TUNE_CACHE`` or the XDG cache, in a folder of this machine's own
    (:func:`machine_tag`), so that a home folder shared between machines of different CPUs never loads a
    kernel built with another's instructions (``-march=native``)."""
    env = os.environ.get("SMC_TUNE_CACHE")
    if env:
        return Path(env) / machine_tag()
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "smc_tune" / "kernels" / machine_tag()


_tag: list = []


def machine_tag() -> str:
    """What a compiled kernel depends on besides its source: the machine's architecture, its CPU's model and
    instruction-set flags, and the C compiler's version (``<arch>-<hash>`` of :func:`describe_machine`)."""
    if not _tag:
        import platform

        h = hashlib.sha256(describe_machine().encode()).hexdigest()[:12]
        _tag.append(f"{platform.machine() or 'cpu'}-{h}")
    return _tag[0]


def describe_machine() -> str:
    """The architecture, the CPU's model and flags (``/proc/cpuinfo`` where there is one) and the compiler's
    ``--version`` line."""
    import platform

    cpu = platform.processor()
    try:
        with open("/proc/cpuinfo") as fh:
            seen = {ln.split(":")[0].strip(): ln.strip() for ln in fh
                    if ln.startswith(("flags", "Features", "model name", "CPU part"))}
        cpu = "\n".join(seen[k] for k in sorted(seen)) or cpu
    except OSError:
        pass
    try:
        cc = subprocess.run([_compiler(), "--version"], capture_output=True, text=True).stdout.splitlines()[:1]
    except (OSError, RuntimeError):
        cc = []
    return "\n".join([platform.machine(), cpu, *cc])


@functools.lru_cache(maxsize=1)
def _source_hash() -> str:
    from importlib.metadata import version  # (casadi's version without importing it: 0.2 s a process)

    h = hashlib.sha256()
    root = Path(__file__).resolve().parent.parent
    for rel in _SOURCES:
        h.update((root / rel).read_bytes())
    h.update(version("casadi").encode())
    h.update(" ".join(_CFLAGS).encode())
    return h.hexdigest()[:16]


def _inline_helpers(path: Path) -> None:
    """Let the C compiler inline CasADi's scalar helpers.

    The generated helpers (``casadi_sq``, ``casadi_fabs``, ``casadi_sign``,
    ``casadi_fmin``/``fmax``, ``casadi_copy``) are external functions, so
    every use in the kernel is a call through the PLT, and ``fmin``/``fmax``
    call libm (not inlinable without ``-ffinite-math-only``, which would also
    remove the divergence checks).  Made ``static inline``, with min/max as a
    plain comparison (the same result on finite numbers), they cost a fraction.
    """
    src = path.read_text()
    for fn, op in (("fmax", ">"), ("fmin", "<")):
        src = src.replace(f"  return {fn}(x, y);", f"  return x{op}y ? x : y;")
    lines = []
    for line in src.splitlines():
        if line.startswith(("casadi_real casadi_", "void casadi_")):
            line = "static inline " + line
        lines.append(line)
    path.write_text("\n".join(lines) + "\n")


def compile_cached(generate, so: Path, flags, what: str) -> Path:
    """Generate C with ``generate(tmpdir) -> c_file`` and compile it to ``so`` unless it exists.

    The shared library is published atomically, so processes that compile the
    same thing at once never load half a file.
    """
    if so.exists():
        return so
    so.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        cfile = generate(Path(tmp))
        tmp_so = Path(tmp) / (so.stem + ".so")
        cmd = [_compiler(), *flags, "-o", str(tmp_so), str(cfile), "-lm"]
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode != 0:
            raise RuntimeError(f"compiling {what} failed:\n" + proc.stderr[-2000:])
        part = so.with_suffix(f".{os.getpid()}.part")
        shutil.copyfile(tmp_so, part)
        os.replace(part, so)
    return so


def _compiler() -> str:
    for cc in (os.environ.get("CC"), "cc", "gcc", "clang"):
        if cc and shutil.which(cc):
            return cc
    raise RuntimeError("the compiled engine needs a C compiler (cc, gcc or clang) on PATH; "
                       "use engine='numpy' instead")


class CasadiEngine:
    """Rollouts compiled to C: the lane kernel (:mod:`.lanes`), built from CasADi's code of the model, on threads."""

    name = "casadi"

    def __init__(self, layout: Layout, n_threads: int = 2, chunk_steps: int = CHUNK_STEPS, profile: bool = False):
        self.layout = layout
        self.profile = profile
        self.n_threads = max(1, int(n_threads))
        self.chunk_steps = int(chunk_steps)
        self._lanes = self._load_lanes(profile)

    # -- building -------------------------------------------------------------
    def stages(self, ca):
        """The parts of one physics step, each a CasADi SX function of one rollout, as the lane kernel runs them.

        The expensive parts run only where a rollout needs them: the law at
        control instants, a finished scan queued only when one is finished;
        an obstacle's exact LiDAR features only when this step takes beams,
        the obstacle is within the release distance of the sensor (plus the
        noise bound) and, for a rolling scan, inside the wedge of this step's
        beams (``flags``); its exact clearance only when the bounding circles
        are closer than :data:`CLEARANCE_CAP` (the state's ``near``).  Skipped
        work cannot change a decision or a reported number.  Each part returns
        only the entries it changes; ``final`` assembles the new state.
        """
        L, S = self.layout, self.layout.S
        ops = casadi_ops()
        nS, nP = L.n_state, L.n_params
        xs, ps = ca.SX.sym("x", nS), ca.SX.sym("p", nP)
        st = {n: xs[i] for i, n in enumerate(L.state)}
        P = L.unpack_params([ps[i] for i in range(nP)])
        slots = obstacle_slots(S)
        n_slot = len(slots)

        def fn(name, ins, outs):
            return fn_sx(ca, name, ins, outs)

        def changed(new):
            return [k for k in L.state if new[k] is not st[k]]

        windows = [None] if S.rolling else list(S.windows)
        now = scan_now(ops, P, st, S)
        if S.rolling:
            now = ops.and_(now, rolling_window(ops, P, st).valid)
        seen = [obstacle_seen(ops, P, st, k, i) for k, i in slots]
        if S.rolling:
            seen = [ops.and_(q, in_wedge(ops, P, st, k, i)) for q, (k, i) in zip(seen, slots)]
        gate = S.invalid == "ignore"
        far4 = [ca.SX(v) for v in FAR_FEATURES]
        flag_exprs, parts = [], []
        if S.avoidance and slots:  # without obstacles every beam misses: the features are constant
            for wi, w in enumerate(windows):
                if S.raycast:
                    sflags = ca.SX.sym("seen", max(1, n_slot))
                    use = [sflags[q] > 0.5 for q in range(n_slot)] if gate else [True] * n_slot
                    start = fn(f"smc_raystart{wi}", [xs, ps, sflags], raycast_start(ops, P, st, S, use, w))
                    any_seen = seen[0] if seen else None
                    for q in seen[1:]:
                        any_seen = ops.or_(any_seen, q)
                    flag = ops.and_(now, any_seen) if (gate and seen) else now
                    flag_exprs.append(ops.as_float(flag))
                    parts.append(SimpleNamespace(kind="ray", start=start,
                                                 beam=self._beam_pieces(ca, start.size1_out(0), wi)))
                else:
                    for j, (kind, i) in enumerate(slots):
                        exact = fn(f"smc_scan{wi}_{j}", [xs, ps],
                                   obstacle_window_features(ops, P, st, S, kind, i, w))
                        flag_exprs.append(ops.as_float(ops.and_(now, seen[j]) if gate else now))
                        parts.append(SimpleNamespace(kind="geo", exact=exact))
        ctrl_flag = ops.as_float(control_now(ops, P, st))
        pub_flag = ops.as_float(scan_publish_now(ops, P, st, S)) if S.avoidance else ca.SX(0)
        seen_f = [ops.as_float(q) for q in seen] or [ca.SX(0)]
        flags = fn("smc_flags", [xs, ps], [ctrl_flag, pub_flag] + flag_exprs + seen_f)

        # Combined features of this step's beams.
        fsym = ca.SX.sym("f", 4 * max(1, len(parts)))
        acc = None
        for q in range(len(parts)):
            acc = combine_features(ops, acc, tuple(fsym[4 * q + r] for r in range(4)))
        acc = acc if acc is not None else tuple(far4)

        # Finished scan -> its queue entries only (or, at other steps, the entries as they are).
        published = scan_publish(ops, P, st, S, acc) if S.avoidance else dict(st)
        pub_keys = changed(published)
        pub_fn = fn("smc_publish", [xs, ps, fsym], [published[k] for k in pub_keys] or [ca.SX(0)])
        pub_id = fn("smc_publish_id", [xs, ps, fsym], [st[k] for k in pub_keys] or [ca.SX(0)])

        # The law, on the state with the newly queued scan -> the entries it changes only.
        qsym = ca.SX.sym("q", max(1, len(pub_keys)))
        st_q = dict(st)
        st_q.update({k: qsym[i] for i, k in enumerate(pub_keys)})
        st_qo = odometry_publish(ops, P, st_q, S)  # the law reads odometry published at its instant
        ruled = control_event(ops, P, st_qo, S)
        law_keys = [k for k in L.state if ruled[k] is not st_qo[k]]
        law_fn = fn("smc_law", [xs, ps, qsym], [ruled[k] for k in law_keys])
        law_id = fn("smc_law_id", [xs, ps, qsym], [st_qo[k] for k in law_keys])

        # Far: the clearance is at least CLEARANCE_CAP, which is all a metric keeps of it.
        clr_exact = [fn(f"smc_clr{j}", [xs, ps], [obstacle_clearance(ops, P, st, kind, i, S)])
                     for j, (kind, i) in enumerate(slots)]

        # Everything else, and the new state, in one function.
        lsym = ca.SX.sym("l", len(law_keys))
        csym = ca.SX.sym("clr", max(1, n_slot))
        st_f = dict(st_q)
        st_f.update({k: lsym[i] for i, k in enumerate(law_keys)})
        st_f = scan_accumulate(ops, P, odometry_publish(ops, P, st_f, S), S, acc)
        st_f = plant_step(ops, P, st_f, S, clearances=[csym[j] for j in range(n_slot)])
        final = fn("smc_final", [xs, ps, fsym, qsym, lsym, csym], L.pack_state(st_f))
        dead = ops.or_(ops.or_(st["collided"] > 0.5, st["diverged"] > 0.5), st["kp"] * P.dtp >= P.t_stop)
        alive = fn("smc_alive", [xs, ps], [ops.as_float(ops.not_(dead))])
        return SimpleNamespace(alive=alive, flags=flags, n_flag=2 + len(flag_exprs), n_slot=n_slot, parts=parts,
                               publish=pub_fn, publish_id=pub_id, n_q=max(1, len(pub_keys)), law=law_fn,
                               law_id=law_id, n_l=len(law_keys), clearance=clr_exact,
                               near_idx=[L.si[f"near{j}"] for j in range(n_slot)], final=final)

    def _beam_pieces(self, ca, n_carry: int, wi: int):
        """The parts of one beam of a window, SX functions of its carry (:func:`~.model.raycast_start`): which
        obstacles it can meet (:func:`~.model.beam_may_hit`), the range on each, its own features given the
        nearest range (noise and the driver's test), how two beams' features merge, and the carry turned to
        the next beam (``moving``: the entries that change)."""
        S = self.layout.S
        ops = casadi_ops()
        c = ca.SX.sym("carry", n_carry)
        cl = [c[q] for q in range(n_carry)]
        rsym = ca.SX.sym("r")
        n_slot = S.n_box + S.n_circle
        turn = beam_turn(ops, cl, S)
        a4, f4 = ca.SX.sym("acc", 4), ca.SX.sym("f", 4)
        moving = [i for i in range(n_carry) if not ca.is_equal(turn[i], cl[i])]
        return SimpleNamespace(
            n_carry=n_carry, moving=moving, index={k: i for i, k in enumerate(carry_names(S))},
            hits=fn_sx(ca, f"smc_beamhit{wi}", [c], [ops.as_float(h) for h in beam_may_hit(ops, cl, S)]),
            casts=[fn_sx(ca, f"smc_cast{wi}_{q}", [c], [beam_obstacle_range(ops, cl, S, q)]) for q in range(n_slot)],
            turn=fn_sx(ca, f"smc_beamturn{wi}", [c], [turn[i] for i in moving]),
            own=fn_sx(ca, f"smc_beamown{wi}", [c, rsym], list(beam_own_features(ops, cl, S, rsym))),
            combine=fn_sx(ca, f"smc_combine{wi}", [a4, f4], list(combine_features(
                ops, tuple(a4[i] for i in range(4)), tuple(f4[i] for i in range(4))))))

    def _key(self) -> str:
        S = self.layout.S
        spec = repr(sorted(vars(S).items()))
        return hashlib.sha256((spec + _source_hash()).encode()).hexdigest()[:20]

    def _load_lanes(self, profile: bool = False):
        """The lane kernel (:mod:`.lanes`) of this structure: compiled once per machine, loaded once per process
        (``profile``: its build with stage timers, :func:`~.lanes.STAGES`)."""
        import ctypes

        key = "lanes_" + self._key() + f"_{LANES}" + ("_profile" if profile else "")
        with _lock:
            if key in _loaded:
                return _loaded[key]
            so = kernel_cache_dir() / f"smc_{key}.so"
            if not so.exists():
                import casadi as ca  # (only to generate the kernel: a process that loads one needs no casadi)

                g = self.stages(ca)

                def generate(tmp: Path) -> Path:
                    cfile = f"smc_{key}.c"
                    cg = ca.CodeGenerator(cfile, {"with_header": False})
                    fns = [g.alive, g.flags, g.publish_id, g.publish, g.final, *g.clearance]
                    if g.n_l:
                        fns += [g.law_id, g.law]
                    for part in g.parts:
                        if part.kind == "ray":
                            b = part.beam
                            fns += [part.start, b.hits, *b.casts, b.turn, b.own, b.combine]
                        else:
                            fns.append(part.exact)
                    for f in fns:
                        cg.add(f)
                    cg.generate(str(tmp) + os.sep)
                    _inline_helpers(tmp / cfile)
                    src = lane_source((tmp / cfile).read_text())
                    (tmp / cfile).write_text(src + driver_source(g, self.layout, self.layout.S.beam_slots))
                    return tmp / cfile

                flags = (*_CFLAGS, "-DSMC_PROFILE") if profile else _CFLAGS
                compile_cached(generate, so, flags, "the simulator kernel")
            lib = ctypes.CDLL(str(so))
            fn = lib.smc_lanes_run
            fn.argtypes = (ctypes.c_void_p, ctypes.c_long, ctypes.c_long, ctypes.c_long)
            fn.restype = ctypes.c_int
            _loaded[key] = (lib, fn)
            return lib, fn

    # -- running --------------------------------------------------------------
    def run(self, Z0, Pm, n_steps, *, progress=None, stop_groups=None, **_):
        """Advance the state columns ``Z0`` by at least ``n_steps`` physics steps.

        Steps past a scenario's duration are masked out of every metric.  With
        ``stop_groups`` see :func:`stop_decided_groups` (the same chunks as numpy's).

        Between chunks of ``chunk_steps`` steps the rollouts still running are
        packed into blocks of :data:`~.lanes.LANES` (a rollout that has ended, by
        a contact, divergence, its duration or a stopped candidate, then costs
        nothing) and the threads take the blocks a few at a time, longest first,
        each a call of the lane kernel without the GIL.  Each rollout is computed alone
        (lanes never mix): the packing changes the wall time only, never a number.
        """
        per_chunk = self.chunk_steps
        n_chunks = max(1, math.ceil(n_steps / per_chunk))
        R = Z0.shape[1]
        L = self.layout
        nS = L.n_state
        z = np.ascontiguousarray(np.vstack([Z0, Pm]).T)  # (R, n): one rollout per row
        n = z.shape[1]
        _, fn = self._lanes
        self.stopped = np.zeros(R, bool)
        self.raced = np.zeros(R, bool)
        dealt, lanes = None, None  # the blocks as dealt to the threads, and the row of each lane (-1: padding)
        for _ in range(n_chunks):
            if dealt is None or not _running(L, z[lanes[lanes >= 0]]).all():
                dealt, lanes = self._pack(z)  # (only when a rollout has ended: most chunks go on as they are)
            if dealt is None:
                break
            self._run_blocks(fn, dealt, per_chunk)
            real = lanes >= 0
            z[lanes[real]] = dealt.transpose(0, 2, 1).reshape(-1, n)[real]
            if progress is not None:
                progress(per_chunk)
            if stop_groups is not None:
                col = nS + L.pi["t_stop"]
                t_stop = z[:, col].copy()
                if stop_decided_groups(L, z[:, :nS].T, t_stop, stop_groups, self.stopped, self.raced):
                    z[:, col] = t_stop
                    dealt = None  # (stopped rows leave their blocks)
        return z[:, :nS].T.copy()

    def _pack(self, z):
        """The running rows of ``z`` as blocks, longest first (:meth:`_packing`), and the row of each lane in
        that order (-1: a padding lane, a copy of a running row marked as ended); ``(None, None)`` when no row
        runs."""
        L, W = self.layout, LANES
        rows = self._packing(z)
        n_blocks = -(-len(rows) // W)
        if not n_blocks:
            return None, None
        pad = np.concatenate([rows, np.full(n_blocks * W - len(rows), rows[-1])])
        blocks = z[pad].reshape(n_blocks, W, z.shape[1]).transpose(0, 2, 1).copy()
        blocks[-1, L.n_state + L.pi["t_stop"], len(rows) - (n_blocks - 1) * W:] = -1.0
        lanes = np.concatenate([rows, np.full(n_blocks * W - len(rows), -1)])
        return blocks, lanes  # (a copy: C-contiguous, as the kernel takes it)

    def stage_times(self) -> dict:
        """(The profiling build) the time-stamp ticks (or nanoseconds) spent in each stage of
        :data:`~.lanes.STAGES` since the last call, the whole steps, and the block-steps run; then reset."""
        import ctypes

        lib, _ = self._lanes
        out = (ctypes.c_double * (len(STAGES) + 2))()
        if not lib.smc_lanes_profile(out):
            raise RuntimeError("stage times need the profiling build: CasadiEngine(..., profile=True)")
        vals = list(out)
        return {"stages": dict(zip(STAGES, vals[:len(STAGES)])), "total": vals[-2], "block_steps": vals[-1]}

    def _packing(self, z):
        """The rows still running, in the order they fill the blocks: the most steps left first, so that rows
        with about as many steps left share a block (a block runs until its longest rollout ends) and the
        blocks come longest first."""
        L = self.layout
        nS = L.n_state
        rows = np.flatnonzero(_running(L, z))
        left = z[rows, nS + L.pi["t_stop"]] / z[rows, nS + L.pi["dtp"]] - z[rows, L.si["kp"]]
        return rows[np.argsort(-left, kind="stable")]

    def _run_blocks(self, fn, blocks: np.ndarray, n_steps: int, freeze: int = 1) -> None:
        """``n_steps`` physics steps of every block, in place.  On ``T`` threads each takes the next
        :data:`GRAIN` th of a thread's share of the blocks, in their order (longest first), whenever it is free:
        a thread whose blocks end early takes more, where a fixed share per thread left it waiting for the
        other (measured on the paper study's layouts, a CMA-ES population on two threads, alternating with the
        blocks dealt out in advance: 1.76-1.97 times one thread's speed, against 1.39-1.72).  ``freeze``: see
        :mod:`.lanes`."""
        n_blocks = blocks.shape[0]
        T = min(max(1, int(self.n_threads)), n_blocks)
        base = blocks.ctypes.data
        size = blocks[0].nbytes
        if T == 1:
            fn(base, n_blocks, n_steps, freeze)
            return
        grain = max(1, n_blocks // (T * GRAIN))
        starts = iter(range(0, n_blocks, grain))
        lock = threading.Lock()

        def take():
            while True:
                with lock:
                    s = next(starts, None)
                if s is None:
                    return
                fn(base + s * size, min(grain, n_blocks - s), n_steps, freeze)

        futs = [_threads(T - 1).submit(take) for _ in range(T - 1)]
        take()
        for f in futs:
            f.result()

    def run_traced(self, Z0, Pm, n_steps, every=None):
        """Like :meth:`run`, plus traces at the control instants (or every ``every`` steps).

        Every step of every rollout runs, as in the numpy engine (a rollout that
        has ended changes no metric, but its clock goes on); the lane kernel
        advances the blocks from one sampled step to the next, and the states
        before and after each sampled step are copied out."""
        L = self.layout
        nS = L.n_state
        W = LANES
        every = _trace_every(L, Pm, every)
        R = Z0.shape[1]
        z = np.vstack([np.asarray(Z0, dtype=float), Pm]).T
        n = z.shape[1]
        n_blocks = -(-R // W)
        pad = np.concatenate([np.arange(R), np.full(n_blocks * W - R, R - 1)])
        blocks = np.ascontiguousarray(z[pad].reshape(n_blocks, W, n).transpose(0, 2, 1))
        _, fn = self._lanes

        def state():
            return blocks[:, :nS, :].transpose(1, 0, 2).reshape(nS, n_blocks * W)[:, :R].copy()

        befores, afters = [], []
        k = 0
        while k < n_steps:
            befores.append(state())
            self._run_blocks(fn, blocks, 1, freeze=0)
            afters.append(state())
            step = min(every - 1, n_steps - k - 1)
            if step > 0:
                self._run_blocks(fn, blocks, step, freeze=0)
            k += every
        return state(), _trace_rows(L, Pm, befores, afters)
