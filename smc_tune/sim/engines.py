"""Two engines that run :func:`~smc_tune.sim.model.physics_step` over many rollouts.

Both evaluate the same model functions (written once against an ``ops``
back-end, :mod:`smc_tune.model.ops`), with every realism option, and agree to
the last bit (``tests/test_sim.py``).

* :class:`NumpyEngine` evaluates one physics step on arrays of rollouts per
  Python iteration (the control law only where some rollout is at a control
  instant).  It is the reference.
* :class:`CasadiEngine` turns a chunk of steps into a CasADi graph, generates C,
  compiles it once with the system C compiler (cached on disk) and maps it over
  rollouts on several threads; traces come from a one-step kernel.
"""

from __future__ import annotations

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

from ..model.controller import BIG_RANGE
from ..model.lidar import combine_features
from ..model.ops import NP, casadi_ops
from .lanes import LANES, driver_source, lane_source
from .model import (
    CLEARANCE_CAP,
    FAR_FEATURES,
    TRACE_KEYS,
    Layout,
    control_event,
    control_now,
    in_wedge,
    obstacle_clearance,
    obstacle_seen,
    obstacle_slots,
    obstacle_window_features,
    odometry_publish,
    physics_step,
    plant_step,
    _carry_names,
    beam_hit,
    beam_may_hit,
    beam_own_features,
    beam_obstacle_range,
    beam_turn,
    raycast_start,
    rolling_window,
    scan_accumulate,
    scan_now,
    scan_publish,
    scan_publish_now,
    trace_row,
)

__all__ = ["NumpyEngine", "CasadiEngine", "StopRule", "kernel_cache_dir"]

#: Physics steps advanced per call of the compiled kernel, and per iteration of its loop.
CHUNK_STEPS = 500
UNROLL = 10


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


def _running(layout, z) -> np.ndarray:
    """(R,) whether each row of ``z`` (state then parameters) is still running: the kernel's ``alive``."""
    si, pi, nS = layout.si, layout.pi, layout.n_state
    dead = (z[:, si["collided"]] > 0.5) | (z[:, si["diverged"]] > 0.5)
    dead |= z[:, si["kp"]] * z[:, nS + pi["dtp"]] >= z[:, nS + pi["t_stop"]]
    return ~dead


def balanced_order(alive) -> np.ndarray:
    """A row order in which every contiguous block holds its share of the running rows.

    The running rows are spaced evenly over the order, and so are the others
    (each keeps its relative order), so any block of the order (however the
    threads split it) holds a proportional number of each, within one or two.
    """
    alive = np.asarray(alive, bool)
    key = np.empty(len(alive))
    for mask in (alive, ~alive):
        n = int(mask.sum())
        key[mask] = (np.arange(n) + 0.5) / max(n, 1)
    return np.argsort(key, kind="stable")


# ---------------------------------------------------------------------------
# Compiled engine
# ---------------------------------------------------------------------------

_SOURCES = ("model/ops.py", "model/rng.py", "model/controller.py", "model/robot.py", "model/plant.py",
            "model/geometry.py", "model/lidar.py", "sim/model.py",
            "sim/engines.py", "sim/lanes.py")
_CFLAGS = ("-O3", "-march=native", "-ffp-contract=off", "-fno-math-errno", "-fno-trapping-math", "-fPIC",
           "-shared")  # no FMA contraction: the same IEEE arithmetic as numpy, to the last bit
_lock = threading.Lock()
_loaded: dict = {}


def kernel_cache_dir() -> Path:
    """Where compiled kernels are kept (``$SMC_TUNE_CACHE`` or the XDG cache)."""
    env = os.environ.get("SMC_TUNE_CACHE")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "smc_tune" / "kernels"


def _source_hash() -> str:
    import casadi

    h = hashlib.sha256()
    root = Path(__file__).resolve().parent.parent
    for rel in _SOURCES:
        h.update((root / rel).read_bytes())
    h.update(casadi.__version__.encode())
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
    """Rollouts compiled to C through CasADi, mapped over threads."""

    name = "casadi"

    def __init__(self, layout: Layout, n_threads: int = 2, chunk_steps: int = CHUNK_STEPS):
        self.layout = layout
        self.n_threads = max(1, int(n_threads))
        self.chunk_steps = int(chunk_steps)
        self.unroll = UNROLL if self.chunk_steps % UNROLL == 0 else 1
        if self.chunk_steps > 1:
            self._lanes = self._load_lanes()
        else:
            self._chunk = self._load()
        self._mapped: dict = {}

    # -- building -------------------------------------------------------------
    def _build_chunk(self, ca):
        """The kernel: ``CHUNK_STEPS`` physics steps of the closed loop, composed of :meth:`stages`."""
        g = self.stages(ca)
        L = self.layout
        nS, nP = L.n_state, L.n_params
        n_flag, n_slot = g.n_flag, g.n_slot
        z1 = ca.MX.sym("z1", nS)
        p = ca.MX.sym("p", nP)
        zs = z1
        fl = g.flags(zs, p)
        feats = []
        for kind, sw in g.parts:
            q = 2 + len(feats)
            if kind == "ray":
                feats.append(sw(fl[q], zs, p, fl[n_flag:n_flag + max(1, n_slot)]))
            else:
                feats.append(sw(fl[q], zs, p))
        fv = ca.vertcat(*feats) if feats else ca.MX.zeros(4)
        qv = g.publish(fl[1], zs, p, fv)
        lv = g.law(fl[0], zs, p, qv)
        clr = [sw(zs[g.near_idx[j]], zs, p) for j, sw in enumerate(g.clearance)]
        zs = g.final(zs, p, fv, qv, lv, ca.vertcat(*clr) if clr else ca.MX.zeros(1))
        one = ca.Function("smc_one", [z1, p], [zs])
        if self.chunk_steps > 1:
            # A rollout that touched an obstacle, diverged or ended is frozen: its metrics are final, so
            # its steps are skipped.  (The one-step kernel of the traces runs every step, as numpy does.)
            alive = g.alive
            ident = ca.Function("smc_frozen", [z1, p], [z1])
            one_sw = ca.Function.conditional("smc_onesw", [ident], one)
        z = ca.MX.sym("z", nS + nP)
        zs, pp = z[:nS], z[nS:]
        for _ in range(self.unroll):
            zs = one_sw(alive(zs, pp), zs, pp) if self.chunk_steps > 1 else one(zs, pp)
        step = ca.Function("smc_steps", [z], [ca.vertcat(zs, pp)])
        n = self.chunk_steps // self.unroll
        return step.fold(n) if n > 1 else step

    def stages(self, ca):
        """The parts of one physics step, each a CasADi function, as :meth:`_build_chunk` calls them.

        The expensive parts sit behind switches (compiled to ``if``): the law
        runs only at control instants, a finished scan is queued only when one
        is finished; an obstacle's exact LiDAR features are computed only when
        this step takes beams, the obstacle is within the release distance of
        the sensor (plus the noise bound) and, for a rolling scan, inside the
        wedge of this step's beams; its exact clearance only when the bounding
        circles are closer than :data:`CLEARANCE_CAP`.  Skipped work cannot
        change a decision or a reported number.  Each switched part returns
        only the entries it changes; one function assembles the new state.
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
            return ca.Function(name, ins, [ca.vertcat(*outs)])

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
        parts, flag_exprs, ray_exact, lane_parts = [], [], [], []
        if S.avoidance and slots:  # without obstacles every beam misses: the features are constant
            for wi, w in enumerate(windows):
                if S.raycast:
                    sflags = ca.SX.sym("seen", max(1, n_slot))
                    use = [sflags[q] > 0.5 for q in range(n_slot)] if gate else [True] * n_slot
                    start = fn(f"smc_raystart{wi}", [xs, ps, sflags], raycast_start(ops, P, st, S, use, w))
                    pieces = self._beam_pieces(ca, start.size1_out(0), wi)
                    beams = self._beam(ca, pieces, wi).fold(S.beam_slots)  # a loop in C, one beam per iteration
                    mz, mp, ms = ca.MX.sym("z", nS), ca.MX.sym("p", nP), ca.MX.sym("s", max(1, n_slot))
                    exact = ca.Function(f"smc_ray{wi}", [mz, mp, ms], [beams(start(mz, mp, ms))[:4]])
                    far_r = fn(f"smc_rayfar{wi}", [xs, ps, sflags], far4)
                    any_seen = seen[0] if seen else None
                    for q in seen[1:]:
                        any_seen = ops.or_(any_seen, q)
                    flag = ops.and_(now, any_seen) if (gate and seen) else now
                    flag_exprs.append(ops.as_float(flag))
                    parts.append(("ray", ca.Function.conditional(f"smc_raysw{wi}", [far_r], exact)))
                    ray_exact.append(exact)
                    lane_parts.append(SimpleNamespace(kind="ray", start=start, beam=pieces))
                else:
                    far = fn(f"smc_far{wi}", [xs, ps], far4)
                    for j, (kind, i) in enumerate(slots):
                        exact = fn(f"smc_scan{wi}_{j}", [xs, ps],
                                   obstacle_window_features(ops, P, st, S, kind, i, w))
                        flag_exprs.append(ops.as_float(ops.and_(now, seen[j]) if gate else now))
                        parts.append(("geo", ca.Function.conditional(f"smc_scansw{wi}_{j}", [far], exact)))
                        ray_exact.append(exact)
                        lane_parts.append(SimpleNamespace(kind="geo", exact=exact))
        ctrl_flag = ops.as_float(control_now(ops, P, st))
        pub_flag = ops.as_float(scan_publish_now(ops, P, st, S)) if S.avoidance else ca.SX(0)
        seen_f = [ops.as_float(q) for q in seen] or [ca.SX(0)]
        flags = fn("smc_flags", [xs, ps], [ctrl_flag, pub_flag] + flag_exprs + seen_f)
        n_flag = 2 + len(flag_exprs)

        # Combined features of this step's beams.
        fsym = ca.SX.sym("f", 4 * max(1, len(parts)))
        acc = None
        for q in range(len(parts)):
            acc = combine_features(ops, acc, tuple(fsym[4 * q + r] for r in range(4)))
        acc = acc if acc is not None else tuple(far4)

        # Finished scan -> its queue entries only.
        published = scan_publish(ops, P, st, S, acc) if S.avoidance else dict(st)
        pub_keys = changed(published)
        pub_fn = fn("smc_publish", [xs, ps, fsym], [published[k] for k in pub_keys] or [ca.SX(0)])
        pub_id = fn("smc_publish_id", [xs, ps, fsym], [st[k] for k in pub_keys] or [ca.SX(0)])
        pub_sw = ca.Function.conditional("smc_publishsw", [pub_id], pub_fn)

        # The law, on the state with the newly queued scan -> the entries it changes only.
        qsym = ca.SX.sym("q", max(1, len(pub_keys)))
        st_q = dict(st)
        st_q.update({k: qsym[i] for i, k in enumerate(pub_keys)})
        st_qo = odometry_publish(ops, P, st_q, S)  # the law reads odometry published at its instant
        ruled = control_event(ops, P, st_qo, S)
        law_keys = [k for k in L.state if ruled[k] is not st_qo[k]]
        law_fn = fn("smc_law", [xs, ps, qsym], [ruled[k] for k in law_keys])
        law_id = fn("smc_law_id", [xs, ps, qsym], [st_qo[k] for k in law_keys])
        law_sw = ca.Function.conditional("smc_lawsw", [law_id], law_fn)

        clr_sw, clr_exact = [], []
        for j, (kind, i) in enumerate(slots):
            c_exact = fn(f"smc_clr{j}", [xs, ps], [obstacle_clearance(ops, P, st, kind, i, S)])
            # Far: the clearance is at least CLEARANCE_CAP, which is all a metric keeps of it.
            c_far = fn(f"smc_clrfar{j}", [xs, ps], [ca.SX(CLEARANCE_CAP)])
            clr_sw.append(ca.Function.conditional(f"smc_clrsw{j}", [c_far], c_exact))
            clr_exact.append(c_exact)

        # Everything else, and the new state, in one function.
        lsym = ca.SX.sym("l", len(law_keys))
        csym = ca.SX.sym("clr", max(1, n_slot))
        st_f = dict(st_q)
        st_f.update({k: lsym[i] for i, k in enumerate(law_keys)})
        st_f = scan_accumulate(ops, P, odometry_publish(ops, P, st_f, S), S, acc)
        st_f = plant_step(ops, P, st_f, S, clearances=[csym[j] for j in range(n_slot)])
        final = fn("smc_final", [xs, ps, fsym, qsym, lsym, csym], L.pack_state(st_f))
        near_idx = [L.si[f"near{j}"] for j in range(n_slot)]
        dead = ops.or_(ops.or_(st["collided"] > 0.5, st["diverged"] > 0.5), st["kp"] * P.dtp >= P.t_stop)
        alive = fn("smc_alive", [xs, ps], [ops.as_float(ops.not_(dead))])
        return SimpleNamespace(flags=flags, n_flag=n_flag, n_slot=n_slot, parts=parts, publish=pub_sw, alive=alive,
                               lane_parts=lane_parts, n_q=max(1, len(pub_keys)), n_l=len(law_keys),
                               publish_exact=pub_fn, publish_id=pub_id, law=law_sw, law_exact=law_fn, law_id=law_id, clearance=clr_sw,
                               clearance_exact=clr_exact, final=final, near_idx=near_idx, ray_exact=ray_exact)

    def _beam_pieces(self, ca, n_carry: int, wi: int):
        """The parts of one beam of a window, each an SX function of the carry: which obstacles it can meet
        (:func:`~.model.beam_may_hit`), the range on each, and the carry passed on after a hit (noise and
        features, :func:`~.model.beam_hit`) or after a miss (:func:`~.model.beam_turn`)."""
        S = self.layout.S
        ops = casadi_ops()
        c = ca.SX.sym("carry", n_carry)
        cl = [c[q] for q in range(n_carry)]
        rsym = ca.SX.sym("r")
        n_slot = S.n_box + S.n_circle
        turn, hit = beam_turn(ops, cl, S), beam_hit(ops, cl, S, rsym)
        a4, f4 = ca.SX.sym("acc", 4), ca.SX.sym("f", 4)
        moving = [i for i in range(n_carry) if not (ca.is_equal(turn[i], cl[i]) and ca.is_equal(hit[i], cl[i]))]
        return SimpleNamespace(
            n_carry=n_carry,
            hits=ca.Function(f"smc_beamhit{wi}", [c], [ca.vertcat(*[ops.as_float(h) for h in beam_may_hit(ops, cl, S)])]),
            casts=[ca.Function(f"smc_cast{wi}_{q}", [c], [beam_obstacle_range(ops, cl, S, q)]) for q in range(n_slot)],
            turn=ca.Function(f"smc_beamturn{wi}", [c, rsym], [ca.vertcat(*turn)]),
            hit=ca.Function(f"smc_beamfeat{wi}", [c, rsym], [ca.vertcat(*hit)]),
            # (the lane kernel's: only the entries a beam changes, at the positions ``moving``)
            moving=moving,
            turn_moving=ca.Function(f"smc_beamturnm{wi}", [c, rsym], [ca.vertcat(*[turn[i] for i in moving])]),
            hit_moving=ca.Function(f"smc_beamfeatm{wi}", [c, rsym], [ca.vertcat(*[hit[i] for i in moving])]),
            own=ca.Function(f"smc_beamown{wi}", [c, rsym], [ca.vertcat(*beam_own_features(ops, cl, S, rsym))]),
            combine=ca.Function(f"smc_combine{wi}", [a4, f4], [ca.vertcat(*combine_features(
                ops, tuple(a4[i] for i in range(4)), tuple(f4[i] for i in range(4))))]),
            index={k: i for i, k in enumerate(_carry_names(S))})

    def _beam(self, ca, pieces, wi: int):
        """One beam of a window (carry -> carry), cast only where it can hit.

        Each obstacle is cast only if the beam can meet its bounding circle
        (:func:`~.model.beam_may_hit`), and the noise and features are computed
        only for a beam that hit something: a miss leaves the features as they
        are (:func:`~.model.beam_turn`).  The same numbers as
        :func:`~.model.raycast_beam`, which casts every obstacle and draws every
        beam's noise.
        """
        c = ca.SX.sym("carry", pieces.n_carry)
        miss = ca.Function(f"smc_beammiss{wi}", [c], [ca.SX(BIG_RANGE)])
        casts = [ca.Function.conditional(f"smc_castsw{wi}_{q}", [miss], f) for q, f in enumerate(pieces.casts)]
        advance = ca.Function.conditional(f"smc_beamadv{wi}", [pieces.turn], pieces.hit)
        m = ca.MX.sym("carry", pieces.n_carry)
        h = pieces.hits(m)
        r = None
        for q, sw in enumerate(casts):
            rq = sw(h[q], m)
            r = rq if r is None else ca.fmin(r, rq)
        return ca.Function(f"smc_beam{wi}", [m], [advance(r < BIG_RANGE, m, r)])

    def _key(self) -> str:
        S = self.layout.S
        spec = repr(sorted(vars(S).items())) + f"{self.chunk_steps}/{self.unroll}"
        return hashlib.sha256((spec + _source_hash()).encode()).hexdigest()[:20]

    def _load(self):
        import casadi as ca

        key = self._key()
        with _lock:
            if key in _loaded:
                return _loaded[key]
            so = kernel_cache_dir() / f"smc_{key}.so"
            if not so.exists():
                chunk = self._build_chunk(ca)
                name = f"smc_{key}"
                z = ca.MX.sym("z", chunk.size1_in(0))
                wrapped = ca.Function(name, [z], [chunk(z)])
                def generate(tmp: Path) -> Path:
                    cfile = f"{name}.c"
                    cg = ca.CodeGenerator(cfile, {"with_header": False})
                    cg.add(wrapped)
                    cg.generate(str(tmp) + os.sep)
                    _inline_helpers(tmp / cfile)
                    return tmp / cfile

                compile_cached(generate, so, _CFLAGS, "the simulator kernel")
            fn = ca.external(f"smc_{key}", str(so))
            _loaded[key] = fn
            return fn

    def _load_lanes(self):
        """The lane kernel (:mod:`.lanes`) of this structure: compiled once per machine, loaded once per process."""
        import ctypes

        import casadi as ca

        key = "lanes_" + self._key() + f"_{LANES}"
        with _lock:
            if key in _loaded:
                return _loaded[key]
            so = kernel_cache_dir() / f"smc_{key}.so"
            if not so.exists():
                g = self.stages(ca)

                def generate(tmp: Path) -> Path:
                    cfile = f"smc_{key}.c"
                    cg = ca.CodeGenerator(cfile, {"with_header": False})
                    fns = [g.alive, g.flags, g.publish_id, g.publish_exact, g.final, *g.clearance_exact]
                    if g.n_l:
                        fns += [g.law_id, g.law_exact]
                    for part in g.lane_parts:
                        if part.kind == "ray":
                            b = part.beam
                            fns += [part.start, b.hits, *b.casts, b.turn_moving, b.own, b.combine]
                        else:
                            fns.append(part.exact)
                    for f in fns:
                        cg.add(f)
                    cg.generate(str(tmp) + os.sep)
                    _inline_helpers(tmp / cfile)
                    src = lane_source((tmp / cfile).read_text())
                    (tmp / cfile).write_text(src + driver_source(g, self.layout, self.layout.S.beam_slots))
                    return tmp / cfile

                compile_cached(generate, so, _CFLAGS, "the simulator kernel")
            lib = ctypes.CDLL(str(so))
            fn = lib.smc_lanes_run
            fn.argtypes = (ctypes.c_void_p, ctypes.c_long, ctypes.c_long)
            fn.restype = ctypes.c_int
            _loaded[key] = (lib, fn)
            return lib, fn

    # -- running --------------------------------------------------------------
    def _mapped_fn(self, R: int):
        n = min(max(1, int(self.n_threads)), R)
        fn = self._mapped.get((R, n))
        if fn is None:
            fn = self._chunk if R == 1 else self._chunk.map(R, "thread", n)
            self._mapped[(R, n)] = fn
        return fn

    def run(self, Z0, Pm, n_steps, *, progress=None, stop_groups=None, **_):
        """Advance the state columns ``Z0`` by at least ``n_steps`` physics steps.

        Steps past a scenario's duration are masked out of every metric.  With
        ``stop_groups`` see :func:`stop_decided_groups` (the same chunks as numpy's).

        Between chunks of ``chunk_steps`` steps the rollouts still running are
        packed into blocks of :data:`~.lanes.LANES` (a rollout that has ended, by
        a contact, divergence, its duration or a stopped candidate, then costs
        nothing) and the blocks are shared out evenly over the threads, each a
        call of the lane kernel without the GIL.  Each rollout is computed alone
        (lanes never mix): the packing changes the wall time only, never a number.
        """
        per_chunk = self.chunk_steps
        n_chunks = max(1, math.ceil(n_steps / per_chunk))
        R = Z0.shape[1]
        L = self.layout
        nS = L.n_state
        W = LANES
        z = np.ascontiguousarray(np.vstack([Z0, Pm]).T)  # (R, n): one rollout per row
        n = z.shape[1]
        _, fn = self._lanes
        self.stopped = np.zeros(R, bool)
        self.raced = np.zeros(R, bool)
        for _ in range(n_chunks):
            rows, order = self._packing(z)
            n_blocks = -(-len(rows) // W)
            if n_blocks:
                pad = np.concatenate([rows, np.full(n_blocks * W - len(rows), rows[-1])])
                blocks = np.ascontiguousarray(z[pad].reshape(n_blocks, W, n).transpose(0, 2, 1))
                blocks[-1, nS + L.pi["t_stop"], len(rows) - (n_blocks - 1) * W:] = -1.0  # (padding: ended)
                dealt = np.ascontiguousarray(blocks[order])
                self._run_blocks(fn, dealt, per_chunk)
                blocks[order] = dealt
                z[rows] = blocks.transpose(0, 2, 1).reshape(n_blocks * W, n)[:len(rows)]
            if progress is not None:
                progress(per_chunk)
            if stop_groups is not None:
                col = nS + L.pi["t_stop"]
                t_stop = z[:, col].copy()
                if stop_decided_groups(L, z[:, :nS].T, t_stop, stop_groups, self.stopped, self.raced):
                    z[:, col] = t_stop
            if not n_blocks:
                break
        return z[:, :nS].T.copy()

    def _packing(self, z):
        """The rows still running, in the order they fill the blocks, and the order of the blocks over the threads.

        Rows with about as many steps left share a block (a block runs until its longest rollout ends), and
        the blocks, longest first, are dealt to the threads in turn, so that each thread's share of the
        work is about the same; each thread's blocks are contiguous in the returned order."""
        L = self.layout
        nS = L.n_state
        rows = np.flatnonzero(_running(L, z))
        left = z[rows, nS + L.pi["t_stop"]] / z[rows, nS + L.pi["dtp"]] - z[rows, L.si["kp"]]
        rows = rows[np.argsort(-left, kind="stable")]
        n_blocks = -(-len(rows) // LANES)
        T = min(max(1, int(self.n_threads)), max(1, n_blocks))
        order = np.concatenate([np.arange(t, n_blocks, T) for t in range(T)]) if n_blocks else np.arange(0)
        return rows, order

    def _run_blocks(self, fn, blocks: np.ndarray, n_steps: int) -> None:
        """``n_steps`` physics steps of every block, in place; dealt as :meth:`_packing` orders them, thread
        ``t`` takes the ``t``-th contiguous share."""
        n_blocks = blocks.shape[0]
        T = min(max(1, int(self.n_threads)), n_blocks)
        base = blocks.ctypes.data
        size = blocks[0].nbytes
        counts = [len(range(t, n_blocks, T)) for t in range(T)]
        starts = np.concatenate([[0], np.cumsum(counts)]).astype(int)
        if T == 1:
            fn(base, n_blocks, n_steps)
        else:
            pool = _threads(T - 1)
            futs = [pool.submit(fn, base + int(starts[t]) * size, counts[t], n_steps) for t in range(1, T)]
            fn(base, counts[0], n_steps)
            for f in futs:
                f.result()

    def run_traced(self, Z0, Pm, n_steps, every=None):
        """Like :meth:`run` (with a one-step kernel), plus traces at the control instants.

        Two buffers bound once, ``a -> b`` and ``b -> a``, alternate: a step costs
        one call, and only the sampled steps are copied out."""
        R = Z0.shape[1]
        nS = self.layout.n_state
        every = _trace_every(self.layout, Pm, every)
        fn = self._mapped_fn(R)
        a = np.ascontiguousarray(np.vstack([np.asarray(Z0, dtype=float), Pm]).T)
        b = np.empty_like(a)
        runs = []
        for src, dst in ((a, b), (b, a)):
            buf, run = fn.buffer()
            buf.set_arg(0, memoryview(src))
            buf.set_res(0, memoryview(dst))
            runs.append((buf, run, src, dst))  # (the buffer object keeps the bindings alive)
        befores, afters = [], []
        for k in range(n_steps):
            _, run, src, dst = runs[k % 2]
            run()
            if k % every == 0:
                befores.append(src[:, :nS].T.copy())
                afters.append(dst[:, :nS].T.copy())
        last = runs[(n_steps - 1) % 2][3] if n_steps else a
        return last[:, :nS].T.copy(), _trace_rows(self.layout, Pm, befores, afters)
