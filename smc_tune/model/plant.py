"""The plant as the robot has it: timing, actuation, odometry, slip and sensor noise.

:class:`PlantConfig` holds every realism setting of the simulated TurtleBot3,
one unit per field.  Its defaults are the ``ideal`` plant (the reading of the
paper: the controller sees the true pose and an instantaneous scan at its own
instants, and its command acts at once); named **profiles** are YAML files in
``smc_tune/model/profiles`` (or anywhere, by path), validated like scenarios::

    >>> from smc_tune.model.plant import load_profile
    >>> p = load_profile("burger")
    >>> p.physics_rate, p.odom_rate, p.scan_rolling
    (100.0, 20.0, True)

Timing model (all on the physics grid of ``physics_rate``; an event falls on the
first physics instant at or after its time):

* **control**: the law runs every control period; each callback runs late by a
  uniform ``[0, control_jitter)`` draw (less than one physics step), reads the
  newest odometry and scan messages that have *arrived* by then, and publishes
  ``cmd_vel``;
* **command**: ``cmd_vel`` is truncated to 0.01 steps and clipped (the firmware)
  when it is sent and reaches the wheels ``cmd_latency`` later (plus a uniform
  ``[0, cmd_latency_jitter)`` draw per message, in order: Wi-Fi); each wheel then
  follows its target through a first-order lag ``lag_tau``;
* **odometry**: integrated from the encoders (nominal wheel radius and track)
  on the physics grid, published at ``odom_rate`` and delivered
  ``odom_latency`` later.  The true pose moves with each wheel's true radius
  (``wheel_scale_*``), the true track (``track_scale``) and slip (systematic
  ``slip_*`` and a random ``slip_sigma`` per control period);
* **scan**: with ``scan_rolling`` the LDS-01 turns once per ``1 / scan_rate``
  seconds, starting at ``scan_phase``; beam ``j`` of a rotation is taken at its
  own instant (``j / 360`` of the rotation) from the pose of that physics step,
  and the whole scan is delivered ``scan_latency`` after the rotation ends (plus
  ``[0, scan_latency_jitter)``, in order, as for commands).  A
  scan is lost with probability ``scan_drop``.  Without ``scan_rolling``, the
  scan is an instantaneous snapshot at the scan instants.  Range noise is
  ``noise_sigma`` times a bounded, unit-variance deviate per beam.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from importlib import resources
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from ..errors import InputError
from ..files import format_validation_error, load_yaml, shipped_or_path
from ..runtime.burger import U_MAX, W_MAX
from .lidar import LidarConfig
from .strict import STRICT, refuse_bools

__all__ = ["PlantConfig", "LIMIT_SETS", "load_profile", "load_lidar", "list_profiles", "PROFILE_DIR", "Profile",
           "MAX_LATENCY", "lag_alpha"]

#: Command limits ``(u_max [m/s], w_max [rad/s])`` of the published sets.
LIMIT_SETS = {
    # Specification / teleop (the paper's Table 1).
    "spec": (U_MAX, W_MAX),
    # OpenCR firmware clamp: r * 2 pi * 61/60 and that over half the track.
    "firmware": (0.033 * 2 * math.pi * 61 / 60, 0.033 * 2 * math.pi * 61 / 60 / 0.080),
}

MAX_LATENCY = 1.0
"""Largest latency [s] a plant may have (it sizes the message queues of the kernel)."""

PROFILE_DIR = resources.files("smc_tune.model") / "profiles"


@dataclass(frozen=True)
class PlantConfig:
    """Timing, actuation, odometry and sensor realism of the simulated robot.

    The defaults are the ``ideal`` plant.  Every numeric field may differ per
    rollout in one batch (see :class:`smc_tune.sim.Simulator`).
    """

    physics_rate: float | None = None
    """Rate of the physics grid [Hz]; ``None``: the control rate (one step per period)."""
    limits: Literal["spec", "firmware", "none"] = "spec"
    """Command clip: ``spec`` (0.22 m/s, 2.84 rad/s), ``firmware`` (0.2108, 2.635) or ``none``."""
    wheel_max: float | None = 0.267
    """Each wheel's speed is clipped on its own to this [m/s] (curvature not preserved); ``None``: no clip."""
    quantize: bool = False
    """truncate u and w to 0.01 steps (int32(v * 100) on the wire)"""
    cmd_latency: float = 0.0
    """from cmd_vel to the wheels [s]"""
    lag_tau: float = 0.0
    """first-order lag of each wheel's speed [s]; 0 = none"""
    odom_rate: float | None = None
    """Odometry publication rate [Hz]; ``None``: at every physics step."""
    odom_latency: float = 0.0
    """from an odometry sample to its arrival at the controller [s]"""
    scan_rate: float = 5.0
    """LiDAR rotations (scans) per second [Hz]"""
    scan_rolling: bool = False
    """Each beam at its own instant and pose, the scan delivered after the rotation (else a snapshot)."""
    scan_latency: float = 0.0
    """from the end of a scan to its arrival at the controller [s]"""
    cmd_latency_jitter: float = 0.0
    """Each cmd_vel message arrives up to this much later than ``cmd_latency``, uniformly (Wi-Fi); messages keep
    their order (DDS delivers a writer's messages in order: a late one holds back the next) [s]."""
    scan_latency_jitter: float = 0.0
    """the same for scans [s]"""
    scan_phase: float = 0.0
    """start of the first rotation (snapshot: first scan) after t = 0 [s]"""
    scan_drop: float = 0.0
    """probability that a scan is lost [-]"""
    control_jitter: float = 0.0
    """each control callback runs late by U[0, jitter) [s] (< one physics step)"""
    noise_sigma: float = 0.0
    """LiDAR range noise, standard deviation [m]"""
    slip_left: float = 0.0
    """systematic slip of the left wheel (fraction of its speed lost) [-]"""
    slip_right: float = 0.0
    """systematic slip of the right wheel [-]"""
    slip_sigma: float = 0.0
    """random slip of each wheel per control period, standard deviation [-]"""
    wheel_scale_left: float = 1.0
    """true / nominal radius of the left wheel [-]"""
    wheel_scale_right: float = 1.0
    """true / nominal radius of the right wheel [-]"""
    track_scale: float = 1.0
    """true / nominal wheel separation [-]"""

    def __post_init__(self):
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or v is None or isinstance(v, str):
                continue
            if not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"plant.{f.name} must be a finite number, got {v!r}")
            object.__setattr__(self, f.name, float(v))
        if self.limits not in LIMIT_SETS and self.limits != "none":
            raise ValueError(f"plant.limits must be 'spec', 'firmware' or 'none', got {self.limits!r}")
        for name in ("physics_rate", "odom_rate", "wheel_max"):
            v = getattr(self, name)
            if v is not None and v <= 0:
                raise ValueError(f"plant.{name} must be > 0 or null, got {v}")
        if self.scan_rate <= 0:
            raise ValueError(f"plant.scan_rate must be > 0, got {self.scan_rate}")
        for name in ("cmd_latency", "odom_latency", "scan_latency"):
            v = getattr(self, name)
            if not 0 <= v <= MAX_LATENCY:
                raise ValueError(f"plant.{name} must be in [0, {MAX_LATENCY}] s, got {v}")
        for name in ("cmd_latency_jitter", "scan_latency_jitter"):
            v = getattr(self, name)
            if not 0 <= v <= MAX_LATENCY:
                raise ValueError(f"plant.{name} must be in [0, {MAX_LATENCY}] s, got {v}")
        for name in ("lag_tau", "control_jitter", "noise_sigma", "slip_sigma"):
            if getattr(self, name) < 0:
                raise ValueError(f"plant.{name} must be >= 0, got {getattr(self, name)}")
        if not 0 <= self.scan_drop < 1:
            raise ValueError(f"plant.scan_drop must be in [0, 1), got {self.scan_drop}")
        if not 0 <= self.scan_phase < 1.0 / self.scan_rate:
            raise ValueError(f"plant.scan_phase must be in [0, 1/scan_rate) = [0, {1 / self.scan_rate:g}) s, "
                             f"got {self.scan_phase}")
        for name in ("slip_left", "slip_right"):
            if not -0.5 < getattr(self, name) < 0.5:
                raise ValueError(f"plant.{name} must be in (-0.5, 0.5), got {getattr(self, name)}")
        for name in ("wheel_scale_left", "wheel_scale_right", "track_scale"):
            if not 0.5 < getattr(self, name) < 2.0:
                raise ValueError(f"plant.{name} must be in (0.5, 2), got {getattr(self, name)}")
        if self.slip_sigma > 0.2:
            raise ValueError(f"plant.slip_sigma must be <= 0.2, got {self.slip_sigma}")

    @property
    def u_max(self) -> float:
        """Linear-velocity clip [m/s] (inf for ``limits='none'``)."""
        return LIMIT_SETS[self.limits][0] if self.limits != "none" else math.inf

    @property
    def w_max(self) -> float:
        """Angular-velocity clip [rad/s] (inf for ``limits='none'``)."""
        return LIMIT_SETS[self.limits][1] if self.limits != "none" else math.inf

    def physics_hz(self, control_rate: float) -> float:
        """The physics rate [Hz] with a given control rate."""
        return control_rate if self.physics_rate is None else self.physics_rate

    def scan_steps(self, f: float) -> tuple[int, int]:
        """The LiDAR's timing on a physics grid of ``f`` Hz: steps per rotation, and the step within one at which
        rotations begin (``scan_phase``).  The one copy of it: the simulator and the recorder both read it."""
        n = int(round(f / self.scan_rate))
        return n, int(round(self.scan_phase * f)) % n

    def lag_alpha(self, dt: float) -> float:
        """The wheels' first-order lag over one step ``dt`` (:func:`lag_alpha` of ``lag_tau``)."""
        return lag_alpha(self.lag_tau, dt)

    @property
    def odometry_differs(self) -> bool:
        """Whether odometry can drift from the true pose (slip or scale errors)."""
        return (self.slip_left != 0 or self.slip_right != 0 or self.slip_sigma > 0
                or self.wheel_scale_left != 1 or self.wheel_scale_right != 1 or self.track_scale != 1)

    def replace(self, **changes) -> "PlantConfig":
        """A copy with some fields changed (validated)."""
        from dataclasses import replace

        return replace(self, **changes)


PLANT_FIELDS = tuple(f.name for f in fields(PlantConfig))
LIDAR_FIELDS = tuple(f.name for f in fields(LidarConfig))


def lag_alpha(lag_tau: float, dt: float) -> float:
    """A first-order lag over one step ``dt``: ``w += alpha (target - w)`` with ``alpha = 1 - exp(-dt / lag_tau)``
    (1 without a lag).  The one copy of it: the simulator, the open-loop replay and the calibration's fit."""
    return 1.0 if lag_tau <= 0 else 1.0 - math.exp(-dt / lag_tau)


def check_plant_fields(names) -> None:
    """ValueError naming the entries of ``names`` that are not PlantConfig fields."""
    unknown = [k for k in names if k not in PLANT_FIELDS]
    if unknown:
        raise ValueError(f"unknown plant field(s) {', '.join(unknown)}; known: {', '.join(PLANT_FIELDS)}")


class Profile(BaseModel):
    """A profile file: a named :class:`PlantConfig` with the source of each number."""

    model_config = ConfigDict(**STRICT, frozen=True)

    name: str = Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")
    """the profile's name (``--profile NAME``, ``config.profile``)"""
    description: str = ""
    """a sentence for ``smc-tune profiles``"""
    plant: PlantConfig = PlantConfig()
    """the plant: timing, latencies, lag, odometry, slip, scale errors and limits"""
    lidar: LidarConfig = LidarConfig()
    """The LiDAR (the LDS-01 unless the profile names another: ``burger_lds02``)."""
    sources: dict[str, str] = {}
    """Where each number comes from (``field -> text``, ``lidar.field -> text``); 'estimate: ...' where nothing
    is published."""
    calibration: dict = {}
    """Provenance of a calibrated profile (``smc-tune calibrate``): the bag, its hash, the fit's figures."""

    @field_validator("*", mode="before")
    @classmethod
    def _no_bool_for_numbers(cls, v, info):
        """A boolean where a number belongs is refused (:mod:`smc_tune.model.strict`)."""
        return refuse_bools(cls, v, info)

    @model_validator(mode="after")
    def _sources_known(self):
        unknown = [k for k in self.sources if k not in PLANT_FIELDS
                   and not (k.startswith("lidar.") and k[6:] in LIDAR_FIELDS)]
        if unknown:
            raise ValueError(f"sources names unknown plant or lidar field(s) {', '.join(unknown)}")
        return self


def list_profiles() -> list[str]:
    """Names of the profiles shipped with the package."""
    return sorted(p.name[:-5] for p in PROFILE_DIR.iterdir() if p.name.endswith(".yaml"))


def read_profile(name_or_path) -> Profile:
    """The :class:`Profile` of a shipped name or a YAML path (raises :class:`InputError`)."""
    path = shipped_or_path(name_or_path, PROFILE_DIR, "plant profile", list_profiles)
    node, data = load_yaml(path)
    if not isinstance(data, dict):
        raise InputError(f"{path}: a profile must be a mapping of fields")
    try:
        return Profile.model_validate(data)
    except ValidationError as exc:
        raise InputError(format_validation_error(exc, str(path), node)) from None


def load_lidar(name_or_path) -> LidarConfig:
    """The :class:`~smc_tune.model.lidar.LidarConfig` of a profile (a plant without a profile: the LDS-01)."""
    if isinstance(name_or_path, PlantConfig):
        return LidarConfig()
    return read_profile(name_or_path).lidar


def load_profile(name_or_path) -> PlantConfig:
    """The :class:`PlantConfig` of a shipped profile name or a profile file path."""
    if isinstance(name_or_path, PlantConfig):
        return name_or_path
    return read_profile(name_or_path).plant
