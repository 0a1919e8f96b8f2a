"""The deployable controller: the law as a small stateful class a ROS 2 node calls once per control period.

:class:`SMCController` keeps the law's memory (:func:`~smc_tune.runtime.law.law_update`) between calls and
takes the pose, the reference and the scan features of one period; :class:`~smc_tune.runtime.deploy.SafeController`
wraps it with the checks a robot needs.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable

import numpy as np

from .law import law_memory, law_params, law_update, reference_rate, reference_runs
from .ops import NP
from .params import load_gains, read_parameters, reference_of
from .records import BIG_RANGE, ControllerSettings, Gains
from .scan import check_frame, check_scan, scan_features

__all__ = ["SMCController"]


Reference = Callable[[float], tuple]


class SMCController:
    """The paper's sliding-mode law with the avoidance rule, for deployment.

    Parameters
    ----------
    gains : Gains or sequence of 4 floats
        ``(lambda_p, lambda_i, lambda_d, k)``.
    settings : ControllerSettings, optional
        Defaults follow the paper.
    reference : callable, optional
        ``reference(t) -> (h_d, h_d_dot)`` with two-vectors [m], [m/s].  If
        omitted, pass ``reference=`` to every :meth:`step`.

    Examples
    --------
    Regulate the tracked point to (1, 0) from the origin:

    >>> ctrl = SMCController([1.0, 0.5, 0.0, 0.0],
    ...                      reference=lambda t: ((1.0, 0.0), (0.0, 0.0)))
    >>> u, w = ctrl.step(0.0, (0.0, 0.0, 0.0))
    >>> round(u, 3), round(w, 3)   # 0.5 * 0.9 m error, straight ahead
    (0.22, 0.0)
    """

    def __init__(self, gains, settings: ControllerSettings | None = None,
                 reference: Reference | None = None):
        if not isinstance(gains, Gains):
            gains = Gains.from_array(gains)
        self.gains = gains
        self.settings = settings or ControllerSettings()
        self.reference = reference
        self._P = law_params(gains, self.settings)
        self.reset()

    @property
    def rate_warning(self) -> str | None:
        """Why these gains may chatter at this control rate, or ``None``: outside :meth:`Gains.stable_rates` the
        law's sampled loop is unstable on a plant without lag (Gazebo), and its w flips sign every period there
        (the real robot's wheel lag may hide it)."""
        lo, hi = self.gains.stable_rates()
        f = self.settings.control_rate
        if lo < f < hi:
            return None
        return (f"control_rate {f:g} Hz is outside {lo:.3g}-{hi:.3g} Hz, where these gains' sampled loop is stable "
                f"without wheel lag (4 lambda_d + T^2 lambda_i < 2 T lambda_p): expect w to flip sign every period "
                f"in Gazebo; run at a rate inside it, or tune with search.discrete_margin")

    @classmethod
    def from_file(cls, path, reference: Reference | None = None) -> "SMCController":
        """Build the controller from an exported gains file (ROS 2 YAML or JSON).

        Without ``reference`` the exported one (the study's first training
        scenario) is used.
        """
        gains, settings = load_gains(path, with_settings=True)
        if reference is None:
            reference = reference_of(read_parameters(path))
        return cls(gains, settings, reference=reference)

    def configure(self, gains, settings: ControllerSettings | None = None) -> None:
        """Take new gains (and settings) from the next :meth:`step` on, keeping the law's memory (the integral,
        the derivative history, the avoidance state): what ``ros2 param set`` does on the node.  ``gains`` is
        checked as :class:`Gains` checks it (the root condition); the control rate cannot change."""
        if not isinstance(gains, Gains):
            gains = Gains.from_array(gains)
        settings = settings or self.settings
        if settings.control_rate != self.settings.control_rate:
            raise ValueError("control_rate cannot change while the controller runs")
        P = law_params(gains, settings)
        self.gains, self.settings, self._P = gains, settings, P

    def reset(self) -> None:
        """Forget the integral, the derivative history and the avoidance state."""
        self._mem = law_memory(())
        self._t_prev: float | None = None
        self._t_lost = 0.0  # time the reference's clock has held (wait) [s]
        self.last = {}

    @property
    def reference_time(self) -> float | None:
        """The reference's clock at the last step [s]: the step's time less the time it held (``wait``)."""
        return None if self._t_prev is None else self._t_prev - self._t_lost

    @property
    def avoiding(self) -> bool:
        """True while the avoidance rule is in command."""
        return bool(self._mem["mode"] > 0.5)

    def step(self, t: float, pose, scan=None, reference=None, **scan_fields) -> tuple[float, float]:
        """Compute the command for one control period.

        Parameters
        ----------
        t : float
            Time [s] of the measurement.
        pose : (x, y, psi)
            Axle-centre pose [m, m, rad] (odometry).
        scan : array of ranges, optional
            LaserScan ``ranges``; ``None`` means no obstacle information.
        reference : (h_d, h_d_dot), optional
            The reference at ``t`` (else the callable given at construction, evaluated at
            :attr:`reference_time`: with the rule's ``wait`` its clock slows to ``wait_rate`` while the robot
            avoids and for ``settle_time`` after, and ``h_d_dot`` with it).
        **scan_fields
            ``angle_min``, ``angle_increment``, ``range_min``, ``range_max`` of
            the LaserScan message, when not the LDS-01's (any beam count:
            :func:`check_scan`), and ``frame``: the scan frame's pose in the frame the rule was tuned in, when
            they differ (:func:`scan_features`, :func:`scan_frame`).

        Returns
        -------
        (u, w) : floats
            Linear [m/s] and angular [rad/s] velocity command.
        """
        # A reference that waits: its clock slowed over the last period if the law was not settled.
        rate = float(reference_rate(NP, self._P, reference_runs(NP, self._P, self._mem["t_wait"], self._mem["mode"])))
        if self._t_prev is not None and rate < 1.0 and float(t) > self._t_prev:
            self._t_lost += (1.0 - rate) * (float(t) - self._t_prev)
        if reference is None:
            if self.reference is None:
                raise ValueError("no reference: pass reference= to step() or to the constructor")
            reference = self.reference(float(t) - self._t_lost if self._t_lost else t)
        hd, hd_dot = reference
        hd_dot = (hd_dot[0] * rate, hd_dot[1] * rate)
        x, y, psi = (float(v) for v in pose)
        vals = (float(t), x, y, psi, float(hd[0]), float(hd[1]), float(hd_dot[0]), float(hd_dot[1]))
        if not all(math.isfinite(v) for v in vals):
            raise ValueError(f"step() needs finite time, pose and reference, got t={t}, pose={tuple(pose)}, "
                             f"reference={tuple(hd)}, {tuple(hd_dot)}")
        c, s = math.cos(psi), math.sin(psi)
        a = self.settings.a
        e = (float(hd[0]) - (x + a * c), float(hd[1]) - (y + a * s))
        dt = self.settings.period if self._t_prev is None else float(t) - self._t_prev
        if dt <= 0:
            raise ValueError(f"time must increase between steps (dt = {dt})")
        av = self.settings.avoidance
        if scan is None or not av.enabled:
            feat = (np.float64(BIG_RANGE), np.float64(0.0), np.float64(0.0))
        else:
            fields = dict(scan_fields)
            frame = fields.pop("frame", None)
            check_scan(len(scan), **fields)
            if frame is not None:
                frame = check_frame(frame)
            feat = scan_features(scan, av, **fields, frame=frame)
        u, w, mem, info = law_update(
            NP, self._P, self._mem, e, (float(hd_dot[0]), float(hd_dot[1])), (c, s), dt,
            feat, sig=self.settings.sig, invalid=av.invalid, avoidance=av.enabled,
        )
        self._mem = mem
        self._t_prev = float(t)
        self.last = {**{k: float(v) for k, v in info.items()},
                     **dict(zip(("d_near", "theta_near", "invalid_any"), (float(v) for v in feat)))}
        return float(u), float(w)

    def to_dict(self) -> dict:
        """Gains and settings as plain data."""
        return {"gains": dataclasses.asdict(self.gains), "settings": dataclasses.asdict(self.settings)}

    def __repr__(self) -> str:
        g = self.gains
        return (f"SMCController(lambda_p={g.lambda_p:g}, lambda_i={g.lambda_i:g}, "
                f"lambda_d={g.lambda_d:g}, k={g.k:g}, sig={self.settings.sig!r})")
