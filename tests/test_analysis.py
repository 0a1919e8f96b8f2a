import math

import numpy as np
import pytest

from smc_tune.model.scenario import load_scenario
from smc_tune.sim import SimConfig, simulate
from smc_tune.tuning.analysis import _fit_quadratic, _largest_box, guess_from_traces, ocp_bound


def test_quadratic_fit_recovers_a_known_psd_model():
    rng = np.random.default_rng(0)
    H = np.array([[4.0, 1.0, 0, 0], [1.0, 2.0, 0, 0], [0, 0, 1.0, 0], [0, 0, 0, 0.0]])
    g = np.array([0.1, -0.2, 0.0, 0.3])
    D = rng.uniform(-0.3, 0.3, (60, 4))
    J = 2.0 + D @ g + 0.5 * np.einsum("ni,ij,nj->n", D, H, D)
    c, g2, H2, r2 = _fit_quadratic(D, J)
    assert c == pytest.approx(2.0, abs=1e-5)
    np.testing.assert_allclose(g2, g, atol=1e-4)
    np.testing.assert_allclose(H2, H, atol=1e-3)
    assert r2 > 0.999999


def test_largest_box_of_a_diagonal_quadratic_has_a_closed_form():
    # max sum(log r) s.t. sum(h_i r_i^2)/2 <= budget  =>  r_i^2 = 2 budget / (d h_i).
    h = np.array([4.0, 1.0, 0.25, 9.0])
    budget = 0.1
    r = _largest_box(np.zeros(4), np.diag(h), budget, r_cap=10.0)
    np.testing.assert_allclose(r, np.sqrt(2 * budget / (4 * h)), rtol=1e-4)


def test_ocp_bound_is_below_every_law_and_its_commands_are_admissible():
    sc = load_scenario("point_regulation")
    cfg = SimConfig()
    res = simulate([[1.0, 0.5, 1e-6, 0.01], [3.0, 2.0, 0.01, 0.05]], [sc], cfg, engine="numpy", traces=True)
    tr = {k: v[0, 0] for k, v in res.traces.items()}
    b = ocp_bound(sc, cfg, guess=guess_from_traces(tr))
    assert b.status == "optimal"
    assert b.ise <= res.metrics["ise"].min() + 1e-9
    # A lower bound from geometry: the tracked point moves at most 0.22 m/s toward the goal,
    # so |e(t)| >= |e0| - 0.22 t.  ISE >= sum over samples of that, squared.
    e0 = math.hypot(1.0 - 0.1, 0.5)
    t = np.arange(300) * 0.1
    floor = np.sum(np.maximum(e0 - 0.22 * t, 0.0) ** 2) * 0.1
    assert b.ise >= floor * 0.9


def test_ocp_bound_rejects_obstacles():
    with pytest.raises(ValueError, match="obstacles"):
        ocp_bound(load_scenario("paper_circle"), SimConfig())


def test_sensitivity_of_a_known_quadratic_recovers_its_curvature_and_closed_form_box():
    """On J(y) = J0 + y' diag(h) y / 2 in log-gains around x (y = log gains - log x), the record gives J0, the
    stiffest gain as the most sensitive direction, and the box r_i = sqrt(2 loss J0 / (4 h_i)) whose corners lose
    exactly ``loss``."""
    from types import SimpleNamespace

    from smc_tune.tuning.analysis import Sensitivity, sensitivity

    x0 = np.array([1.5, 0.8, 0.01, 0.05])
    h, J0, loss = np.array([4.0, 1.0, 0.25, 2.0]), 2.0, 0.05

    class Quadratic:
        def evaluate_x(self, X):
            y = np.log(np.asarray(X, dtype=float)) - np.log(x0)
            v = J0 + 0.5 * np.einsum("ni,i,ni->n", y, h, y)
            return SimpleNamespace(value=v, feasible=np.ones(len(v), dtype=bool))

    s = sensitivity(Quadratic(), x0, loss=loss, seed=1)
    assert isinstance(s, Sensitivity) and s.ok and s.J0 == pytest.approx(J0)
    assert s.r2 > 0.9999 and np.allclose(np.diag(s.hessian), h, atol=1e-3)
    assert max(s.most_sensitive.direction.items(), key=lambda kv: abs(kv[1]))[0] == "lambda_p"
    assert s.most_sensitive.curvature == pytest.approx(4.0, rel=1e-3)
    r = np.sqrt(2 * loss * J0 / (4 * h))
    np.testing.assert_allclose(list(s.box_log_halfwidth.values()), r, rtol=1e-3)
    assert s.predicted_max_loss == pytest.approx(loss, rel=1e-3) and s.simulated_max_loss == pytest.approx(loss, rel=1e-3)
    assert s.corners == s.corners_feasible == 16
