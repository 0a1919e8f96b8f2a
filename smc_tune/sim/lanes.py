"""The batch engine's kernel: one physics step on ``LANES`` rollouts at once, in C.

The parts of a physics step (:meth:`~.engines.CasadiEngine.stages`: which parts
run, the beams, the queued scan, the law, the clearances, the plant and metrics)
are CasADi SX functions of one rollout's state.  CasADi generates their C, one
scalar statement per operation; :func:`lane_source` rewrites every statement as
the same operation on ``LANES`` rollouts side by side (``a[l] = b[l] * c[l]``
for each lane ``l``), which the C compiler turns into vector instructions.
A small driver (:func:`driver_source`) runs the parts in their order: a part
that only some rollouts need at this step (the beams near an obstacle, the law
at a control instant, an exact clearance) runs when one lane needs it, and each
lane keeps its own result or the far value, as the compiled switches do for one
rollout.  Each lane's arithmetic is the scalar code's, operation by operation,
without contraction (``-ffp-contract=off``), so every number is the same to the
last bit as the numpy engine's (``tests/test_sim.py``).

A block is ``(n_state + n_params) x LANES`` doubles, lane-minor: value ``i`` of
lane ``l`` at ``i * LANES + l``.  ``smc_lanes_run(blocks, n_blocks, n_steps,
freeze)`` advances blocks one after another, each for ``n_steps`` physics steps
(its data stays in the cache); with ``freeze`` a rollout that has ended (a
contact, divergence, its duration) is left as it is and a block whose rollouts
have all ended stops, without it every step runs, as the numpy engine does it
(the traces).
"""

from __future__ import annotations

import re

from ..runtime.records import BIG_RANGE
from .layout import CLEARANCE_CAP
from .sensors import FAR_FEATURES

__all__ = ["LANES", "lane_source", "driver_source"]

#: Rollouts per block: the vector width of the kernel (4 doubles: AVX2).
LANES = 4

_FUNC = re.compile(r"(static int (casadi_f\d+)\(const casadi_real\*\* arg, casadi_real\*\* res, casadi_int\* iw, "
                   r"casadi_real\* w, int mem\) \{\n)(.*?)(\n\}\n)", re.S)
_DECL = re.compile(r"  casadi_real( a\d+,?)+;")
_INPUT = re.compile(r"  (a\d+)=arg\[(\d+)\]\? arg\[\d+\]\[(\d+)\] : 0;")
_OUTPUT = re.compile(r"  if \(res\[(\d+)\]!=0\) res\[(\d+)\]\[(\d+)\]=(a\d+);")
_ASSIGN = re.compile(r"  (a\d+)=(.*);")
_LOCAL = re.compile(r"\b(a\d+)\b")
_X = r"(a\d+)"
_NUM = r"(-?(?:\d+\.?\d*|\.\d+)(?:e[+-]?\d+)?)"
_OPERAND = rf"(a\d+|{_NUM[1:-1]})"
_BINARY = re.compile(rf"\({_OPERAND}(\*|\+|-|/|<=|<|==|!=|&&|\|\|){_OPERAND}\)")
_UNARY = re.compile(rf"\(([-!]){_X}\)")
_SELECT = re.compile(rf"\({_X}\?{_X}:{_NUM}\)")
_CALL = re.compile(rf"([A-Za-z_]\w*)\({_X}(?:,{_X})?\)")
_CONST = re.compile(_NUM)
_BINOPS = {"*": "({x}*{y})", "+": "({x}+{y})", "-": "({x}-{y})", "/": "({x}/{y})", "<": "V_TRUE({x}<{y})",
           "<=": "V_TRUE({x}<={y})", "==": "V_TRUE({x}=={y})", "!=": "V_TRUE({x}!={y})",
           "&&": "V_TRUE(({x}!=V0)&({y}!=V0))", "||": "V_TRUE(({x}!=V0)|({y}!=V0))"}
#: Functions with a vector form; any other (the C library's, CasADi's scalar helpers) is called lane by lane.
_CALLS = {"casadi_fmax": "V_PICK({x}>{y},{x},{y})", "casadi_fmin": "V_PICK({x}<{y},{x},{y})",
          "casadi_sq": "({x}*{x})", "casadi_fabs": "V_FABS({x})", "fabs": "V_FABS({x})",
          "casadi_sign": "V_SIGN({x})"}


def _vector_rhs(rhs: str, W: int) -> str:
    if m := _BINARY.fullmatch(rhs):
        x, op, y = m.groups()
        def vec(v):
            return v if v.startswith("a") else _broadcast(v, W)
        return _BINOPS[op].format(x=vec(x), y=vec(y))
    if m := _UNARY.fullmatch(rhs):
        return f"(-{m.group(2)})" if m.group(1) == "-" else f"V_TRUE({m.group(2)}==V0)"
    if m := _SELECT.fullmatch(rhs):
        return f"V_PICK({m.group(1)}!=V0,{m.group(2)},{_broadcast(m.group(3), W)})"
    if m := _CALL.fullmatch(rhs):
        name, x, y = m.groups()
        if name in _CALLS:
            return _CALLS[name].format(x=x, y=y)
        if y is None:
            return f"({{ vd r_; for (int l = 0; l < {W}; ++l) r_[l] = {name}({x}[l]); r_; }})"
        return f"({{ vd r_; for (int l = 0; l < {W}; ++l) r_[l] = {name}({x}[l], {y}[l]); r_; }})"
    if _LOCAL.fullmatch(rhs):
        return rhs
    if _CONST.fullmatch(rhs):
        return _broadcast(rhs, W)
    raise ValueError(f"not an SX operation this kernel knows: {rhs!r}")


def _broadcast(num: str, W: int) -> str:
    return "((vd){" + ", ".join([num] * W) + "})"


def _lane_body(body: str, W: int) -> str:
    out = []
    for line in body.split("\n"):
        if _DECL.fullmatch(line):
            out.append("  vd " + ", ".join(_LOCAL.findall(line)) + ";")
        elif m := _INPUT.fullmatch(line):
            a, i, j = m.groups()
            out.append(f"  {a}=V_LOAD(arg[{i}]+{int(j) * W});")
        elif m := _OUTPUT.fullmatch(line):
            i, _, j, a = m.groups()
            out.append(f"  V_STORE(res[{i}]+{int(j) * W},{a});")
        elif m := _ASSIGN.fullmatch(line):
            a, rhs = m.groups()
            out.append(f"  {a}={_vector_rhs(rhs, W)};")
        elif line == "  return 0;":
            out.append(line)
        else:
            raise ValueError(f"not a statement of an SX function: {line!r}")
    return "\n".join(out)


def _vector_header(W: int) -> str:
    """GCC vector types and the operations the rewritten statements use, each the scalar one lane by lane:
    a comparison gives 1.0 or 0.0, ``V_PICK(mask, x, y)`` is ``c ? x : y``, ``fabs`` clears the sign bit (as
    C99's).  (The library functions are called lane by lane where they are used.)"""
    ones = ", ".join(["1.0"] * W)
    h = [f"#define LANE(stmt) for (int l = 0; l < {W}; ++l) {{ stmt; }}",
         f"typedef double vd __attribute__((vector_size({8 * W})));",
         f"typedef long long vm __attribute__((vector_size({8 * W})));",
         "#define V0 ((vd){0})",
         f"static const vd V_ONE = {{{ones}}};",
         "static inline vd V_LOAD(const double* p) { vd v; __builtin_memcpy(&v, p, sizeof v); return v; }",
         "static inline void V_STORE(double* p, vd v) { __builtin_memcpy(p, &v, sizeof v); }",
         "static inline vd V_TRUE(vm m) { return (vd) (m & (vm) V_ONE); }",
         "static inline vd V_PICK(vm m, vd x, vd y) { return (vd) (((vm) x & m) | ((vm) y & ~m)); }",
         "static const vm V_SIGNBIT = {" + ", ".join(["-0x7fffffffffffffffLL - 1"] * W) + "};",
         "static inline vd V_FABS(vd x) { return (vd) ((vm) x & ~V_SIGNBIT); }",
         "static inline vd V_SIGN(vd x) { return V_PICK(x < V0, -V_ONE, V_PICK(x > V0, V_ONE, x)); }"]
    return "\n".join(h) + "\n"


def lane_source(src: str, W: int = LANES) -> str:
    """CasADi's generated C of SX functions with every function body on ``W`` lanes.

    Every local becomes a vector of ``W`` doubles (GCC's vector extension:
    registers, vector instructions), every input and output element ``j`` the
    ``W`` values at ``j * W``, every operation the same IEEE operation on each
    lane.  Raises ``ValueError`` on a statement this rewriting does not know."""
    helpers = src.index("static inline")
    src = src[:helpers] + _vector_header(W) + src[helpers:]
    return _FUNC.sub(lambda m: m.group(1) + _lane_body(m.group(3), W) + m.group(4), src)


#: The stages the profiling build times (``smc_lanes_profile``), in this order; then the whole steps and the
#: block-steps counted.
STAGES = ("which stages run (alive, flags)", "beams", "finished scan queued", "control law and rule",
          "exact clearances", "plant, metrics, queues", "ended rollouts kept as they are")


def _profile_macros(n: int) -> str:
    """Stage timers of the profiling build (``-DSMC_PROFILE``): cycles from the time-stamp counter where there
    is one (x86), nanoseconds from the monotonic clock otherwise; nothing in the normal build."""
    return "\n".join([
        "#ifdef SMC_PROFILE",
        "#if defined(__x86_64__) || defined(__i386__)",
        "#include <x86intrin.h>",
        "#define PROF_NOW() ((double) __rdtsc())",
        "#else",
        "#include <time.h>",
        "static inline double PROF_NOW(void) { struct timespec t; clock_gettime(CLOCK_MONOTONIC, &t); "
        "return t.tv_sec * 1e9 + t.tv_nsec; }",
        "#endif",
        f"static double smc_prof[{n + 2}];",
        "#define PROF_DECL double prof_t0_ = 0.0; (void) prof_t0_",
        "#define PROF_BEGIN prof_t0_ = PROF_NOW()",
        "#define PROF_END(i) smc_prof[i] += PROF_NOW() - prof_t0_",
        "#define PROF_BEGIN_TOTAL double prof_tt_ = PROF_NOW()",
        f"#define PROF_END_TOTAL(on) do {{ smc_prof[{n}] += PROF_NOW() - prof_tt_; smc_prof[{n + 1}] += on; }} "
        "while (0)",
        "#else",
        "#define PROF_DECL", "#define PROF_BEGIN", "#define PROF_END(i)", "#define PROF_BEGIN_TOTAL",
        "#define PROF_END_TOTAL(on)",
        "#endif"])


def driver_source(g, layout, beam_slots: int, W: int = LANES) -> str:
    """The C driver of one physics step on a block of ``W`` rollouts (see the module docstring).

    ``g`` is :meth:`~.engines.CasadiEngine.stages`' namespace, whose SX functions are named in the source."""
    nS, nP = layout.n_state, layout.n_params
    n_flag, n_slot = g.n_flag, g.n_slot
    n_fl = g.flags.size1_out(0)
    n_f = 4 * max(1, len(g.parts))
    n_q, n_l, n_c = g.n_q, g.n_l, max(1, n_slot)
    c = [f"#define W {W}", f"#define NS {nS}", f"#define NP {nP}", _profile_macros(len(STAGES)),
         "static inline int any_on(const double* v) { int a = 0; for (int l = 0; l < W; ++l) a |= v[l] > 0.5; "
         "return a; }",
         "static inline double dmin(double x, double y) { return x < y ? x : y; }"]
    call = "{name}(a, r, 0, 0, 0)"
    # Each window's beams, for each rollout that takes them at this step: its beams side by side in the lanes
    # (W at a time), each cast only on the obstacles it can meet, and the hits merged in beam order (a miss
    # leaves the features as they are).
    for k, part in enumerate(g.parts):
        if part.kind != "ray":
            continue
        b = part.beam
        nc = b.n_carry
        ix = b.index
        nm = len(b.moving)
        d, th, bl, cnt, dx, dy, jj = (ix[n] for n in ("d", "th", "b", "n", "dx", "dy", "j"))
        pos = {i: m for m, i in enumerate(b.moving)}
        lines = [f"static void window{k}(const double* cr, const double* flag, double* f) {{",
                 f"  double one[{nc} * W], bb[{nc} * W], h[{max(1, n_slot)} * W], r[W], rq[W], e[W], "
                 f"tn[{nm} * W], own[4 * W], acc[4 * W], nx[4 * W];",
                 "  const double* a[2]; double* r1[1];",
                 "  for (int l = 0; l < W; ++l) {",
                 "    if (!(flag[l] > 0.5)) continue;",
                 f"    for (int i = 0; i < {nc}; ++i) {{ const double v = cr[i * W + l]; LANE(bb[i * W + l] = v); "
                 "one[i * W] = v; }",
                 f"    acc[0] = cr[{d} * W + l]; acc[W] = cr[{th} * W + l]; acc[2 * W] = cr[{bl} * W + l]; "
                 f"acc[3 * W] = cr[{cnt} * W + l];",
                 f"    for (int g0 = 0; g0 < {beam_slots}; g0 += W) {{",
                 "      int valid[W];",
                 "      for (int m = 0; m < W; ++m) {",
                 f"        valid[m] = g0 + m < {beam_slots};",
                 f"        bb[{dx} * W + m] = one[{dx} * W]; bb[{dy} * W + m] = one[{dy} * W]; "
                 f"bb[{jj} * W + m] = one[{jj} * W];",
                 f"        a[0] = one; r1[0] = tn; {b.turn.name()}(a, r1, 0, 0, 0);",
                 f"        one[{dx} * W] = tn[{pos[dx]} * W]; one[{dy} * W] = tn[{pos[dy]} * W]; "
                 f"one[{jj} * W] = tn[{pos[jj]} * W];",
                 "      }",
                 f"      a[0] = bb; r1[0] = h; {b.hits.name()}(a, r1, 0, 0, 0);",
                 f"      for (int q = 0; q < {max(1, n_slot)}; ++q) LANE(if (!valid[l]) h[q * W + l] = 0.0);"]
        for q, cast in enumerate(b.casts):
            lines += [f"      LANE(rq[l] = {BIG_RANGE!r});",
                      f"      if (any_on(h + {q} * W)) {{ a[0] = bb; r1[0] = e; {cast.name()}(a, r1, 0, 0, 0);",
                      f"        LANE(if (h[{q} * W + l] > 0.5) rq[l] = e[l]); }}",
                      "      LANE(r[l] = rq[l]);" if q == 0 else "      LANE(r[l] = dmin(r[l], rq[l]));"]
        lines += ["      int hit = 0; LANE(hit |= r[l] < " + repr(BIG_RANGE) + ");",
                  "      if (!hit) continue;",
                  f"      a[0] = bb; a[1] = r; r1[0] = own; {b.own.name()}(a, r1, 0, 0, 0);",
                  "      for (int m = 0; m < W; ++m) {",
                  f"        if (!(r[m] < {BIG_RANGE!r})) continue;",
                  "        for (int i = 0; i < 4; ++i) nx[i * W] = own[i * W + m];",
                  f"        a[0] = acc; a[1] = nx; r1[0] = acc; {b.combine.name()}(a, r1, 0, 0, 0);",
                  "      }",
                  "    }",
                  "    for (int i = 0; i < 4; ++i) f[i * W + l] = acc[i * W];",
                  "  }",
                  "}"]
        c += lines
    body = ["static int one_step(const double* z, const double* p, double* zn, int freeze) {",
            f"  double al[W], fl[{n_fl} * W], fv[{n_f} * W], q[{n_q} * W], q2[{n_q} * W], lv[{max(1, n_l)} * W], "
            f"lv2[{max(1, n_l)} * W], cl[{n_c} * W], e4[4 * W];",
            "  const double* a[6]; double* r[1];",
            "  PROF_DECL;",
            "  PROF_BEGIN;",
            f"  a[0] = z; a[1] = p; r[0] = al; {call.format(name=g.alive.name())};",
            "  if (!freeze) LANE(al[l] = 1.0);",
            "  if (!any_on(al)) return 0;",
            f"  r[0] = fl; {call.format(name=g.flags.name())};",
            "  PROF_END(0);"]
    far = [repr(float(v)) for v in FAR_FEATURES]
    if not g.parts:
        body.append(f"  for (int i = 0; i < {n_f} * W; ++i) fv[i] = 0.0;")
    body.append("  PROF_BEGIN;")
    for k, part in enumerate(g.parts):
        f = f"fv + {4 * k} * W"
        flag = f"fl + {2 + k} * W"
        body += [f"  for (int m = 0; m < 4; ++m) {{ const double v = m == 0 ? {far[0]} : m == 1 ? {far[1]} : "
                 f"m == 2 ? {far[2]} : {far[3]}; LANE(({f})[m * W + l] = v); }}",
                 f"  if (any_on({flag})) {{"]
        if part.kind == "ray":
            nc = part.beam.n_carry
            body += [f"    double cr[{nc} * W];",
                     f"    a[0] = z; a[1] = p; a[2] = fl + {n_flag} * W; r[0] = cr; "
                     f"{call.format(name=part.start.name())};",
                     f"    window{k}(cr, {flag}, {f});"]
        else:
            body += [f"    a[0] = z; a[1] = p; r[0] = e4; {call.format(name=part.exact.name())};",
                     f"    for (int m = 0; m < 4; ++m) LANE(if (({flag})[l] > 0.5) ({f})[m * W + l] = e4[m * W + l]);"]
        body.append("  }")
    body += ["  PROF_END(1);", "  PROF_BEGIN;",
             f"  a[0] = z; a[1] = p; a[2] = fv; r[0] = q; {call.format(name=g.publish_id.name())};",
             f"  if (any_on(fl + 1 * W)) {{ r[0] = q2; {call.format(name=g.publish.name())};",
             f"    for (int i = 0; i < {n_q}; ++i) LANE(if (fl[1 * W + l] > 0.5) q[i * W + l] = q2[i * W + l]); }}"]
    body += ["  PROF_END(2);", "  PROF_BEGIN;"]
    if n_l:
        body += [f"  a[0] = z; a[1] = p; a[2] = q; r[0] = lv; {call.format(name=g.law_id.name())};",
                 f"  if (any_on(fl)) {{ r[0] = lv2; {call.format(name=g.law.name())};",
                 f"    for (int i = 0; i < {n_l}; ++i) LANE(if (fl[l] > 0.5) lv[i * W + l] = lv2[i * W + l]); }}"]
    body += ["  PROF_END(3);", "  PROF_BEGIN;"]
    if n_slot:
        for j, (ex, idx) in enumerate(zip(g.clearance, g.near_idx)):
            body += [f"  LANE(cl[{j} * W + l] = {CLEARANCE_CAP!r});",
                     f"  if (any_on(z + {idx} * W)) {{ a[0] = z; a[1] = p; r[0] = e4; {call.format(name=ex.name())};",
                     f"    LANE(if (z[{idx} * W + l] > 0.5) cl[{j} * W + l] = e4[l]); }}"]
    else:
        body.append("  LANE(cl[l] = 0.0);")
    body += ["  PROF_END(4);", "  PROF_BEGIN;",
             f"  a[0] = z; a[1] = p; a[2] = fv; a[3] = q; a[4] = lv; a[5] = cl; r[0] = zn; "
             f"{call.format(name=g.final.name())};",
             "  PROF_END(5);", "  PROF_BEGIN;",
             "  int all = 1; LANE(all &= al[l] > 0.5);",
             "  if (!all) for (int i = 0; i < NS; ++i) LANE(if (!(al[l] > 0.5)) zn[i * W + l] = z[i * W + l]);",
             "  PROF_END(6);",
             "  return 1;", "}"]
    c += body
    c += ["CASADI_SYMBOL_EXPORT int smc_lanes_run(double* blocks, long n_blocks, long n_steps, long freeze) {",
          "  for (long b = 0; b < n_blocks; ++b) {",
          "    double* z = blocks + b * (NS + NP) * W;",
          "    double buf[NS * W], *cur = z, *nxt = buf;  /* the state's two buffers, in turn */",
          "    for (long k = 0; k < n_steps; ++k) {",
          "      PROF_BEGIN_TOTAL; int on = one_step(cur, z + NS * W, nxt, (int) freeze); PROF_END_TOTAL(on);",
          "      if (!on) break;",
          "      double* t = cur; cur = nxt; nxt = t;",
          "    }",
          "    if (cur != z) for (int i = 0; i < NS * W; ++i) z[i] = cur[i];",
          "  }",
          "  return 0;", "}",
          "CASADI_SYMBOL_EXPORT double smc_lanes_ticks(void) {",
          "#ifdef SMC_PROFILE",
          "  return PROF_NOW();",
          "#else",
          "  return 0.0;",
          "#endif",
          "}",
          "CASADI_SYMBOL_EXPORT int smc_lanes_profile(double* out) {",
          "#ifdef SMC_PROFILE",
          f"  for (int i = 0; i < {len(STAGES) + 2}; ++i) {{ out[i] = smc_prof[i]; smc_prof[i] = 0.0; }}",
          "  return 1;",
          "#else",
          "  (void) out; return 0;",
          "#endif",
          "}",
          "CASADI_SYMBOL_EXPORT int smc_lanes_width(void) { return W; }"]
    return "\n".join(c) + "\n"
