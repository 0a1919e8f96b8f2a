"""A LaserScan reduced to what the avoidance rule reads, and the checks a scan must pass first.

:func:`scan_features` turns a ``ranges`` array into the nearest return in the rule's sector (distance,
bearing, whether any return was invalid); :func:`check_scan` and :func:`check_frame` refuse a scan geometry or
sensor frame that the rule cannot read; :func:`scan_frame` places a scan taken in another frame.
"""

from __future__ import annotations

import math

import numpy as np

from .burger import LDS01_RANGE_MIN
from .records import BIG_RANGE, AvoidanceSettings

__all__ = ["scan_features", "sector_returns", "check_scan", "check_frame", "scan_frame"]


def scan_features(ranges, settings: AvoidanceSettings, *, angle_min: float = 0.0,
                  angle_increment: float = math.radians(1.0), range_min: float = LDS01_RANGE_MIN,
                  range_max: float = 3.5, frame=None):
    """Reduce LaserScan ``ranges`` to the features the avoidance rule reads.

    Parameters
    ----------
    ranges : array (..., n_beams)
        Ranges [m] as the driver publishes them: invalid returns are 0.0, NaN or
        ``-inf``; ``+inf`` is nothing in range (REP 117: open space); beam ``j`` is at ``angle_min + j * angle_increment`` rad,
        counter-clockwise from the heading.
    settings : AvoidanceSettings
        Sector width.
    angle_min, angle_increment, range_min, range_max : float
        The LaserScan message fields (LDS-01 defaults).
    frame : (x, y, yaw), optional
        The pose of the scan's frame in the frame the rule was tuned in (the simulator's sensor frame: the
        Burger's ``base_scan``) [m, m, rad].  ``None`` or zeros: the same frame, and the beams are read as they
        are.  Otherwise every valid return is moved into the tuned frame, and its range and bearing there
        decide the sector and the nearest return (validity is the sensor's own: its raw range).

    Returns
    -------
    d_near, theta_near, invalid_any : arrays (...)
        Nearest valid return in the front sector [m] (``BIG_RANGE`` if none),
        its bearing in (-180, 180] [deg] (0 if none), and 1.0 where any beam
        of the sector is invalid.
    """
    r = np.asarray(ranges, dtype=float)
    rel, rs, valid, _ = _sector(r, settings, angle_min, angle_increment, range_min, range_max, frame)
    masked = np.where(valid, rs, BIG_RANGE)
    j = np.argmin(masked, axis=-1)
    d_near = np.take_along_axis(masked, j[..., None], axis=-1)[..., 0]
    theta = np.where(d_near < BIG_RANGE, np.take_along_axis(np.broadcast_to(rel, masked.shape), j[..., None],
                                                            axis=-1)[..., 0], 0.0)
    invalid_any = (~valid).any(axis=-1).astype(float)
    return d_near, theta, invalid_any


def _wrap_deg(ang):
    rel = (ang + 180.0) % 360.0 - 180.0
    return np.where(rel == -180.0, 180.0, rel)


def _identity(frame) -> bool:
    return frame is None or all(float(v) == 0.0 for v in frame)


def _sector(r, settings: AvoidanceSettings, angle_min, angle_increment, range_min, range_max, frame=None):
    """The front sector's bearings [deg], ranges and which of them are valid returns (in the tuned frame: see
    :func:`scan_features`)."""
    n = r.shape[-1]
    ang = angle_min + angle_increment * np.arange(n)
    half = settings.sector_deg / 2.0 + 1e-9
    if _identity(frame):
        rel = _wrap_deg(np.degrees(ang))
        in_sector = np.abs(rel) <= half
        rs = r[..., in_sector]
        return rel[in_sector], np.minimum(rs, BIG_RANGE), _valid(rs, range_min, range_max), None
    fx, fy, fyaw = (float(v) for v in frame)
    valid = _valid(r, range_min, range_max)
    rv = np.where(valid & np.isfinite(r), r, 0.0)
    px, py = fx + rv * np.cos(ang + fyaw), fy + rv * np.sin(ang + fyaw)
    rt = np.hypot(px, py)
    # A valid return is placed where it is; an invalid beam keeps its own bearing (moved by the frame's yaw).
    far = valid & ~np.isfinite(r)  # (+inf: nothing in range along the beam, which keeps its own bearing)
    rel = np.where(valid & ~far, _wrap_deg(np.degrees(np.arctan2(py, px))), _wrap_deg(np.degrees(ang + fyaw)))
    rt = np.where(far, BIG_RANGE, rt)
    in_sector = np.abs(rel) <= half
    # Beams outside the sector read as far valid returns: they neither trigger nor count as invalid.
    return (np.where(in_sector, rel, 0.0), np.where(in_sector, rt, BIG_RANGE), np.where(in_sector, valid, True),
            in_sector)


def _valid(r, range_min, range_max):
    """Valid returns as REP 117 has them: a finite range within the limits, or ``+inf`` (nothing within
    ``range_max`` along the beam: open space, not a fault); NaN, ``-inf`` (too close) and the drivers' 0.0 are
    invalid."""
    return (np.isfinite(r) & (r >= range_min) & (r <= range_max)) | (r == np.inf)


def sector_returns(ranges, settings: AvoidanceSettings, *, angle_min: float = 0.0,
                   angle_increment: float = math.radians(1.0), range_min: float = LDS01_RANGE_MIN,
                   range_max: float = 3.5, frame=None) -> int:
    """How many beams of the avoidance sector returned a valid range (the fields as :func:`scan_features`'s)."""
    r = np.asarray(ranges, dtype=float)
    rel, rs, valid, in_sector = _sector(r, settings, angle_min, angle_increment, range_min, range_max, frame)
    if in_sector is None:
        return int(valid.sum())
    return int((valid & in_sector).sum())


#: The narrowest angle between two beams a scan may give [rad] (a finer one is a malformed message).
MIN_INCREMENT = 1e-4


def check_scan(n: int, *, angle_min: float = 0.0, angle_increment: float = math.radians(1.0),
               range_min: float = LDS01_RANGE_MIN, range_max: float = 3.5) -> None:
    """Raise ``ValueError`` naming what is wrong with a scan's layout or limits; any beam count is fine.

    Beam ``i`` is at ``angle_min + i * angle_increment`` (the LaserScan convention): the LDS-01's 360 beams of one
    degree, the LDS-02's ``ceil(span / increment)`` and Gazebo's 360 over 0..2 pi (an increment of 2 pi / 359)
    all read as they are.  Refused: an increment that is not finite or narrower than :data:`MIN_INCREMENT`
    (0 is not "not given"), beams covering more than a full turn, a non-finite ``angle_min``, and limits
    with ``range_min`` negative or not below ``range_max``.
    """
    vals = {"angle_min": angle_min, "angle_increment": angle_increment, "range_min": range_min,
            "range_max": range_max}
    for k, v in vals.items():
        if not (isinstance(v, (int, float, np.floating, np.integer)) and math.isfinite(float(v))):
            raise ValueError(f"scan {k} must be a finite number, got {v!r}")
    if abs(angle_increment) < MIN_INCREMENT:
        raise ValueError(f"scan angle_increment {angle_increment!r} rad is not a beam spacing "
                         f"(at least {MIN_INCREMENT:g} rad)")
    if n < 1:
        raise ValueError("the scan has no ranges")
    if (n - 2) * abs(angle_increment) > 2 * math.pi:
        raise ValueError(f"the scan's {n} beams of {angle_increment:.6g} rad cover more than a full turn")
    if not (0.0 <= range_min < range_max):
        raise ValueError(f"scan limits range_min {range_min!r} and range_max {range_max!r} make no sense "
                         f"(0 <= range_min < range_max)")


def check_frame(frame) -> tuple:
    """A scan frame's pose ``(x, y, yaw)`` as three finite floats within 1 m and any angle, or ``ValueError``."""
    try:
        vals = tuple(float(v) for v in frame)
    except (TypeError, ValueError, OverflowError):
        raise ValueError(f"scan frame must be three numbers (x, y, yaw), got {frame!r}") from None
    if len(vals) != 3 or not all(math.isfinite(v) for v in vals):
        raise ValueError(f"scan frame must be three finite numbers (x, y, yaw), got {frame!r}")
    if math.hypot(vals[0], vals[1]) > 1.0:
        raise ValueError(f"scan frame {vals!r} is more than 1 m from the frame the rule was tuned in: "
                         f"not a LiDAR on this robot")
    return vals


def scan_frame(mount, tuned_offset_x: float) -> tuple | None:
    """The pose of a scan frame in the tuned sensor frame, from its pose ``mount = (x, y, yaw)`` in the robot's
    base frame (``base_footprint``, e.g. from tf) and the sensor position the rule was tuned with
    (``lidar.offset_x``: the Burger's ``base_scan`` is 0.032 m behind the axle, -0.032).  ``None`` when they
    coincide (to 1e-9 m and rad): the beams are then read exactly as the simulator's."""
    x, y, yaw = check_frame(mount)
    rel = (x - float(tuned_offset_x), y, math.remainder(yaw, 2 * math.pi))
    return None if all(abs(v) <= 1e-9 for v in rel) else rel
