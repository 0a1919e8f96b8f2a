"""Recorded commands through the plant, open loop: the wheels, the true pose and the odometry.

What the closed loop of :mod:`smc_tune.sim.step` does after the law has
spoken, for commands that come from a recording instead of the law: each
``cmd_vel`` is truncated to 0.01 steps and clipped as the firmware does
(:func:`smc_tune.model.robot.wheel_speeds`), reaches the wheels ``cmd_latency`` after
it was sent (on the first grid instant at or after its arrival), and each wheel
follows it through its first-order lag; the encoders measure the wheels with
the nominal radius and track (odometry), the robot moves with the true ones
(``wheel_scale_*``, ``track_scale``, systematic slip).  Random slip is not
replayed (a replay predicts the mean motion).

Two uses: :mod:`smc_tune.recordings.calibrate` fits the timing and the wheels of a
recording on a fine grid (:func:`wheel_targets`, :func:`wheel_response`), and
``smc-tune compare`` predicts the recorded poses (:func:`replay`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np
from scipy.signal import lfilter

from ..model.plant import PlantConfig, lag_alpha
from ..model.robot import RobotConfig, wheel_speeds
from ..runtime.ops import NP
from ..runtime.records import ControllerSettings

__all__ = ["wheel_targets", "wheel_response", "replay", "Trajectory"]

EPS_T = 1e-9  # as the simulator's queues: an arrival exactly on a grid instant counts there


def _limits(plant: PlantConfig, robot: RobotConfig, limits: str | None = None, quantize: bool | None = None):
    pl = plant if limits is None else plant.replace(limits=limits)
    R = SimpleNamespace(u_max=min(pl.u_max, 1e9), w_max=min(pl.w_max, 1e9),
                        wheel_max=1e9 if pl.wheel_max is None else pl.wheel_max, track=robot.track)
    return R, (plant.quantize if quantize is None else quantize)


def wheel_targets(t_send, u, w, plant: PlantConfig, robot: RobotConfig, dt: float, n: int, *,
                  limits: str | None = None, quantize: bool | None = None):
    """Per-wheel targets ``(vr, vl)`` on the grid ``t_i = i dt`` (``i < n``) before the command latency.

    Command ``k`` (sent at ``t_send[k]``) holds from the first grid instant at or
    after ``t_send[k]`` until the next one; before the first command the targets
    are 0 (the robot at rest).  ``limits`` and ``quantize`` override the plant's.
    """
    R, q = _limits(plant, robot, limits, quantize)
    vr, vl = wheel_speeds(NP, R, np.asarray(u, float), np.asarray(w, float), quantize=q)
    first = np.ceil(np.asarray(t_send, float) / dt - EPS_T).astype(np.int64)
    idx = np.searchsorted(first, np.arange(n), side="right") - 1  # the newest command at each instant
    ok = idx >= 0
    out_r, out_l = np.zeros(n), np.zeros(n)
    out_r[ok], out_l[ok] = np.asarray(vr)[idx[ok]], np.asarray(vl)[idx[ok]]
    return out_r, out_l


def wheel_response(targets, latency_steps: int, lag_tau: float, dt: float):
    """Each wheel's speed on the grid: the targets ``latency_steps`` later, through the lag (as the simulator).

    ``w_i = w_{i-1} + alpha (T_{i - L} - w_{i-1})`` with the plant's ``alpha``
    (:meth:`~smc_tune.model.plant.PlantConfig.lag_alpha`): the speed held over ``[t_i, t_i + dt)``.
    """
    alpha = lag_alpha(lag_tau, dt)
    out = []
    for T in targets:
        L = int(latency_steps)
        Ts = np.concatenate([np.zeros(L), T[:len(T) - L]]) if L > 0 else T
        out.append(lfilter([alpha], [1.0, alpha - 1.0], Ts) if alpha < 1.0 else Ts.copy())
    return out


def _integrate(u, w, dt, x0, y0, psi0):
    """Poses at the grid instants of a velocity sequence held over each step (exact arcs)."""
    psi = psi0 + np.concatenate([[0.0], np.cumsum(w * dt)])
    th = w * dt
    small = np.abs(th) < 1e-4
    ths = np.where(small, 1.0, th)
    f1 = np.where(small, 1.0 - th * th / 6.0, np.sin(th) / ths)
    f2 = np.where(small, th / 2.0 - th ** 3 / 24.0, (1.0 - np.cos(th)) / ths)
    c, s = np.cos(psi[:-1]), np.sin(psi[:-1])
    d = u * dt
    x = x0 + np.concatenate([[0.0], np.cumsum(d * (c * f1 - s * f2))])
    y = y0 + np.concatenate([[0.0], np.cumsum(d * (s * f1 + c * f2))])
    return x, y, psi


@dataclass
class Trajectory:
    """Poses on the grid ``t = t0 + i dt``: the true pose (``x, y, psi``) and the odometry's (``xo, yo, psio``)."""

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    psi: np.ndarray
    xo: np.ndarray
    yo: np.ndarray
    psio: np.ndarray
    u: np.ndarray  #: encoder linear velocity over each step
    w: np.ndarray

    def at(self, t, which: str = "odom"):
        """``(x, y, psi)`` at times ``t`` (the grid instant at or before each)."""
        i = np.clip(np.floor((np.asarray(t, float) - self.t[0]) / (self.t[1] - self.t[0]) + 1e-6).astype(int),
                    0, len(self.t) - 1)
        if which == "odom":
            return self.xo[i], self.yo[i], self.psio[i]
        return self.x[i], self.y[i], self.psi[i]


def replay(t_send, u, w, plant: PlantConfig, robot: RobotConfig | None = None, *, start=(0.0, 0.0, 0.0),
           t0: float = 0.0, t_end: float | None = None, dt: float | None = None,
           control_rate: float | None = None) -> Trajectory:
    """Commands sent at ``t_send`` (from ``t0``, the robot at rest at ``start``) through the plant.

    ``dt``: the grid (default the plant's physics step at ``control_rate``, as the simulator takes it:
    :meth:`~smc_tune.model.plant.PlantConfig.physics_hz`; ``control_rate`` defaults to the controller's).
    """
    robot = robot or RobotConfig()
    rate = ControllerSettings().control_rate if control_rate is None else control_rate
    dt = dt or 1.0 / plant.physics_hz(rate)
    t_send = np.asarray(t_send, float) - t0
    t_end = (float(np.max(t_send)) + 1.0 if t_end is None else t_end - t0)
    n = int(math.ceil(t_end / dt - 1e-9))
    T = wheel_targets(t_send, u, w, plant, robot, dt, n)
    L = int(math.ceil(plant.cmd_latency / dt - 1e-9))
    wr, wl = wheel_response(T, L, plant.lag_tau, dt)
    ue, we = 0.5 * (wr + wl), (wr - wl) / robot.track
    gr = wr * plant.wheel_scale_right * (1.0 - plant.slip_right)
    gl = wl * plant.wheel_scale_left * (1.0 - plant.slip_left)
    ut, wt = 0.5 * (gr + gl), (gr - gl) / (robot.track * plant.track_scale)
    x, y, psi = _integrate(ut, wt, dt, *start)
    xo, yo, psio = _integrate(ue, we, dt, *start)
    t = t0 + dt * np.arange(n + 1)
    return Trajectory(t=t, x=x, y=y, psi=psi, xo=xo, yo=yo, psio=psio, u=np.append(ue, ue[-1:]),
                  w=np.append(we, we[-1:]))
