"""Replay a simulated run through the deployable controller, as a robot would feed it (shared by tests)."""

from smc_tune.model.lidar import LidarConfig, raycast, sensor_pose
from smc_tune.runtime.controller import SMCController
from smc_tune.sim import simulate


def replay(gains, scenario, cfg):
    """Simulate ``gains`` on ``scenario`` (numpy engine, traces), then step an :class:`SMCController` with the
    traced poses and the scans the LDS-01 would publish from them; yields ``(k, trace, (u, w), controller)`` per
    control instant."""
    res = simulate([gains], [scenario], cfg, engine="numpy", traces=True)
    tr = {k: v[0, 0] for k, v in res.traces.items()}
    ctrl = SMCController(gains, cfg.controller, reference=scenario.reference_fn())
    lid = LidarConfig()
    scan = None
    for k in range(len(tr["t"])):
        if k % round(cfg.controller.control_rate / cfg.plant.scan_rate) == 0:
            sx, sy = sensor_pose(tr["x"][k], tr["y"][k], tr["c"][k], tr["s"][k], lid.offset_x)
            scan = raycast([sx], [sy], [tr["psi"][k]], scenario.obstacle_list(), lid)[0]
        yield k, tr, ctrl.step(tr["t"][k], (tr["x"][k], tr["y"][k], tr["psi"][k]), scan), ctrl
