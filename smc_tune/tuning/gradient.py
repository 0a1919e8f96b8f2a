"""Gradient-based tuning: the closed loop as a CasADi graph, its exact gradient, IPOPT.

The smooth surrogate is the simulator's own model code (:mod:`smc_tune.sim.step`)
evaluated with the smooth CasADi back-end: ``sign`` becomes ``tanh(s / w)``,
``min``/``max``/``abs`` their smooth versions, the avoidance switch a logistic
blend of the two commands, and the LiDAR's nearest front return a smooth
distance to each obstacle, gated to the front half-plane.  The objective is the
ISE (plus the study's weighted terms), its gradient exact by reverse-mode
automatic differentiation through the whole rollout.  IPOPT minimises it in
the search coordinates (log-gains) with

* the root condition as an explicit nonlinear inequality
  ``4 lambda_d lambda_i - (1 - delta) lambda_p^2 <= 0``,
* with obstacles, the smooth minimum clearance above the study's minimum,

from several starts.  Every IPOPT answer is re-scored on the exact,
non-smooth simulator, and that score is the one reported.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from ..model.geometry import footprint_clearance, rect_sdf
from ..model.lidar import sensor_pose
from ..runtime.law import surface_ratios
from ..runtime.ops import casadi_ops
from ..runtime.records import BIG_RANGE, N_GAINS
from ..sim import path_slots
from ..sim.engines import _CFLAGS, _inline_helpers, compile_cached, kernel_cache_dir
from ..sim.layout import TUNABLE, Layout, Structure
from ..sim.sensors import obstacle, obstacle_slots, odometry_publish
from ..sim.step import control_event, plant_step

__all__ = ["SmoothProblem", "gradient_search", "SMOOTH_METRICS", "smooth_cost", "unsmoothable"]


def _smooth_features(ops, P, st, S, width):
    """Smooth stand-in for (d_near, theta_near, invalid_any)."""
    sx, sy = sensor_pose(st["x"], st["y"], st["c"], st["s"], P.lidar_off)
    c, s = st["c"], st["s"]
    d_best, th_best = None, None
    for kind, i in obstacle_slots(S):
        ob = obstacle(P, kind, i)
        dx, dy = ob.cx - sx, ob.cy - sy
        if kind == "box":
            lx = ob.c * (sx - ob.cx) + ob.s * (sy - ob.cy)
            ly = -ob.s * (sx - ob.cx) + ob.c * (sy - ob.cy)
            dist = rect_sdf(ops, lx, ly, ob.hx, ob.hy)
        else:
            dist = ops.sqrt(dx * dx + dy * dy) - ob.r
        fwd = c * dx + s * dy
        lat = c * dy - s * dx
        # Gate: obstacles behind the sensor read far away.
        front = 0.5 * (1.0 + ops.tanh(fwd / 0.05))
        d = dist + (1.0 - front) * 1.0
        theta = 180.0 / math.pi * ops.atan2(lat, fwd)
        if d_best is None:
            d_best, th_best = d, theta
        else:
            wgt = 0.5 * (1.0 + ops.tanh((d_best - d) / width))
            d_best = ops.fmin(d_best, d)
            th_best = wgt * theta + (1.0 - wgt) * th_best
    if d_best is None:
        zero = st["x"] * 0.0
        return zero + BIG_RANGE, zero, zero
    return d_best, th_best, d_best * 0.0


def surrogate_plant(plant):
    """The plant of the smooth surrogate: on the control grid, without quantisation, sensor timing or noise.

    Latency (rounded to the control grid by the queue), lag, limits, slip and
    scale errors stay.
    """
    return replace(plant, physics_rate=None, odom_rate=None, odom_latency=0.0, quantize=False,
                   scan_rolling=False, scan_latency=0.0, scan_phase=0.0, scan_drop=0.0, control_jitter=0.0,
                   noise_sigma=0.0)


def _smooth_step(ops, P, st, S, feat):
    """One control period of the surrogate: the simulator's own odometry, law and plant steps."""
    st1 = odometry_publish(ops, P, st, S)
    ruled = control_event(ops, P, st1, S, scan=feat)
    return plant_step(ops, P, ruled, S, clearances=[])


#: The metrics the smooth problem can express, as functions of a rollout's final state: under the objective's
#: own names (:data:`~smc_tune.tuning.objective.COSTS`, :data:`~smc_tune.tuning.objective.WEIGHTABLE`).  A cost
#: or weight not here has no smooth counterpart (``ise_track``'s episode windows, ``max_error``, the derived
#: rates), and a gradient search of it is refused (:func:`unsmoothable`).
SMOOTH_METRICS = {
    "ise": lambda st: st["ise_x"] + st["ise_y"],
    "iae": lambda st: st["iae"],
    "itae": lambda st: st["itae"],
    "effort": lambda st: st["effort"],
    "chattering": lambda st: st["tv_u"] + st["tv_w"],
    "time_avoiding": lambda st: st["t_avoid"],
}


def unsmoothable(spec) -> list:
    """The cost and weights of an objective (a :class:`~smc_tune.tuning.objective.CostSpec`) that the smooth
    problem cannot express (none: it can search it)."""
    return [n for n in (spec.cost, *spec.weights) if n not in SMOOTH_METRICS]


def smooth_cost(spec, st: dict):
    """A case's cost in the smooth problem: the objective's cost plus its weighted metrics
    (:func:`~smc_tune.tuning.objective.case_costs`), from the final state ``st``."""
    bad = unsmoothable(spec)
    if bad:
        raise ValueError(f"the gradient method cannot smooth {', '.join(bad)}; it smooths "
                         f"{', '.join(SMOOTH_METRICS)}")
    cost = SMOOTH_METRICS[spec.cost](st)
    for name, w in spec.weights.items():
        cost = cost + w * SMOOTH_METRICS[name](st)
    return cost


def _smooth_aggregate(ca, costs: list, spec):
    """The cases' costs aggregated as the objective does: the mean, or a smooth maximum for the worst case and
    CVaR."""
    cvec = ca.vertcat(*costs)
    if spec.aggregate == "mean" or len(costs) == 1:
        return ca.sum1(cvec) / len(costs)
    tau = 0.05
    return tau * ca.log(ca.sum1(ca.exp((cvec - ca.mmax(cvec)) / tau))) + ca.mmax(cvec)


class SmoothProblem:
    """The smooth closed loop over a scenario set, as CasADi functions of search coordinates."""

    def __init__(self, objective, *, smooth: float = 0.01, blend: float = 0.01, cases: str = "all"):
        import casadi as ca

        self.objective = objective
        sim = objective.sim
        space = objective.space
        pick = [m for m, sc in enumerate(sim.scenarios) if cases == "all" or not sc.obstacle_list()]
        if not pick:
            raise ValueError("the smooth problem has no case: surrogate 'free' needs an obstacle-free training case")
        scenarios = [sim.scenarios[m] for m in pick]
        keys = [sim.keys[m] for m in pick] if sim.keys else None
        cfg = sim.config.with_plant(surrogate_plant(sim.config.plant))
        plants = [surrogate_plant(sim.plants[m]) for m in pick] if sim.plants else None
        n_box = max(sum(o.kind == "box" for o in sc.obstacle_list()) for sc in scenarios)
        n_circ = max(sum(o.kind == "circle" for o in sc.obstacle_list()) for sc in scenarios)
        S0 = Structure.of(cfg, n_box, n_circ, plants, path=path_slots(scenarios))
        S = replace(S0, sig="tanh", blend=float(blend), quantize=False)
        L = Layout(S)
        ops = casadi_ops(smooth=smooth)
        y = ca.MX.sym("y", space.dim)
        # Physical values of the search coordinates.
        lp, li, ld, k = (ca.exp(y[j]) for j in range(N_GAINS))
        rule = {n: space.bounds[n][0] + (space.bounds[n][1] - space.bounds[n][0]) * y[j]
                for j, n in enumerate(space.rule_names, start=N_GAINS)}
        # Per-scenario parameter columns, with the searched entries replaced symbolically.
        base = L.param_matrix(np.ones((1, N_GAINS)), cfg, scenarios, plants=plants, keys=keys,
                              seed=sim.seed)  # (n_params, M)
        Z0 = L.initial_state(scenarios, 1, cfg, plants)
        phi_eff = smooth if S0.sig == "sign" else None
        xs, ps = ca.SX.sym("x", L.n_state + 1), ca.SX.sym("p", L.n_params)
        st = {n: xs[i] for i, n in enumerate(L.state)}
        P = L.unpack_params([ps[i] for i in range(L.n_params)])
        if phi_eff is not None:
            P.phi = phi_eff
        feat = _smooth_features(ops, P, st, S, max(smooth, 1e-3))
        new = _smooth_step(ops, P, st, S, feat)
        # Smooth running minimum of the clearance.
        clr = None
        for kind, i in obstacle_slots(S):
            d = footprint_clearance(ops, P.footprint, st["x"], st["y"], st["c"], st["s"],
                                    obstacle(P, kind, i), kind, S.footprint)
            clr = d if clr is None else ops.fmin(clr, d)
        cm = xs[L.n_state]
        act = ops.as_float(st["kp"] * P.dtp < P.t_stop)
        cm_new = cm if clr is None else ops.fmin(cm, act * clr + (1.0 - act) * cm)
        step = ca.Function("smooth_step", [xs, ps], [ca.vertcat(*L.pack_state(new), cm_new)])
        N = max(int(round(sc.duration * cfg.controller.control_rate)) for sc in scenarios)
        F = step.fold(N)
        costs, clears = [], []
        spec = objective.spec
        for m in range(len(scenarios)):
            col = [ca.MX(float(v)) for v in base[:, m]]
            for name, val in (("lp", lp), ("li", li), ("ld", ld), ("k", k),
                              *zip(("ki", "kd"), surface_ratios(lp, li, ld))):
                col[L.pi[name]] = val
            for n, val in rule.items():
                col[L.pi[TUNABLE[n]]] = val
            if "r_o" in rule and "release" not in rule:
                col[L.pi["release"]] = rule["r_o"]
            z0 = ca.vertcat(ca.DM(Z0[:, 0 if m == 0 else m]), ca.DM(1.0))
            zN = F(z0, ca.vertcat(*col))
            costs.append(smooth_cost(spec, {n: zN[i] for i, n in enumerate(L.state)}))
            clears.append(zN[L.n_state] if S.n_box + S.n_circle else None)
        J = _smooth_aggregate(ca, costs, spec)
        g = [4 * ld * li - (1 - space.margin) * lp ** 2]
        if space.discrete is not None:
            T, dm = space.discrete
            g.append(4 * ld + T**2 * li - (1 - dm) * 2 * T * lp)
        self.has_clearance = any(c is not None for c in clears)
        for cl in clears:
            if cl is not None:
                g.append(spec.min_clearance - cl)
        self.y, self.J, self.g = y, J, ca.vertcat(*g)
        self.f = ca.Function("J", [y], [J])
        self.grad = ca.Function("dJ", [y], [ca.gradient(J, y)])

    def solver(self, max_iter: int = 60, jit: bool = True):
        """IPOPT on the smooth problem.

        With ``jit`` the NLP's functions (objective, constraints and their
        derivatives) are compiled to C -- about 6x faster than CasADi's virtual
        machine -- and cached on disk under a hash of the whole problem, so a
        study that is run again, or its other processes, load them instead.
        """
        import hashlib

        import casadi as ca

        nlp = {"x": self.y, "f": self.J, "g": self.g}
        opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.max_iter": int(max_iter),
                "ipopt.hessian_approximation": "limited-memory", "ipopt.tol": 1e-6,
                "ipopt.acceptable_tol": 1e-4, "ipopt.sb": "yes",
                # IPOPT backs off from a trial point where an unstable rollout overflows
                # (a NaN there is expected); no need to print it.
                "show_eval_warnings": False}
        solver = ca.nlpsol("smc_ipopt", "ipopt", nlp, opts)
        if not jit:
            return solver
        key = hashlib.sha256(solver.serialize().encode() + ca.__version__.encode()).hexdigest()[:20]
        so = kernel_cache_dir() / f"nlp_{key}.so"

        def generate(tmp):
            # What Function.generate_dependencies writes, into a folder of our own.
            name = f"nlp_{key}"
            cg = ca.CodeGenerator(name + ".c", {"with_header": False})
            for fn in ("nlp", "nlp_f", "nlp_g", "nlp_grad_f", "nlp_jac_g", "nlp_grad"):
                if fn == "nlp" or solver.has_function(fn):
                    cg.add(solver.oracle() if fn == "nlp" else solver.get_function(fn))
            cg.generate(str(tmp) + "/")
            _inline_helpers(tmp / (name + ".c"))
            return tmp / (name + ".c")

        compile_cached(generate, so, _CFLAGS, "the gradient NLP")
        return ca.nlpsol("smc_ipopt", "ipopt", str(so), opts)


def gradient_search(tracker, y0, seed, *, starts: int = 3, smooth: float = 0.01, blend: float = 0.01,
                    max_iter: int = 60, jit: bool = True, trust: float | None = None, surrogate: str = "all"):
    """The ``casadi`` method of :func:`smc_tune.tuning.optimize.minimize`.

    With ``trust`` (a polish of another search's answer), the start is scored on the exact simulator first and
    IPOPT searches only within ``trust`` of it in every coordinate; ``surrogate`` picks the smooth problem's
    cases (``free``: the obstacle-free ones).
    """
    objective = tracker.objective
    space = objective.space
    prob = SmoothProblem(objective, smooth=smooth, blend=blend, cases=surrogate)
    try:
        solver = prob.solver(max_iter, jit=jit)
    except RuntimeError:  # no working C compiler: CasADi's virtual machine
        solver = prob.solver(max_iter, jit=False)
    rng = np.random.default_rng(seed)
    lo, hi = space.trust_region(y0, trust)
    if trust is not None:
        tracker.evaluate(y0[None, :])  # what the polish starts from, on the exact simulator
    inits = [y0]
    for _ in range(int(starts) - 1):
        inits.append(space.project(rng.uniform(lo, hi)))
    n_g = prob.g.shape[0]
    messages = tracker.notes

    for y_init in inits:
        try:
            sol = solver(x0=np.clip(y_init, lo, hi), lbx=lo, ubx=hi, lbg=-np.inf * np.ones(n_g),
                         ubg=np.zeros(n_g))
            y_star = np.asarray(sol["x"], dtype=float).ravel()
            status = solver.stats().get("return_status", "")
        except RuntimeError as exc:  # IPOPT failed on this start: keep the start itself
            y_star, status = y_init, f"failed: {exc}"
        messages.append(status)
        # The exact simulator's score is what counts (IPOPT may step a hair outside its bounds).
        tracker.evaluate(np.clip(space.project(y_star), lo, hi)[None, :])
    return convergence_verdict(messages), "; ".join(messages)


CONVERGED = ("Solve_Succeeded", "Solved_To_Acceptable_Level")


def convergence_verdict(statuses) -> str:
    """'converged (n/n starts)', or how many IPOPT starts stopped short and why.

    >>> convergence_verdict(["Solve_Succeeded", "Maximum_Iterations_Exceeded"])
    'not converged: 1/2 IPOPT starts stopped on Maximum_Iterations_Exceeded (raise max_iter)'
    """
    n = len(statuses)
    bad = [s for s in statuses if s not in CONVERGED]
    if not bad:
        return f"converged ({n}/{n} starts)"
    kinds = ", ".join(sorted(set(bad)))
    hint = " (raise max_iter)" if "Maximum_Iterations_Exceeded" in bad else ""
    return f"not converged: {len(bad)}/{n} IPOPT starts stopped on {kinds}{hint}"
