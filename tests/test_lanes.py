"""The lane kernel (smc_tune.sim.lanes): CasADi's scalar C rewritten as vector operations, checked operation by
operation against CasADi's own evaluation of the same function, and the engine's batches against the numpy
engine and against rollouts one at a time."""

import ctypes
import math

import casadi as ca
import numpy as np
import pytest

from smc_tune.model.plant import load_lidar, load_profile
from smc_tune.runtime.records import AvoidanceSettings, ControllerSettings
from smc_tune.sim import METRICS, SimConfig, Simulator, simulate
from smc_tune.sim.engines import _CFLAGS, _inline_helpers, compile_cached
from smc_tune.sim.lanes import LANES, lane_source

from test_sim import _early, _short

G = np.array([[1.0, 0.5, 1e-6, 0.01], [2.0, 0.8, 0.05, 0.05], [0.7, 0.3, 0.1, 0.0], [0.9, 0.4, 0.02, 0.02],
              [1.3, 0.6, 0.01, 0.03]])


def _every_operation():
    """An SX function that uses every operation the model's code generates (and the library functions)."""
    x, y = ca.SX.sym("x"), ca.SX.sym("y")
    outs = [x + y, x - y, x * y, x / y, -x, x < y, x <= y, x == y, x != y, ca.logic_not(x),
            ca.logic_and(x, y), ca.logic_or(x, y), ca.if_else(x > 0, y, 0.0), ca.fmin(x, y), ca.fmax(x, y),
            ca.fabs(x), ca.sign(x), x * x, ca.floor(x), ca.ceil(x), ca.sqrt(ca.fabs(x)), ca.sin(x), ca.cos(x),
            ca.atan2(x, y), ca.exp(ca.fmin(x, 5.0)), ca.log(ca.fabs(x) + 1.0), ca.tanh(x), ca.fmod(x, y),
            2.5 * x - 1.0, 2 * x, 1 / x, x ** 3, ca.power(ca.fabs(x), y), ca.erf(x), ca.asinh(x), ca.log1p(ca.fabs(x)),
            ca.hypot(x, y), ca.copysign(x, y), ca.remainder(x, y), ca.tan(x), ca.atan(x)]
    return ca.Function("every_op", [ca.vertcat(x, y)], [ca.vertcat(*outs)])


def _compiled(f, tmp_path, lanes: bool):
    """``f`` through the kernel's code path: CasADi's C, its helpers inlined, and (``lanes``) the rewriting."""
    name = f"{f.name()}_{'lanes' if lanes else 'scalar'}"

    def generate(tmp):
        cg = ca.CodeGenerator(f"{name}.c", {"with_header": False})
        cg.add(f)
        cg.generate(str(tmp) + "/")
        _inline_helpers(tmp / f"{name}.c")
        if lanes:
            (tmp / f"{name}.c").write_text(lane_source((tmp / f"{name}.c").read_text()))
        return tmp / f"{name}.c"

    lib = ctypes.CDLL(str(compile_cached(generate, tmp_path / f"{name}.so", _CFLAGS, "the test function")))
    fn = getattr(lib, f.name())
    fn.argtypes = (ctypes.POINTER(ctypes.c_void_p), ctypes.POINTER(ctypes.c_void_p), ctypes.c_void_p,
                   ctypes.c_void_p, ctypes.c_int)
    return fn


def _call(fn, x: np.ndarray, n_out: int) -> np.ndarray:
    out = np.zeros((n_out,) + x.shape[1:])
    assert fn((ctypes.c_void_p * 1)(x.ctypes.data), (ctypes.c_void_p * 1)(out.ctypes.data), None, None, 0) == 0
    return out


def test_the_vector_rewriting_computes_every_operation_as_the_scalar_code_does(tmp_path):
    """Each lane's result equals the scalar kernel code's (CasADi's C with its helpers inlined) to the last bit,
    on values that include zeros of both signs, ties, negative numbers, infinities and NaN; on finite values
    both equal CasADi's own evaluation."""
    f = _every_operation()
    scalar, lanes = _compiled(f, tmp_path, False), _compiled(f, tmp_path, True)
    values = [0.0, -0.0, 1.0, -1.0, 2.5, -2.5, 0.3, 1e-300, -7.0, math.inf, -math.inf, math.nan]
    pairs = [(a, b) for a in values for b in values]
    rng = np.random.default_rng(0)
    pairs += list(zip(rng.normal(size=64) * 10, rng.normal(size=64)))
    n_out = f.size1_out(0)
    for k in range(0, len(pairs), LANES):
        chunk = pairs[k:k + LANES] + [(0.0, 1.0)] * (LANES - len(pairs[k:k + LANES]))
        got = _call(lanes, np.ascontiguousarray(np.array(chunk).T), n_out)  # (element, lane)
        for lane, (a, b) in enumerate(chunk):
            ref = _call(scalar, np.array([a, b]), n_out)
            np.testing.assert_array_equal(got[:, lane], ref, err_msg=f"x={a!r}, y={b!r}")
            if math.isfinite(a) and math.isfinite(b) and b != 0.0:
                np.testing.assert_array_equal(ref, np.array(f(ca.DM([a, b]))).ravel(), err_msg=f"x={a!r}, y={b!r}")


def test_a_statement_it_does_not_know_is_refused():
    src = ("static int casadi_f0(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, "
           "int mem) {\n  casadi_real a0;\n  a0=arg[0]? arg[0][0] : 0;\n  a0=(a0 %% a0);\n  return 0;\n}\n"
           "static inline int x;")
    with pytest.raises(ValueError, match="%"):
        lane_source(src)


@pytest.mark.parametrize("cfg", [
    SimConfig(plant=load_profile("burger")),
    SimConfig(controller=ControllerSettings(control_rate=100.0), plant=load_profile("ideal")),
    SimConfig(plant=load_profile("burger_lds02"), lidar=load_lidar("burger_lds02")),
    SimConfig(plant=load_profile("burger"), controller=ControllerSettings(avoidance=AvoidanceSettings(
        style="filter", r_o=0.2, release=0.3, gamma=1.0, sector_deg=360.0, turn="away"))),
    SimConfig(plant=load_profile("burger"), controller=ControllerSettings(avoidance=AvoidanceSettings(
        style="detour", r_o=0.15, release=0.3, gamma=0.5, offset=0.2, offset_time=0.6, turn="away"))),
], ids=["burger", "ideal", "burger_lds02", "barrier filter", "detour"])
def test_blocks_of_lanes_give_what_each_rollout_gives_alone_and_what_numpy_gives(cfg):
    """Five gain rows on a box and a cylinder met early and a free path (fifteen rollouts: not a whole number of
    blocks; contacts at different times and runs that go on, so blocks are packed again as rollouts end), on one
    and two threads."""
    scs = [_early("box", 14.0), _early("circle", 14.0), _short("paper_circle_free", 14.0)]
    ref = simulate(G, scs, cfg, engine="numpy").metrics
    if cfg.controller.avoidance.style == "switch":
        assert ref["collided"].any() and not ref["collided"].all()  # some touch, some do not
    else:
        assert ref["n_avoid"].any() and not ref["collided"].any()  # the barrier acts, and nothing touches
    for threads in (1, 2):
        got = simulate(G, scs, cfg, n_threads=threads).metrics
        for k in METRICS:
            np.testing.assert_array_equal(got[k], ref[k], err_msg=k)
    sim = Simulator(scs, cfg)
    for b in range(G.shape[0]):
        one = sim.run(G[b:b + 1]).metrics
        for k in METRICS:
            np.testing.assert_array_equal(one[k][0], ref[k][b], err_msg=f"{k}, row {b}")


def test_traces_through_the_lanes_equal_the_numpy_engines():
    """Three rows on two cases (six lanes of two blocks), sampled at the control instants; ``d_near`` beyond
    the rule's reach is not computed by the compiled engine."""
    cfg = SimConfig(plant=load_profile("burger"))
    scs = [_short("paper_circle", 8.0), _early("box", 12.0)]
    a = simulate(G[:3], scs, cfg, engine="numpy", traces=True).traces
    b = simulate(G[:3], scs, cfg, traces=True).traces
    for k in a:
        if k != "d_near":
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def test_kernels_are_cached_per_machine(monkeypatch, tmp_path):
    """The cache folder is the machine's own: its architecture, CPU flags and compiler are in the tag, so that
    a home folder shared by machines of different CPUs never loads a kernel built for another (-march=native)."""
    from smc_tune.sim import engines

    desc = engines.describe_machine()
    assert engines.shutil.which(engines._compiler()) and any(w in desc.lower() for w in ("gcc", "clang", "cc"))
    if engines.os.path.exists("/proc/cpuinfo"):
        assert "flags" in desc or "Features" in desc
    monkeypatch.setenv("SMC_TUNE_CACHE", str(tmp_path))
    assert engines.kernel_cache_dir() == tmp_path / engines.machine_tag()
    tags = []
    for other in ("x86_64\nflags: sse2 avx2\ngcc 12", "x86_64\nflags: sse2\ngcc 12", "x86_64\nflags: sse2\ngcc 13"):
        monkeypatch.setattr(engines, "_tag", [])
        monkeypatch.setattr(engines, "describe_machine", lambda other=other: other)
        tags.append(engines.machine_tag())
    assert len(set(tags)) == 3
