import math

import numpy as np
import pytest

from smc_tune.model.plant import PlantConfig, load_profile
from smc_tune.model.robot import RobotConfig
from smc_tune.model.scenario import list_scenarios, load_scenario, scenario_from_dict
from smc_tune.runtime.records import AvoidanceSettings, ControllerSettings
from smc_tune.sim import DIVERGED_VALUE, METRICS, SimConfig, simulate
from smc_tune.sim.engines import NumpyEngine
from smc_tune.sim.layout import Layout, Structure

G = np.array([[1.0, 0.5, 1e-6, 0.01], [2.0, 0.8, 0.05, 0.05], [0.7, 0.3, 0.1, 0.0]])


def _close(a, b):
    # The engines agree to the last bit (NaN: a contact, in both).
    for k in METRICS:
        np.testing.assert_array_equal(a.metrics[k], b.metrics[k], err_msg=k)


def _early(kind: str, duration: float = 12.0):
    """``line_obstacle`` with its obstacle (a box, or a cylinder) met within the first 12 s: short runs that
    still take avoidance decisions and touch (the numpy engine steps every beam, so its runs are kept short)."""
    d = load_scenario("line_obstacle").model_dump(mode="json")
    ob = ({"kind": "box", "center": [0.42, 0.0], "size": [0.1, 0.1], "yaw": 0.3} if kind == "box"
          else {"kind": "circle", "center": [0.42, 0.02], "radius": 0.05})
    d.update(name=f"line_{kind}_early", duration=duration, obstacles=[ob])
    return scenario_from_dict(d)


def _short(name: str, duration: float = 12.0):
    return load_scenario(name).model_copy(update={"duration": duration, "settle_time": min(10.0, duration / 2)})


def test_batch_equals_rollouts_one_by_one():
    scs = [_short("paper_circle", 25.0), _short("line_obstacle", 25.0)]  # the paper's gains touch at 20.7 s
    batch = simulate(G, scs, engine="numpy", config=SimConfig())
    for b in range(len(G)):
        for m, sc in enumerate(scs):
            one = simulate(G[b:b + 1], [sc], engine="numpy", config=SimConfig())
            for k in METRICS:
                np.testing.assert_allclose(batch.metrics[k][b, m], one.metrics[k][0, 0], rtol=1e-12,
                                           atol=1e-12, err_msg=k)


BURGER = load_profile("burger")
CONFIGS = {
    "paper": SimConfig(),
    "latency_lag_quantised": SimConfig(plant=PlantConfig(cmd_latency=0.2, lag_tau=0.15, quantize=True,
                                                         limits="firmware"),
                                       robot=RobotConfig(footprint="circle")),
    "sat_hysteresis_away": SimConfig(controller=ControllerSettings(
        sig="sat", phi=0.02, anti_windup=True, derivative_filter_tau=0.2,
        avoidance=AvoidanceSettings(release=0.3, hold_time=1.0, turn="away"))),
    "tanh_too_close": SimConfig(controller=ControllerSettings(
        sig="tanh", avoidance=AvoidanceSettings(invalid="too_close"))),
    "wide_sector_noise_snapshot": SimConfig(plant=PlantConfig(noise_sigma=0.02, scan_drop=0.2, scan_phase=0.1),
                                            controller=ControllerSettings(avoidance=AvoidanceSettings(
                                                sector_deg=270.0, turn="away"))),
}
# The full realism of the burger profile, and every option it leaves at rest, on short runs (the numpy
# engine steps at 100 Hz).
REALISTIC = {
    "burger": SimConfig(plant=BURGER),
    "burger_every_option": SimConfig(
        plant=BURGER.replace(scan_phase=0.07, scan_drop=0.3, slip_left=0.05, slip_right=-0.03,
                             wheel_scale_left=1.02, wheel_scale_right=0.97, track_scale=1.04,
                             cmd_latency=0.13, odom_latency=0.06, scan_latency=0.21, control_jitter=0.008),
        controller=ControllerSettings(avoidance=AvoidanceSettings(sector_deg=360.0, invalid="too_close",
                                                                  turn="away", hold_time=0.5))),
    # The remote-PC plant (jittered latencies) with a reference that waits.
    "burger_remote_waiting": SimConfig(
        plant=load_profile("burger_remote"),
        controller=ControllerSettings(avoidance=AvoidanceSettings(wait="during", wait_rate=0.4, settle_time=0.7))),
}


@pytest.mark.parametrize("name", list(CONFIGS))
def test_compiled_engine_equals_numpy(name):
    cfg = CONFIGS[name]
    scs = list_scenarios()
    if cfg.plant.noise_sigma > 0:  # the numpy engine casts every beam: short runs that meet obstacles early
        scs = [_early("box"), _early("circle"), _short("figure_eight"), _short("point_regulation")]
    a = simulate(G, scs, cfg, engine="numpy")
    b = simulate(G, scs, cfg, engine="casadi")
    _close(a, b)
    assert b.engine == "casadi"


@pytest.mark.parametrize("name", list(REALISTIC))
def test_compiled_engine_equals_numpy_with_every_realism_option(name):
    cfg = REALISTIC[name]
    scs = [_short("random_obstacles"), _early("box"), _early("circle")]
    a = simulate(G, scs, cfg, engine="numpy", seed=5)
    b = simulate(G, scs, cfg, engine="casadi", seed=5)
    _close(a, b)
    assert np.any((a.metrics["collided"] > 0.5) | (a.metrics["n_avoid"] > 0))


def test_compiled_engine_at_100_hz_and_threads():
    cfg = SimConfig(controller=ControllerSettings(control_rate=100.0))
    sc = _short("paper_circle", 30.0)  # the first box is met at 19-31 s
    a = simulate(G, [sc], cfg, engine="numpy")
    b = simulate(G, [sc], cfg, engine="casadi", n_threads=2)
    c = simulate(G, [sc], cfg, engine="casadi", n_threads=1)
    _close(a, b)
    _close(b, c)


def test_same_seed_same_numbers_other_seed_other_draws():
    cfg = SimConfig(plant=BURGER)
    a = simulate(G, ["paper_circle_free"], cfg, seed=3)
    b = simulate(G, ["paper_circle_free"], cfg, seed=3)
    _close(a, b)
    c = simulate(G, ["paper_circle_free"], cfg, seed=4)
    assert not np.allclose(a.metrics["ise"], c.metrics["ise"], rtol=1e-9, atol=0)
    # Every gain vector meets the same draws (common random numbers): the draws follow the case, not the row.
    d = simulate(G[::-1], ["paper_circle_free"], cfg, seed=3)
    np.testing.assert_array_equal(d.metrics["ise"][::-1], a.metrics["ise"])


def test_divergence_is_flagged_and_finite():
    sc = load_scenario("paper_circle_free")
    cfg = SimConfig()
    S = Structure.of(cfg, 0, 0)
    L = Layout(S)
    Z0 = L.initial_state([sc], 1, cfg)
    Z0[L.si["x"]] = math.nan
    Pm = L.param_matrix(G[:1], cfg, [sc])
    Z = NumpyEngine(L).run(Z0, Pm, 50)
    from smc_tune.sim import _finalize

    m = _finalize(L, Z, 1, 1, [sc.duration])
    assert m["diverged"][0, 0] == 1.0
    assert m["divergence_time"][0, 0] == 0.0
    for k in ("ise", "iae", "effort", "chattering"):
        assert np.isfinite(m[k][0, 0])
    assert m["ise"][0, 0] == DIVERGED_VALUE


def test_traces_have_the_documented_shape():
    r = simulate(G[:2], ["paper_circle", "point_regulation"], traces=True, config=SimConfig())
    assert r.traces["x"].shape == (2, 2, 900)
    # point_regulation lasts 30 s: metrics stop there even though the batch ran 90 s.
    t = r.traces["t"][0, 1]
    e2 = r.traces["ex"][0, 1] ** 2 + r.traces["ey"][0, 1] ** 2
    assert r.metrics["ise"][0, 1] == pytest.approx(np.sum(e2[t < 30 - 1e-9]) * 0.1, rel=1e-12)


def test_bad_engine_requests_are_clear():
    from smc_tune.errors import InputError

    with pytest.raises(InputError, match="engine"):
        simulate(G, ["paper_circle"], engine="gpu", config=SimConfig())
    with pytest.raises(InputError, match="lidar"):
        simulate(G, ["paper_circle"], lidar="sonar", config=SimConfig())
    with pytest.raises(InputError, match="noise"):
        simulate(G, ["paper_circle"], SimConfig(plant=BURGER), lidar="geometric")
    with pytest.raises(InputError, match="plants"):
        simulate(G, ["paper_circle"], plants=[BURGER, BURGER], config=SimConfig())


def test_traces_of_both_engines_agree():
    sc = _early("box")
    cfg = SimConfig(plant=BURGER)
    a = simulate(G[:1], [sc], cfg, engine="numpy", traces=True)
    b = simulate(G[:1], [sc], cfg, traces=True)
    for k in a.traces:
        if k != "d_near":  # beyond the reach of the rule the compiled engine does not compute it
            np.testing.assert_array_equal(a.traces[k], b.traces[k], err_msg=k)


def test_a_scenario_meets_the_same_draws_in_any_batch():
    # Draws are keyed on the scenario (a hash of its name), not on its position in the batch.
    cfg = SimConfig(plant=BURGER)
    alone = simulate(G[:1], ["figure_eight"], cfg, seed=2)
    among = simulate(G[:1], ["paper_circle_free", "point_regulation", "figure_eight"], cfg, seed=2)
    for k in METRICS:
        np.testing.assert_array_equal(alone.metrics[k][:, 0], among.metrics[k][:, 2], err_msg=k)


def test_plant_variations_are_per_rollout_parameters_of_one_kernel():
    # A batch mixing plants (latency, lag, noise, slip, scale, limits, scan phase) gives each rollout what
    # the same plant gives alone: every numeric plant setting is data of the one compiled kernel.
    from smc_tune.sim import Simulator

    plants = [BURGER,
              BURGER.replace(cmd_latency=0.12, lag_tau=0.02, noise_sigma=0.03, scan_phase=0.13),
              BURGER.replace(slip_left=0.04, wheel_scale_right=1.03, track_scale=0.97, limits="spec"),
              BURGER.replace(odom_latency=0.07, control_jitter=0.005, scan_drop=0.25, wheel_max=None)]
    sc = load_scenario("paper_circle").model_copy(update={"duration": 30.0})
    mixed = Simulator([sc] * 4, SimConfig(plant=BURGER), plants=plants, keys=[9] * 4)
    both = mixed.run(G[:2])
    assert mixed._engine is not None and mixed.layout.S.q_cmd == 4  # one kernel, queues for the slowest
    for m, p in enumerate(plants):
        alone = simulate(G[:2], [sc], SimConfig(plant=p), keys=[9])
        for k in METRICS:
            np.testing.assert_array_equal(both.metrics[k][:, m], alone.metrics[k][:, 0], err_msg=f"{k} {m}")


@pytest.mark.parametrize("grain", [1, 8, 64])
def test_rollouts_that_end_at_different_times_give_the_same_numbers_on_any_thread_count(grain, monkeypatch):
    """Whatever thread takes which blocks (``GRAIN``: a thread's share in 1, 8 or 64 parts, so that a thread
    takes all its share at once, a few blocks or one at a time), every number is the one thread's."""
    from smc_tune.sim import Simulator, StopRule
    from smc_tune.sim import engines

    monkeypatch.setattr(engines, "GRAIN", grain)
    # Rows end early (contacts, a stopped candidate) and late: the rows are reordered between chunks.
    cfg = SimConfig(plant=load_profile("ideal"))  # 10 Hz physics: a 500-step chunk is 50 s
    scs = ["paper_circle", "paper_circle_free", "line_obstacle", "point_regulation"]
    rng = np.random.default_rng(grain)
    X = np.vstack([G, [[3.0, 0.5, 1e-4, 0.02], [0.7, 0.3, 1e-5, 0.02]], G * rng.uniform(0.8, 1.2, G.shape)])
    runs = [Simulator(scs, cfg, n_threads=n).run(X, stop=StopRule(allowed=0)).metrics for n in (1, 2, 3)]
    assert runs[0]["stopped"].any() and (runs[0]["stopped"] < 0.5).any()
    for other in runs[1:]:
        for k in list(METRICS) + ["stopped"]:
            np.testing.assert_array_equal(runs[0][k], other[k], err_msg=k)
