"""The LDS-01 (HLS-LFCD2) LiDAR: ray casting and an exact geometric query.

Two ways to see obstacles, which must agree:

* :func:`raycast` casts every beam against every obstacle (numpy, vectorised
  over rollouts, beams and obstacles) and publishes ranges as the driver does:
  a return under ``range_min`` or beyond ``range_max`` is 0.0.  Gaussian range
  noise is applied before that test.  :func:`smc_tune.runtime.scan.scan_features`
  then reduces the scan.
* :func:`geometric_features` computes the same three features directly from
  the obstacle geometry, without beams, for the compiled hot loop.  Each
  obstacle is split into "radial primitives" (the faces of a box that face
  the sensor, or a circle) along which the first-hit range ``r(delta)`` grows
  with the angle ``|delta|`` from the primitive's nearest direction.  So the
  beams of the primitive whose range lies in ``[range_min, range_max]`` form
  two angular intervals, and the nearest valid beam is the first whole beam
  angle inside them: exact for the discrete 1-degree beams, not an
  approximation by a continuous fan.  Not modelled there (and said so): one
  obstacle hiding another from the sensor; the ray caster does model it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np

from ..runtime.burger import LDS01_RANGE_MIN, LIDAR_OFFSET_X
from ..runtime.records import BIG_RANGE

__all__ = ["LidarConfig", "MODELS", "raycast", "geometric_features", "sensor_pose", "beam_range", "beam_features",
           "step_beams"]


#: The LiDAR models a profile may name, and how each one's driver publishes a scan: the ``range_min`` and
#: ``range_max`` fields of its messages (``None``: the sensor's own) and the range of a beam without a valid
#: return.  LDS-01: hls_lfcd_lds_driver publishes its limits and 0.0; LDS-02: ld08_driver publishes
#: ``range_min = 0.0``, ``range_max = 100.0`` and NaN for a beam with no point (``LiPkg::ToLaserscan``);
#: Gazebo: the simulated ``hls_lfcd_lds`` (a gz-sim ``gpu_lidar`` bridged by ros_gz) publishes the sensor's
#: limits and +inf for a beam that hits nothing.
MODELS = {"LDS-01": (None, None, 0.0), "LDS-02": (0.0, 100.0, float("nan")), "Gazebo": (None, None, float("inf"))}


@dataclass(frozen=True)
class LidarConfig:
    """The LiDAR's geometry as mounted on the Burger: the LDS-01 by default, the LDS-02 with
    ``profile: burger_lds02`` (its timing and noise: :class:`smc_tune.model.plant.PlantConfig`)."""

    n_beams: int = 360
    """beams per scan"""
    angle_increment_deg: float = 1.0
    """[deg]"""
    range_min: float = LDS01_RANGE_MIN
    """returns closer than this are invalid: the sensor's physical minimum [m]"""
    range_max: float = 3.5
    """[m]"""
    offset_x: float = LIDAR_OFFSET_X
    """sensor ahead of the axle centre [m] (negative: behind)"""
    model: str = "LDS-01"
    """whose driver's message conventions a recording follows (:data:`MODELS`)"""

    def __post_init__(self):
        if self.n_beams <= 0 or self.angle_increment_deg <= 0:
            raise ValueError("lidar.n_beams and lidar.angle_increment_deg must be > 0")
        if self.n_beams * self.angle_increment_deg > 360.0 + 1e-6:
            raise ValueError(f"lidar: {self.n_beams} beams of {self.angle_increment_deg:g} deg cover more than a "
                             f"full turn")
        if not 0 < self.range_min < self.range_max:
            raise ValueError("lidar needs 0 < range_min < range_max")
        if not -1.0 <= self.offset_x <= 1.0:
            raise ValueError(f"lidar.offset_x must be within 1 m of the axle, got {self.offset_x}")
        if self.model not in MODELS:
            raise ValueError(f"lidar.model must be one of {', '.join(MODELS)}, got {self.model!r}")

    @property
    def published_limits(self) -> tuple:
        """``(range_min, range_max)`` as the driver writes them in a LaserScan message."""
        lo, hi, _ = MODELS[self.model]
        return (self.range_min if lo is None else lo, self.range_max if hi is None else hi)

    @property
    def no_return(self) -> float:
        """The range the driver publishes for a beam without a valid return (0.0 or NaN)."""
        return MODELS[self.model][2]

    def beam_angles_deg(self) -> np.ndarray:
        """Beam bearings relative to the heading, in [0, 360) [deg]."""
        return self.angle_increment_deg * np.arange(self.n_beams)


def step_beams(ops, i, bps):
    """The beams a rolling LiDAR takes in physics step ``i`` of its rotation: ``j0 .. j1`` (inclusive), with
    ``bps`` beams per step (beam ``j`` is taken at ``j / n_beams`` of the rotation).  The one copy of the
    rotation's timing: the simulator's windows and the recorder's scans both read it."""
    return ops.ceil(i * bps - 1e-9), ops.ceil((i + 1.0) * bps - 1e-9) - 1.0


def sensor_pose(x, y, c, s, offset_x):
    """Sensor position for an axle pose (heading as cos, sin)."""
    return x + offset_x * c, y + offset_x * s


# --------------------------------------------------------------------------
# Ray casting (numpy reference)
# --------------------------------------------------------------------------

def raycast(sx, sy, psi, obstacles, cfg: LidarConfig, noise=None):
    """Cast all beams of one scan per rollout.

    Parameters
    ----------
    sx, sy, psi : arrays (R,)
        Sensor position [m] and heading [rad].
    obstacles : list of Box / Circle
        The same obstacles for every rollout.
    cfg : LidarConfig
    noise : array broadcastable to (R, n_beams), optional
        Range noise [m] added to the true ranges before the validity test
        (the caller draws it, so that it can be shared between rollouts).

    Returns
    -------
    ranges : array (R, n_beams)
        As the driver publishes them: invalid returns are 0.0.
    """
    sx, sy, psi = (np.atleast_1d(np.asarray(v, dtype=float))[:, None] for v in (sx, sy, psi))
    ang = psi + np.radians(cfg.beam_angles_deg())[None, :]
    dx, dy = np.cos(ang), np.sin(ang)  # (R, n)
    best = np.full(ang.shape, np.inf)
    # (a ray parallel or almost parallel to a slab divides by 0 or by a tiny number: +-inf, exact for the
    # slab test, and decided separately where it is exactly parallel)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        for ob in obstacles:
            cx, cy = ob.center
            mx, my = sx - cx, sy - cy
            if ob.kind == "circle":
                b = dx * mx + dy * my
                cc = mx * mx + my * my - ob.radius**2
                disc = b * b - cc
                # Near root -b - sqrt(disc), in the cancellation-free form cc / (-b + sqrt(disc)).
                q = -b + np.sqrt(np.maximum(disc, 0.0))
                t = cc / q
                hit = (disc >= 0) & (q > 0) & (cc > 0)
            else:
                hx, hy = ob.size[0] / 2, ob.size[1] / 2
                cz, sz = math.cos(ob.yaw), math.sin(ob.yaw)
                # The ray in the box frame, then the slab test.
                lx, ly = cz * mx + sz * my, -sz * mx + cz * my
                ux, uy = cz * dx + sz * dy, -sz * dx + cz * dy
                tmin = np.full(ang.shape, -np.inf)
                tmax = np.full(ang.shape, np.inf)
                for l, u, h in ((lx, ux, hx), (ly, uy, hy)):
                    t1, t2 = (-h - l) / u, (h - l) / u
                    inside = np.abs(l) <= h  # a ray parallel to the slab: inside it or never
                    lo = np.where(u == 0, np.where(inside, -np.inf, np.inf), np.minimum(t1, t2))
                    hi = np.where(u == 0, np.where(inside, np.inf, -np.inf), np.maximum(t1, t2))
                    tmin, tmax = np.maximum(tmin, lo), np.minimum(tmax, hi)
                t = tmin
                hit = (t <= tmax) & (t >= 0)
            best = np.minimum(best, np.where(hit, t, np.inf))
    r = best if noise is None else best + noise
    valid = np.isfinite(r) & (r >= cfg.range_min) & (r <= cfg.range_max)
    return np.where(valid, r, 0.0)


def beam_range(ops, sx, sy, dx, dy, ob, kind: str):
    """First-hit range [m] of the beam from ``(sx, sy)`` along the unit vector ``(dx, dy)``.

    ``ob`` is a namespace (``cx, cy, hx, hy, c, s`` for a box, ``cx, cy, r`` for
    a circle); returns :data:`BIG_RANGE` when the beam misses.  Branch-free (an
    ``ops`` back-end), the same slab and quadratic tests as :func:`raycast`.
    """
    mx, my = sx - ob.cx, sy - ob.cy
    if kind == "circle":
        b = dx * mx + dy * my
        cc = mx * mx + my * my - ob.r * ob.r
        disc = b * b - cc
        q = -b + ops.sqrt(ops.fmax(disc, 0.0))
        hit = ops.and_(ops.and_(disc >= 0.0, q > 0.0), cc > 0.0)
        t = cc / ops.where(hit, q, 1.0)
        return ops.where(hit, t, BIG_RANGE)
    lx, ly = ob.c * mx + ob.s * my, -ob.s * mx + ob.c * my
    ux, uy = ob.c * dx + ob.s * dy, -ob.s * dx + ob.c * dy
    # A direction parallel to a slab is given a tiny slope: the slab is then all
    # of the line (inside) or none of it (outside), as the exact test says.
    # (Divisions, not products with 1/u: CasADi rewrites x * (1/u) as x / u.)
    ux = ops.where(ops.fabs(ux) < 1e-200, 1e-200, ux)
    uy = ops.where(ops.fabs(uy) < 1e-200, 1e-200, uy)
    t1x, t2x = (-ob.hx - lx) / ux, (ob.hx - lx) / ux
    t1y, t2y = (-ob.hy - ly) / uy, (ob.hy - ly) / uy
    tmin = ops.fmax(ops.fmin(t1x, t2x), ops.fmin(t1y, t2y))
    tmax = ops.fmin(ops.fmax(t1x, t2x), ops.fmax(t1y, t2y))
    hit = ops.and_(tmin <= tmax, tmin >= 0.0)
    return ops.where(hit, tmin, BIG_RANGE)


def beam_features(ops, r_true, noise, rel_deg, in_window, L):
    """One beam as a primitive's features ``(d, theta, blind, count)`` (see :func:`combine_features`).

    ``r_true``: its noise-free first-hit range (``BIG_RANGE``: none);
    ``noise``: the range noise [m] added before the driver's validity test;
    ``rel_deg``: its bearing; ``in_window``: whether it belongs to the scan.
    A beam that hits nothing stays without a return whatever the noise.
    """
    r = r_true + noise
    hit = r_true < BIG_RANGE
    valid = ops.and_(ops.and_(in_window, hit), ops.and_(r >= L.rmin, r <= L.rmax))
    d = ops.where(valid, r, BIG_RANGE)
    theta = ops.where(valid, rel_deg, 0.0)
    blind = ops.as_float(ops.and_(in_window, ops.and_(hit, r < L.rmin)))
    return d, theta, blind, ops.as_float(valid)


# --------------------------------------------------------------------------
# Exact geometric query (ops back-end)
# --------------------------------------------------------------------------

def _deg(x):
    return x * (180.0 / math.pi)


def _primitive(ops, phi, lo, hi, dmin, dmax, rfun, visible, L):
    """Features of one radial primitive.

    ``phi``: bearing of the nearest direction [deg]; ``lo, hi``: window of the
    primitive relative to ``phi`` [deg]; ``dmin``: |delta| below which a beam
    reads under range_min (0: none); ``dmax``: |delta| beyond which it reads
    over range_max (negative: no beam within range); ``rfun(delta_deg)``;
    ``visible``: mask; ``L``: the window ``[L.lo, L.hi]`` of beam bearings
    [deg] (at most 180 wide, ``phi`` recentred on it) and the beam numbers.

    Returns ``d_near, theta_near, blind_any, count``.
    """
    inc = L.inc
    Lw = ops.fmax(phi + lo, L.lo)
    Uw = ops.fmin(phi + hi, L.hi)
    # Right of phi: first beam at or after phi + dmin.
    aR = ops.fmax(Lw, phi + dmin)
    bR = ops.fmin(Uw, phi + dmax)
    jR = ops.ceil(aR / inc - 1e-9) * inc
    okR = ops.and_(visible, jR <= bR + 1e-9)
    # Left of phi: last beam at or before phi - dmin.
    aL = ops.fmax(Lw, phi - dmax)
    bL = ops.fmin(Uw, phi - dmin)
    jL = ops.floor(bL / inc + 1e-9) * inc
    okL = ops.and_(visible, jL >= aL - 1e-9)
    rR = ops.where(okR, rfun(jR - phi), BIG_RANGE)
    rL = ops.where(okL, rfun(jL - phi), BIG_RANGE)
    d_near = ops.fmin(rR, rL)
    theta = ops.where(rR <= rL, jR, jL)
    # Blind beams: |delta| < dmin inside the window.
    aB = ops.fmax(Lw, phi - dmin)
    bB = ops.fmin(Uw, phi + dmin)
    blind = ops.and_(ops.and_(visible, dmin > 0),
                     ops.ceil(aB / inc + 1e-9) <= ops.floor(bB / inc - 1e-9))
    # Beams with any return (within range_max) inside the window.
    aC = ops.fmax(Lw, phi - ops.fmax(dmax, 0.0))
    bC = ops.fmin(Uw, phi + ops.fmax(dmax, 0.0))
    n = ops.floor(bC / inc + 1e-9) - ops.ceil(aC / inc - 1e-9) + 1.0
    count = ops.where(ops.and_(visible, dmax >= 0), ops.fmax(n, 0.0), 0.0)
    return d_near, theta, ops.as_float(blind), count


def _rel_bearing(ops, c, s, dx, dy, L=None):
    """Bearing of world direction (dx, dy) relative to the heading (c, s) [deg].

    With a window ``L``, the bearing is shifted by a whole turn to lie within
    180 degrees of the window's centre.
    """
    phi = _deg(ops.atan2(c * dy - s * dx, c * dx + s * dy))
    if L is None:
        return phi
    centre = 0.5 * (L.lo + L.hi)
    return phi + 360.0 * ops.floor((centre - phi) / 360.0 + 0.5)


def wrap_bearing(ops, theta):
    """A bearing in degrees mapped to (-180, 180]."""
    return theta - 360.0 * ops.as_float(theta > 180.0) + 360.0 * ops.as_float(theta <= -180.0)


def box_features(ops, sx, sy, c, s, b, L):
    """Features ``(d_near, theta, blind, count)`` of one box (namespace ``cx, cy, hx, hy, c, s``)."""
    acc = None
    # Outward normals (world) with the face's half extent along the normal and along the face.
    faces = ((b.c, b.s, b.hx, b.hy), (-b.c, -b.s, b.hx, b.hy),
             (-b.s, b.c, b.hy, b.hx), (b.s, -b.c, b.hy, b.hx))
    for nx, ny, hn, ht in faces:
        # Perpendicular distance from the sensor to the face's line (> 0: the face is seen).
        p = nx * (sx - b.cx) + ny * (sy - b.cy) - hn
        visible = p > 1e-12
        ps = ops.where(visible, p, 1.0)
        visible = ops.and_(visible, L.valid)
        # Tangential coordinate of the sensor along t = (-ny, nx).
        tau = -ny * (sx - b.cx) + nx * (sy - b.cy)
        phi = _rel_bearing(ops, c, s, -nx, -ny, L)
        lo = _deg(ops.atan2(tau - ht, ps))
        hi = _deg(ops.atan2(tau + ht, ps))
        dmin = ops.where(ps < L.rmin, _deg(ops.acos(ops.fmin(ps / L.rmin, 1.0))), 0.0)
        dmax = ops.where(ps < L.rmax, _deg(ops.acos(ops.fmin(ps / L.rmax, 1.0))), -1.0)

        def rfun(delta, ps=ps):
            return ps / ops.cos(delta * (math.pi / 180.0))

        acc = combine_features(ops, acc, _primitive(ops, phi, lo, hi, dmin, dmax, rfun, visible, L))
    return acc


def circle_features(ops, sx, sy, c, s, ci, L):
    """Features ``(d_near, theta, blind, count)`` of one circle (namespace ``cx, cy, r``)."""
    dx, dy = ci.cx - sx, ci.cy - sy
    D = ops.sqrt(dx * dx + dy * dy)
    visible = D > ci.r + 1e-12
    Ds = ops.where(visible, D, ci.r + 1.0)
    visible_w = ops.and_(visible, L.valid)
    D2s = Ds * Ds
    r2 = ci.r * ci.r
    tan2 = D2s - r2  # squared tangent length
    w = _deg(ops.atan2(ci.r, ops.sqrt(ops.fmax(tan2, 0.0))))  # half-width of the window

    def thresh(x, whole):
        # |delta| at which the near side of the circle is at range x; ``whole``
        # when every beam of the window (the tangent ones included) is closer.
        cosv = (D2s + x * x - r2) / (2.0 * x * Ds)
        inner = _deg(ops.acos(ops.fmin(ops.fmax(cosv, -1.0), 1.0)))
        return ops.where(x * x >= tan2, whole, inner)

    dmin = ops.where(Ds - ci.r < L.rmin, thresh(L.rmin, w + 1e-6), 0.0)
    dmax = ops.where(Ds - ci.r <= L.rmax, thresh(L.rmax, w), -1.0)
    phi = _rel_bearing(ops, c, s, dx, dy, L)

    def rfun(delta):
        dr = delta * (math.pi / 180.0)
        sn = ops.sin(dr)
        return Ds * ops.cos(dr) - ops.sqrt(ops.fmax(r2 - D2s * sn * sn, 0.0))

    return _primitive(ops, phi, -w, w, dmin, dmax, rfun, visible_w, L)


def combine_features(ops, acc, feat):
    """Merge per-primitive features: nearest return, any blind beam, beam counts added."""
    if acc is None:
        return feat
    d0, t0, b0, n0 = acc
    d1, t1, b1, n1 = feat
    return (ops.fmin(d0, d1), ops.where(d1 < d0, t1, t0), ops.fmax(b0, b1), n0 + n1)


def finish_features(ops, acc, L, like):
    """``(d_near, theta_near, invalid_any)`` from merged primitive features."""
    if acc is None:
        zero = like * 0.0
        return zero + BIG_RANGE, zero, zero + 1.0
    d_near, theta, blind, count = acc
    no_return = ops.as_float(count < L.n_sector - 0.5)
    # Bearing in (-180, 180], 0 when no beam returned (as scan_features gives it).
    theta = ops.where(d_near < BIG_RANGE, wrap_bearing(ops, theta), 0.0)
    return d_near, theta, ops.fmax(blind, no_return)


def geometric_features(ops, sx, sy, c, s, boxes, circles, L):
    """Scan features computed from geometry (see the module docstring).

    Parameters
    ----------
    sx, sy : sensor position [m]; ``c, s``: heading as (cos, sin).
    boxes : list of namespaces ``cx, cy, hx, hy, c, s`` (numbers or symbols)
    circles : list of namespaces ``cx, cy, r``
    L : namespace from :func:`sector_numbers`: ``inc`` (beam increment), the
        window ``lo, hi`` [deg] (at most 180 wide), ``valid``, ``rmin``,
        ``rmax`` [m] and ``n_sector`` (beams in the sector).

    Returns
    -------
    d_near, theta_near, invalid_any
        As :func:`smc_tune.runtime.scan.scan_features` returns them.
    """
    acc = None
    for b in boxes:
        acc = combine_features(ops, acc, box_features(ops, sx, sy, c, s, b, L))
    for ci in circles:
        acc = combine_features(ops, acc, circle_features(ops, sx, sy, c, s, ci, L))
    return finish_features(ops, acc, L, sx)


def sector_beams(cfg: LidarConfig, sector_deg: float) -> int:
    """How many beams of a scan lie in the front sector."""
    half = sector_deg / 2.0
    inc = cfg.angle_increment_deg
    if half >= 180.0 - 1e-9:
        return cfg.n_beams
    return 2 * math.floor(half / inc + 1e-9) + 1


def snapshot_windows(cfg: LidarConfig, sector_deg: float) -> list:
    """The sector as windows of at most 180 degrees ``[(lo, hi), ...]`` of beam bearings [deg]."""
    half = sector_deg / 2.0
    inc = cfg.angle_increment_deg
    if half <= 90.0:
        return [(-half, half)]
    return [(-min(half, 180.0 - inc), -inc), (0.0, min(half, 180.0))]


def sector_numbers(cfg: LidarConfig, sector_deg: float, window=None) -> SimpleNamespace:
    """The window/beam numbers :func:`geometric_features` needs (default window: the whole sector)."""
    if window is None:
        (window,) = snapshot_windows(cfg, min(sector_deg, 180.0))
    return SimpleNamespace(inc=cfg.angle_increment_deg, lo=window[0], hi=window[1], valid=True,
                           rmin=cfg.range_min, rmax=cfg.range_max,
                           n_sector=float(sector_beams(cfg, sector_deg)))
