"""Two engines that run :func:`~smc_tune.sim.model.control_step` over many rollouts.

* :class:`NumpyEngine` evaluates the step on arrays of rollouts, one Python
  iteration per control period.  It is the reference: it can cast every LiDAR
  beam (with range noise) and record traces.
* :class:`CasadiEngine` turns the same step into a CasADi graph, generates C,
  compiles it once with the system C compiler (cached on disk) and maps it
  over rollouts on several threads.  It uses the exact geometric LiDAR query.
"""

from __future__ import annotations

import hashlib
import math
import os
import shutil
import subprocess
import tempfile
import threading
from pathlib import Path

import numpy as np

from ..controller import scan_features
from ..lidar import raycast, sensor_pose
from ..ops import NP
from .model import (CLEARANCE_CAP, FAR_FEATURES, Layout, control_step,
                    core_step, obstacle_clearance, obstacle_features, obstacle_seen, obstacle_slots,
                    scan_step)

__all__ = ["NumpyEngine", "CasadiEngine", "kernel_cache_dir"]

#: Periods (scans) advanced per call of the compiled kernel.
CHUNK_PERIODS = 50


class NumpyEngine:
    """Vectorised numpy rollouts (reference engine)."""

    name = "numpy"

    def __init__(self, layout: Layout, lidar: str = "geometric"):
        self.layout = layout
        self.lidar = lidar

    def run(self, Z0, Pm, n_steps, *, cfg, scenarios, scen_index, noise_seed=0, traces=False):
        """Advance the state columns ``Z0`` by ``n_steps`` control periods.

        Returns the final state (and, with ``traces``, a dict of (n_steps, R) arrays).
        """
        L, S = self.layout, self.layout.S
        P = L.unpack_params(Pm)
        st = L.unpack_state(np.array(Z0, dtype=float))
        trace = {} if traces else None
        n_sub = S.steps_per_scan
        rngs = [np.random.default_rng([int(noise_seed), m]) for m in range(len(scenarios))]
        groups = [np.flatnonzero(scen_index == m) for m in range(len(scenarios))]
        feat = None
        with np.errstate(all="ignore"):
            for k in range(n_steps):
                if k % n_sub == 0:
                    if self.lidar == "raycast" and S.avoidance:
                        feat = self._raycast_features(st, P, cfg, scenarios, groups, rngs)
                    else:
                        feat = scan_step(NP, P, st, S)
                st = control_step(NP, P, st, feat, S, trace)
        Z = np.array(L.pack_state(st))
        if traces:
            return Z, {k: np.array(v) for k, v in trace.items()}
        return Z

    @staticmethod
    def _raycast_features(st, P, cfg, scenarios, groups, rngs):
        lid = cfg.lidar
        sx, sy = sensor_pose(st["x"], st["y"], st["c"], st["s"], P.lidar_off)
        psi = np.arctan2(st["s"], st["c"])
        R = st["x"].shape[0]
        d = np.empty(R)
        th = np.empty(R)
        inv = np.empty(R)
        for m, rows in enumerate(groups):
            if rows.size == 0:
                continue
            noise = None
            if lid.noise_sigma > 0:
                # One draw per scenario and scan, shared by every gain vector
                # (common random numbers: candidates are compared on equal terms).
                noise = lid.noise_sigma * rngs[m].standard_normal(lid.n_beams)[None, :]
            ranges = raycast(sx[rows], sy[rows], psi[rows], scenarios[m].obstacle_list(), lid, noise)
            d[rows], th[rows], inv[rows] = scan_features(
                ranges, cfg.controller.avoidance, angle_increment=math.radians(lid.angle_increment_deg),
                range_min=lid.range_min, range_max=lid.range_max)
        return d, th, inv


# ---------------------------------------------------------------------------
# Compiled engine
# ---------------------------------------------------------------------------

_SOURCES = ("ops.py", "controller.py", "robot.py", "geometry.py", "lidar.py", "sim/model.py",
            "sim/engines.py")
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

    def __init__(self, layout: Layout, n_threads: int = 2):
        self.layout = layout
        self.n_threads = max(1, int(n_threads))
        self._chunk = self._load()
        self._mapped: dict = {}

    # -- building -------------------------------------------------------------
    def _build_chunk(self, ca):
        """The kernel: ``CHUNK_PERIODS`` scan periods of the closed loop.

        Per-obstacle work sits behind switches (compiled to ``if``): the exact
        LiDAR features of an obstacle only when it is within the release
        distance of the sensor, its exact clearance only when the bounding
        circles are closer than :data:`CLEARANCE_CAP`.  Skipped work cannot
        change a decision or a reported number (see :mod:`.model`).
        """
        from ..ops import casadi_ops

        L, S = self.layout, self.layout.S
        ops = casadi_ops()
        nS, nP = L.n_state, L.n_params
        xs, ps = ca.SX.sym("x", nS), ca.SX.sym("p", nP)
        st = {n: xs[i] for i, n in enumerate(L.state)}
        P = L.unpack_params([ps[i] for i in range(nP)])
        slots = obstacle_slots(S)
        fsym = ca.SX.sym("f", 4 * len(slots))

        def fn(name, ins, outs):
            return ca.Function(name, ins, [ca.vertcat(*outs)])

        per_obs = [tuple(fsym[4 * j + q] for q in range(4)) for j in range(len(slots))]
        comb = fn("smc_features", [fsym, ps], scan_step(ops, P, st, S, per_obstacle=per_obs))
        scan_sw, clr_sw = [], []
        for j, (kind, i) in enumerate(slots):
            exact = fn(f"smc_scan{j}", [xs, ps], obstacle_features(ops, P, st, kind, i))
            if S.invalid == "ignore":
                far = fn(f"smc_scanfar{j}", [xs, ps], [ca.SX(v) for v in FAR_FEATURES])
                exact = ca.Function.conditional(f"smc_scansw{j}", [far], exact)
            scan_sw.append(exact)
            c_exact = fn(f"smc_clr{j}", [xs, ps], [obstacle_clearance(ops, P, st, kind, i, S)])
            # Far: the clearance is at least CLEARANCE_CAP, which is all a metric keeps of it.
            c_far = fn(f"smc_clrfar{j}", [xs, ps], [ca.SX(CLEARANCE_CAP)])
            clr_sw.append(ca.Function.conditional(f"smc_clrsw{j}", [c_far], c_exact))
        seen = fn("smc_seen", [xs, ps], [ops.as_float(obstacle_seen(ops, P, st, k, i)) for k, i in slots]
                  or [ca.SX(0)])
        feat_sym = ca.SX.sym("feat", 3)
        csym = ca.SX.sym("clr", len(slots))
        new, _ = core_step(ops, P, st, tuple(feat_sym[q] for q in range(3)), S,
                           clearances=[csym[j] for j in range(len(slots))])
        core = ca.Function("smc_core", [xs, ps, feat_sym, csym], [ca.vertcat(*L.pack_state(new))])
        near_idx = [L.si[f"near{j}"] for j in range(len(slots))]

        z = ca.MX.sym("z", nS + nP)
        zs, p = z[:nS], z[nS:]
        if S.avoidance and slots:
            flags = seen(zs, p)
            feats = []
            for j, sw in enumerate(scan_sw):
                feats.append(sw(flags[j], zs, p) if S.invalid == "ignore" else sw(zs, p))
            feat = comb(ca.vertcat(*feats), p)
        else:
            feat = comb(ca.MX.zeros(4 * len(slots)), p)
        for _ in range(S.steps_per_scan):
            # Exact clearance only for the slots flagged near at this pose.
            clr = [sw(zs[near_idx[j]], zs, p) for j, sw in enumerate(clr_sw)]
            zs = core(zs, p, feat, ca.vertcat(*clr) if clr else ca.MX(0, 1))
        period = ca.Function("smc_period", [z], [ca.vertcat(zs, p)])
        return period.fold(CHUNK_PERIODS)

    def _key(self) -> str:
        S = self.layout.S
        spec = repr(sorted(vars(S).items())) + str(CHUNK_PERIODS)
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

    # -- running --------------------------------------------------------------
    def _mapped_fn(self, R: int):
        fn = self._mapped.get(R)
        if fn is None:
            fn = self._chunk if R == 1 else self._chunk.map(R, "thread", min(self.n_threads, R))
            self._mapped[R] = fn
        return fn

    def run(self, Z0, Pm, n_steps, *, progress=None, **_):
        """Advance the state columns ``Z0`` by at least ``n_steps`` periods.

        Steps past a scenario's duration are masked out of every metric.
        """
        S = self.layout.S
        per_chunk = CHUNK_PERIODS * S.steps_per_scan
        n_chunks = max(1, math.ceil(n_steps / per_chunk))
        R = Z0.shape[1]
        # Zero-copy evaluation: CasADi's (n_z x R) column-major matrix is numpy's
        # C-ordered (R, n_z) array, one rollout per row.  (Converting numpy arrays
        # to DM and back would cost more than the simulation itself.)
        z = np.ascontiguousarray(np.vstack([Z0, Pm]).T)
        out = np.empty_like(z)
        buf, run = self._mapped_fn(R).buffer()
        for _ in range(n_chunks):
            buf.set_arg(0, memoryview(z))
            buf.set_res(0, memoryview(out))
            run()
            z, out = out, z
            if progress is not None:
                progress(per_chunk)
        return z[:, : self.layout.n_state].T.copy()
