"""One shared suite, run against every optimizer."""

import json
import subprocess
import sys

import numpy as np
import pytest

from smc_tune.tuning.objective import Objective
from smc_tune.tuning.optimize import METHODS, minimize
from smc_tune.tuning.space import SearchSpace

BOUNDS = {"lambda_p": (0.2, 5.0), "lambda_i": (0.05, 3.0), "lambda_d": (1e-6, 0.5), "k": (1e-4, 0.2)}
SCEN = ["point_regulation"]
BUDGETS = {"nelder-mead": 60, "cma-es": 60, "casadi": 2}
OPTIONS = {"nelder-mead": {}, "cma-es": {"popsize": 6}, "casadi": {"starts": 2, "max_iter": 15}}


def _problem():
    sp = SearchSpace(BOUNDS, 0.1)
    y0 = np.log([1.0, 1.0, 0.2, 0.01])  # breaks the root condition: 4*0.2 > 0.9
    return sp, Objective(sp, SCEN), y0


@pytest.mark.parametrize("method", list(METHODS))
def test_bounds_root_condition_and_improvement(method):
    sp, obj, y0 = _problem()
    res = minimize(obj, y0, method, budget=BUDGETS[method], seed=3, options=OPTIONS[method])
    x = np.array([res.x[n] for n in sp.names])
    assert np.all(x >= np.exp(sp.lower) * (1 - 1e-9)) and np.all(x <= np.exp(sp.upper) * (1 + 1e-9))
    assert res.root_margin >= 0.1 - 1e-9  # the study's margin is kept
    assert res.feasible
    f0 = obj.evaluate([sp.project(y0)]).value[0]
    assert res.fun < f0
    assert res.n_evaluations <= BUDGETS[method]
    # The reported value is the exact simulator's.
    assert obj.evaluate_x([x]).value[0] == pytest.approx(res.fun, rel=1e-12)


SCRIPT = """
import json, numpy as np
from smc_tune.tuning.objective import Objective
from smc_tune.tuning.optimize import minimize
from smc_tune.tuning.space import SearchSpace
sp = SearchSpace({bounds!r}, 0.1)
obj = Objective(sp, {scen!r})
r = minimize(obj, np.log([1.0, 1.0, 0.2, 0.01]), {method!r}, budget={budget}, seed=7, options={opts!r})
print(json.dumps({{"x": r.x, "fun": r.fun, "n": r.n_evaluations}}))
"""


@pytest.mark.parametrize("method", list(METHODS))
def test_same_seed_reproduces_in_a_fresh_process(method):
    code = SCRIPT.format(bounds=BOUNDS, scen=SCEN, method=method, budget=BUDGETS[method],
                         opts=OPTIONS[method])
    outs = [json.loads(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                                      check=True).stdout.strip().splitlines()[-1]) for _ in range(2)]
    assert outs[0] == outs[1]


def test_unknown_method_and_option_are_named():
    sp, obj, y0 = _problem()
    with pytest.raises(ValueError, match="unknown optimizer 'bfgs'"):
        minimize(obj, y0, "bfgs")
    with pytest.raises(ValueError, match="does not take option.*popsiz"):
        minimize(obj, y0, "cma-es", options={"popsiz": 4})


def test_cma_es_restarts_are_available():
    sp, obj, y0 = _problem()
    res = minimize(obj, y0, "cma-es", budget=80, seed=1, options={"popsize": 4, "restarts": 2,
                                                                   "bipop": True})
    assert res.feasible and res.n_evaluations <= 80


def test_gradient_matches_finite_differences():
    from smc_tune.tuning.gradient import SmoothProblem

    sp = SearchSpace({**BOUNDS, "r_o": (0.12, 0.5)}, 0.05)
    for scen in (["paper_circle_free"], ["paper_circle"]):
        prob = SmoothProblem(Objective(sp, scen))
        y = np.r_[np.log([1.0, 0.5, 1e-5, 0.01]), 0.3]
        g = np.asarray(prob.grad(y)).ravel()
        h = 1e-6
        fd = np.array([(float(prob.f(y + h * e)) - float(prob.f(y - h * e))) / (2 * h) for e in np.eye(5)])
        np.testing.assert_allclose(g, fd, rtol=1e-4, atol=1e-6)


class _Scripted:
    """An objective whose n-th evaluation returns the n-th value of a script (feasible where it is finite)."""

    def __init__(self, values):
        from types import SimpleNamespace

        self.values, self.k, self.race_bound = list(values), 0, None
        self.space = SimpleNamespace(dim=1)

    def evaluate(self, Y):
        from types import SimpleNamespace

        v = np.array(self.values[self.k:self.k + len(Y)], dtype=float)
        self.k += len(Y)
        feas = np.isfinite(v)
        return SimpleNamespace(penalized=np.where(feas, v, 1e9), value=np.where(feas, v, np.nan), y=Y,
                               x=Y, feasible=feas, reason=[""] * len(Y))


def _run_until_stop(tracker, n):
    from smc_tune.errors import BudgetExhausted

    for i in range(n):
        try:
            tracker.evaluate(np.array([[float(i)]]))
        except BudgetExhausted as exc:
            return tracker.n, exc.reason
    return tracker.n, None


def test_stall_stops_after_the_period_without_a_gain_above_the_tolerance():
    """Values 10, 9, then gains of 0.3 % (below the 0.5 % tolerance: the clock is not reset) and nothing: the
    search stops 5 evaluations after the 9 (evaluation 2), at evaluation 7; a gain of 10 % at evaluation 5
    moves the mark there, so it stops at 10; with nothing feasible it runs to the budget."""
    from smc_tune.tuning.optimize import Tracker

    slow = [10.0, 9.0, 8.973, 8.97, 8.97, 8.97, 8.97, 8.97, 8.97, 8.97, 8.97, 8.97]
    n, reason = _run_until_stop(Tracker(_Scripted(slow), 100, stall=(5, 0.005)), 12)
    assert n == 7 and reason.startswith("stagnated") and "for 5 evaluations (best at evaluation 2)" in reason
    jump = [10.0, 9.0, 8.973, 8.97, 8.0, 8.0, 8.0, 8.0, 8.0, 8.0, 8.0, 8.0]
    n, reason = _run_until_stop(Tracker(_Scripted(jump), 100, stall=(5, 0.005)), 12)
    assert n == 10 and "best at evaluation 5" in reason
    n, reason = _run_until_stop(Tracker(_Scripted([np.nan] * 12), 10, stall=(5, 0.005)), 12)
    assert n == 10 and reason == "budget"
    n, reason = _run_until_stop(Tracker(_Scripted(slow), 100), 12)  # no stall test: on to the end
    assert n == 12 and reason is None


@pytest.mark.parametrize("method", ["nelder-mead", "cma-es"])
def test_a_search_that_stalls_says_so_before_its_budget(method):
    sp, obj, y0 = _problem()
    res = minimize(obj, y0, method, budget=400, seed=3, options=OPTIONS[method], stall=12, stall_tol=0.2)
    assert res.stop_reason.startswith("stagnated") and res.n_evaluations < 400
    with pytest.raises(ValueError, match="stall"):
        minimize(obj, y0, method, budget=10, stall=0)


def test_cma_es_trust_keeps_the_gains_near_the_start_and_the_rule_free():
    """``trust``: every gain the search asks for is within ``trust`` of the (projected) start in log-gains (what
    it evaluates is that point projected onto the root condition), it does search that box, and the rule
    coordinates keep their whole range."""
    sp = SearchSpace({**BOUNDS, "r_o": (0.12, 0.4)}, 0.1)
    obj = Objective(sp, ["line_obstacle"])
    y0 = sp.project(np.concatenate([np.log([1.0, 0.3, 0.01, 0.01]), [0.1]]))
    seen = []
    res = minimize(obj, y0, "cma-es", budget=48, seed=2, journal=seen.append,
                   options={"popsize": 8, "sigma0": 0.5, "rule_scale": 2.0, "trust": 0.1})
    Y = np.array([r["y_asked"] for r in seen])
    assert len(Y) == res.n_evaluations == 48
    assert np.abs(Y[:, :4] - y0[:4]).max() <= 0.1 + 1e-12
    assert np.abs(Y[:, :4] - y0[:4]).max() > 0.05  # it does search the box
    assert Y[:, 4].max() - Y[:, 4].min() > 0.3  # the rule roams its whole [0, 1]
    lo, hi = sp.trust_region(y0, None)
    assert np.array_equal(lo, sp.lower) and np.array_equal(hi, sp.upper)
    with pytest.raises(ValueError, match="option trust"):
        minimize(obj, y0, "cma-es", options={"trust": 0.0})


def test_the_method_registry_is_the_one_source_of_a_methods_facts():
    """Each method's options model, library, cost rule and mixed support live on its record: the study's checks,
    the scheduler and the workers read them there."""
    import importlib.util

    from smc_tune.study.workers import worker_modules

    assert set(METHODS) == {"nelder-mead", "cma-es", "casadi"}
    for m in METHODS.values():
        assert importlib.util.find_spec(m.library) is not None
        assert m.library in worker_modules([m.name])
    assert [m.name for m in METHODS.values() if m.mixed] == ["cma-es"]
    # The dispatch cost: the budget, or (IPOPT) 600 rollouts per start, with the options' default start count.
    assert METHODS["cma-es"].cost(1500, {}) == 1500.0
    assert METHODS["casadi"].cost(3, {"starts": 2}) == 1200.0
    assert METHODS["casadi"].cost(3, {}) == 600.0 * METHODS["casadi"].options.model_fields["starts"].default


def test_smc_tune_optimizers_prints_every_option_with_its_default_and_meaning(capsys):
    from smc_tune.cli import main

    assert main(["optimizers"]) == 0
    out = capsys.readouterr().out
    for m in METHODS.values():
        assert f"{m.name} ({m.library})" in out
        for name, f in m.options.model_fields.items():
            assert (f.description or "").strip(), f"{m.name}.{name} has no description"
            default = "none" if f.default is None else repr(f.default)
            assert f"    {name} = {default}: " in out


def test_the_smooth_cost_is_the_objectives_cost_and_refuses_what_it_cannot_smooth(tmp_path):
    """The gradient method's per-case cost is the objective's (the cost plus its weighted metrics, as
    objective.case_costs adds them), computed by hand here; a cost it cannot smooth is refused, at the study's
    load with exit 2 and one message."""
    import yaml

    from smc_tune.errors import InputError
    from smc_tune.study.schema import load_study
    from smc_tune.tuning.gradient import smooth_cost, unsmoothable
    from smc_tune.tuning.objective import CostSpec

    st = {"ise_x": 1.5, "ise_y": 0.25, "iae": 3.0, "itae": 7.0, "effort": 2.0, "tv_u": 0.5, "tv_w": 4.0,
          "t_avoid": 9.0}
    assert smooth_cost(CostSpec(), st) == 1.75
    spec = CostSpec(cost="iae", weights={"effort": 0.5, "chattering": 0.1, "time_avoiding": 2.0})
    assert smooth_cost(spec, st) == pytest.approx(3.0 + 0.5 * 2.0 + 0.1 * 4.5 + 2.0 * 9.0, rel=1e-15)
    assert unsmoothable(CostSpec(cost="ise_track", weights={"tv_w_rate": 1.0})) == ["ise_track", "tv_w_rate"]
    with pytest.raises(ValueError, match="cannot smooth ise_track"):
        smooth_cost(CostSpec(cost="ise_track"), st)
    data = {"name": "g", "scenarios": {"train": ["point_regulation"]}, "objective": {"cost": "ise_track"},
            "optimizers": [{"method": "casadi", "budget": 2}]}
    p = tmp_path / "g.yaml"
    p.write_text(yaml.safe_dump(data))
    with pytest.raises(InputError, match="the gradient method cannot smooth the objective's ise_track"):
        load_study(p)


def test_a_method_on_the_search_contract_gets_a_projected_start_and_its_budget_caught(monkeypatch):
    """A method written to :class:`~smc_tune.tuning.optimize.Search` is handed a feasible start, and may evaluate
    until the budget ends it: :func:`minimize` catches the end and reports it, with the method's notes."""
    from dataclasses import replace

    from smc_tune.tuning import optimize

    sp, obj, y0 = _problem()
    seen = {}

    def walk(tracker, start, seed, **options):  # (a random walk that never stops by itself)
        seen["start"] = start.copy()
        rng = np.random.default_rng(seed)
        tracker.notes.append("walking")
        while True:
            tracker.evaluate(sp.project(start + 0.1 * rng.standard_normal((3, sp.dim))))

    monkeypatch.setitem(optimize.METHODS, "walk", replace(optimize.METHODS["nelder-mead"], name="walk", run=walk))
    res = minimize(obj, y0, "walk", budget=7, seed=1)
    assert np.allclose(seen["start"], sp.project(y0)) and sp.root_margin(np.exp(seen["start"])) >= 0.1 - 1e-9
    assert (res.stop_reason, res.message, res.n_evaluations) == ("budget", "walking", 7)
