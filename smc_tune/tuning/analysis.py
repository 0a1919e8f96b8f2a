"""Analyses of tuned gains: the optimal-control bound and a sensitivity model.

* :func:`ocp_bound` -- the lowest ISE *any* command sequence can reach on an
  obstacle-free scenario under the same limits (CasADi Opti + IPOPT, multiple
  shooting with the simulator's exact arc step), so that a report can say how
  much headroom a tuned law leaves.
* :func:`sensitivity` -- a convex quadratic model of the objective around the
  best gains (fitted with cvxpy, Hessian constrained positive semidefinite),
  its most and least sensitive directions, and the largest box of gains in
  which it predicts at most a given loss (a convex program, cvxpy again),
  checked by simulating the box's corners.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

from .. import errors
from ..model.robot import arc_series_terms, integrate_arc, max_turn
from ..runtime.ops import casadi_ops
from ..runtime.records import GAIN_NAMES, N_GAINS

__all__ = ["ocp_bound", "OCPBound", "sensitivity", "Sensitivity", "Direction"]


def ocp_bound(scenario, cfg, *, guess=None, max_iter: int = 500) -> dict:
    """Lowest ISE of any admissible command sequence on an obstacle-free scenario.

    The decision variables are the applied velocities ``(u_k, w_k)`` of every
    control period and the poses; the dynamics are the simulator's exact arc
    step; the admissible set is the one the actuation pipeline can produce:
    ``|u| <= u_max``, ``|w| <= w_max`` (the tighter of the controller's and the
    plant's limit set) and each wheel ``|u +- w L/2| <= wheel_max``.  The
    velocities are held over control periods and the ISE is summed at the
    control instants.  The first command latency's worth of periods is kept
    (the first commands are zero); wheel lag, 0.01 quantisation, slip, timing
    and sensor effects are dropped, which only loosens the bound: it stays a
    lower bound of what any controller can do on the plant's limits.

    Returns ``{"ise": ..., "status": ..., "n_steps": ...}``.
    """
    import casadi as ca

    if scenario.obstacle_list():
        raise ValueError(f"scenario {scenario.name} has obstacles: the bound is for obstacle-free scenarios")
    cs, rb, pl = cfg.controller, cfg.robot, cfg.plant
    dt = cfg.dt
    N = int(round(scenario.duration * cs.control_rate))
    u_max = min(cs.u_max, pl.u_max)
    w_max = min(cs.w_max, pl.w_max)
    V = pl.wheel_max if pl.wheel_max is not None else math.inf
    half = rb.track / 2
    a = cs.a
    terms = arc_series_terms(max_turn(w_max, pl.wheel_max, rb.track, dt))
    # Periods before the first command can reach the wheels.
    delay = math.ceil(pl.cmd_latency / dt - 1e-9)
    ops = casadi_ops()
    t = np.arange(N) * dt
    hd, _ = scenario.reference_at(t)

    opti = ca.Opti()
    X = opti.variable(4, N + 1)
    U = opti.variable(2, N)
    st = scenario.start
    opti.subject_to(X[:, 0] == ca.DM([st.x, st.y, math.cos(st.psi), math.sin(st.psi)]))
    xn, yn, cn, sn = integrate_arc(ops, X[0, :N], X[1, :N], X[2, :N], X[3, :N], U[0, :], U[1, :], dt,
                                   terms=terms)
    opti.subject_to(X[:, 1:] == ca.vertcat(xn, yn, cn, sn))
    opti.subject_to(opti.bounded(-u_max, U[0, :], u_max))
    opti.subject_to(opti.bounded(-w_max, U[1, :], w_max))
    if math.isfinite(V):
        opti.subject_to(opti.bounded(-V, U[0, :] + half * U[1, :], V))
        opti.subject_to(opti.bounded(-V, U[0, :] - half * U[1, :], V))
    if delay:
        opti.subject_to(U[:, :delay] == 0)
    ex = ca.DM(hd[0]).T - (X[0, :N] + a * X[2, :N])
    ey = ca.DM(hd[1]).T - (X[1, :N] + a * X[3, :N])
    opti.minimize(ca.sumsqr(ex) * dt + ca.sumsqr(ey) * dt)
    if guess is not None:
        opti.set_initial(X, guess["X"])
        opti.set_initial(U, guess["U"])
    else:
        opti.set_initial(X[2, :], 1.0)
    opti.solver("ipopt", {"print_time": False}, {"print_level": 0, "sb": "yes", "max_iter": max_iter,
                                                 "tol": 1e-9})
    try:
        sol = opti.solve()
        status = "optimal"
        value = float(sol.value(opti.f))
    except RuntimeError:
        if errors.interrupted:  # CasADi turns Ctrl-C during IPOPT into a failed solve: end the run instead
            raise KeyboardInterrupt from None
        status = opti.stats().get("return_status", "failed")
        value = float(opti.debug.value(opti.f))
    return OCPBound(scenario=scenario.name, ise=value, status=status, n_steps=N,
                    limits={"u_max": u_max, "w_max": w_max, "wheel_max": V if math.isfinite(V) else None})


def guess_from_traces(tr: dict) -> dict:
    """An initial guess for :func:`ocp_bound` from a simulated run's traces (one rollout)."""
    X = np.vstack([np.append(tr[k], tr[k][-1]) for k in ("x", "y", "c", "s")])
    U = np.vstack([tr["u"], tr["w"]])
    return {"X": X, "U": U}


def _fit_quadratic(D: np.ndarray, J: np.ndarray):
    """Least-squares fit of ``c + g.d + d'Hd/2`` with H positive semidefinite (cvxpy)."""
    import cvxpy as cp

    n, d = D.shape
    c = cp.Variable()
    g = cp.Variable(d)
    H = cp.Variable((d, d), PSD=True)
    outer = np.einsum("ni,nj->nij", D, D).reshape(n, d * d)
    quad = outer @ cp.vec(H, order="C") / 2
    prob = cp.Problem(cp.Minimize(cp.sum_squares(c + D @ g + quad - J)))
    prob.solve(solver=cp.CLARABEL)
    Hv = np.asarray(H.value)
    Hv = (Hv + Hv.T) / 2
    w, V = np.linalg.eigh(Hv)
    Hv = (V * np.maximum(w, 0.0)) @ V.T
    pred = float(c.value) + D @ np.asarray(g.value) + 0.5 * np.einsum("ni,ij,nj->n", D, Hv, D)
    ss_res = float(np.sum((pred - J) ** 2))
    ss_tot = float(np.sum((J - J.mean()) ** 2)) or 1.0
    return float(c.value), np.asarray(g.value), Hv, 1.0 - ss_res / ss_tot


def _largest_box(g, H, budget, r_cap):
    """Half-widths r maximising sum(log r) with the model's rise at every vertex <= budget (cvxpy)."""
    import cvxpy as cp

    d = len(g)
    r = cp.Variable(d)
    cons = [r >= 1e-6, r <= r_cap]
    Hs = cp.psd_wrap(H)
    for v in itertools.product((-1.0, 1.0), repeat=d):
        z = cp.multiply(np.array(v), r)
        cons.append(g @ z + 0.5 * cp.quad_form(z, Hs) <= budget)
    prob = cp.Problem(cp.Maximize(cp.sum(cp.log(r))), cons)
    prob.solve(solver=cp.CLARABEL)
    return np.asarray(r.value, dtype=float)


@dataclass(frozen=True)
class OCPBound:
    """The lowest ISE any admissible command sequence reaches on an obstacle-free scenario (:func:`ocp_bound`)."""

    scenario: str
    ise: float
    status: str
    """IPOPT's ('optimal', or its return status when it did not converge)"""
    n_steps: int
    """control periods of the horizon"""
    limits: dict
    """the command limits it was solved under (``u_max``, ``w_max``, ``wheel_max`` or None)"""


@dataclass(frozen=True)
class Direction:
    """A principal direction of the quadratic model: its curvature, and the direction (unit, in log-gains)."""

    curvature: float
    direction: dict
    """gain name -> component"""


@dataclass(frozen=True)
class Sensitivity:
    """What :func:`sensitivity` found around a point: a convex quadratic model of J in log-gains, and the box of
    gains that loses at most ``loss`` of J, checked by simulating its corners (``ok`` False: too few feasible
    samples to fit one, and ``reason`` says so; the model's fields are then None)."""

    ok: bool
    J0: float | None
    """J at the point"""
    reason: str = ""
    around: str | None = None
    """the row it was computed around"""
    radius: float | None = None
    """half-width of the sampling box in log-gains (halved until half the samples were feasible)"""
    n_samples: int | None = None
    n_feasible: int | None = None
    r2: float | None = None
    """the model's fit to the feasible samples"""
    gradient: dict | None = None
    hessian: list | None = None
    eigenvalues: list | None = None
    most_sensitive: Direction | None = None
    least_sensitive: Direction | None = None
    loss: float | None = None
    """the relative loss the tolerance box may cost"""
    box_log_halfwidth: dict | None = None
    box: dict | None = None
    """gain name -> [low, high] of the tolerance box"""
    box_capped: list | None = None
    """per gain: the box's half-width reached its cap (the model is not extrapolated far beyond its samples)"""
    predicted_max_loss: float | None = None
    simulated_max_loss: float | None = None
    """over the corners that have a score (None: none has)"""
    corners_feasible: int | None = None
    corners: int | None = None


def sensitivity(objective, x_best, *, radius: float = 0.2, n_samples: int = 48, loss: float = 0.05,
                seed: int = 0, r_cap: float = 1.5) -> Sensitivity:
    """Quadratic model of J around ``x_best`` in log-gains, and its tolerance box.

    Parameters
    ----------
    objective : Objective
        The study's training objective (rule settings in ``x_best`` stay fixed).
    x_best : array
        Physical vector of the objective's space (gains first).
    radius : float
        Half-width of the sampling box in log-gains (0.2: about +-22 %).
    loss : float
        Relative loss the tolerance box may cost (0.05: 5 %).
    """
    from scipy.stats import qmc

    x_best = np.asarray(x_best, dtype=float)
    y0 = np.log(x_best[:N_GAINS])
    ev0 = objective.evaluate_x([x_best])
    J0 = float(ev0.value[0])
    # Gains at a constraint's edge (a clearance just at its minimum) leave few feasible
    # samples: halve the sampling box until at least half of them are feasible.
    for _ in range(4):
        U = qmc.scale(qmc.LatinHypercube(d=N_GAINS, seed=seed).random(n_samples), -radius, radius)
        X = np.tile(x_best, (n_samples, 1))
        X[:, :N_GAINS] = np.exp(y0 + U)
        ev = objective.evaluate_x(X)
        keep = ev.feasible
        if keep.sum() >= n_samples // 2:
            break
        radius /= 2
    D, J = U[keep], ev.value[keep]
    if len(J) < 16:
        return Sensitivity(ok=False, J0=J0, reason=f"only {len(J)} of {n_samples} samples were feasible down to a "
                           f"radius of {radius:.3g} in log-gains")
    r_cap = min(r_cap, 4 * radius)  # do not extrapolate the model far beyond its samples
    c, g, H, r2 = _fit_quadratic(D, J)
    w, V = np.linalg.eigh(H)
    r = _largest_box(g, H, loss * J0, r_cap)
    # Check the box: simulate its corners.
    corners = np.array(list(itertools.product((-1.0, 1.0), repeat=N_GAINS))) * r
    Xc = np.tile(x_best, (len(corners), 1))
    Xc[:, :N_GAINS] = np.exp(y0 + corners)
    evc = objective.evaluate_x(Xc)
    pred = c + corners @ g + 0.5 * np.einsum("ni,ij,nj->n", corners, H, corners)

    def direction(vec):
        vec = vec / np.linalg.norm(vec)
        vec = vec * np.sign(vec[np.argmax(np.abs(vec))])
        return {n: float(v) for n, v in zip(GAIN_NAMES, vec)}

    return Sensitivity(
        ok=True, J0=J0, radius=radius, n_samples=n_samples, n_feasible=int(keep.sum()), r2=r2,
        gradient={n: float(v) for n, v in zip(GAIN_NAMES, g)}, hessian=H.tolist(), eigenvalues=w.tolist(),
        most_sensitive=Direction(float(w[-1]), direction(V[:, -1])),
        least_sensitive=Direction(float(w[0]), direction(V[:, 0])), loss=loss,
        box_log_halfwidth={n: float(v) for n, v in zip(GAIN_NAMES, r)},
        box={n: [float(x_best[j] * math.exp(-r[j])), float(x_best[j] * math.exp(r[j]))]
             for j, n in enumerate(GAIN_NAMES)},
        box_capped=[bool(v >= r_cap - 1e-6) for v in r], predicted_max_loss=float(pred.max() / J0 - 1),
        # Over the corners that have a score (a corner that touches an obstacle has none).
        simulated_max_loss=(float(np.max(evc.value[evc.feasible]) / J0 - 1) if evc.feasible.any() else None),
        corners_feasible=int(evc.feasible.sum()), corners=len(corners))
