"""A reference along the user's own path: a cubic spline through waypoints, driven at a set speed.

The curve ``p(u)`` is a cubic spline (scipy's ``CubicSpline``, periodic when the path is closed) through the
waypoints, its parameter ``u`` the cumulative chord length between them.  The reference moves along it with the
path parameter's own rate

    du/dt = v(u) / |p'(u)|,   v(u) = min(speed, u_limit, w_limit / kappa(u)),

so that its speed ``|p'(u)| du/dt`` is the set speed wherever no limit binds, and is slowed where the curvature
``kappa`` would ask the robot for more: for the tracked point ``a`` ahead of the axle on a curve of radius ``R``,
the robot turns at ``w = v / R`` and drives at ``u = w sqrt(R^2 - a^2) <= v``, so ``v <= w_limit R`` and
``v <= u_limit`` keep both commands within the limits.  An open path stops at its last waypoint; a closed one
laps.

The simulator integrates ``u`` as a state (:func:`advance`, the midpoint rule on the physics grid) and evaluates
the spline with branch-free operations (:func:`evaluate`, an ``ops`` back-end), so the compiled kernel and the
numpy engine agree to the bit; the deployable controller reads the same knots and coefficients from the parameter
file and integrates ``u`` the same way (numpy only: no scipy on the robot).
"""

from __future__ import annotations

import functools
import math

import numpy as np

__all__ = ["PathSpline", "evaluate", "rate", "advance", "MAX_SEGMENTS", "view_numbers", "number_names", "numbers", "local"]

#: The most spline segments (waypoints) a path may have: the kernel evaluates every segment's mask.
MAX_SEGMENTS = 48


class PathSpline:
    """Knots ``x`` (K + 1) and coefficients ``c`` (4, K, 2) of a cubic spline ``p(u)`` (scipy's PPoly form:
    ``p(u) = sum_m c[m, j] (u - x_j)^(3 - m)`` on segment ``j``), with the timing law's numbers."""

    def __init__(self, x, c, *, speed: float, u_limit: float, w_limit: float, closed: bool):
        self.x = np.asarray(x, dtype=float)
        self.c = np.asarray(c, dtype=float)
        if self.c.shape != (4, len(self.x) - 1, 2):
            raise ValueError(f"path coefficients of shape {self.c.shape} for {len(self.x)} knots")
        self.speed, self.u_limit, self.w_limit, self.closed = float(speed), float(u_limit), float(w_limit), bool(closed)

    @classmethod
    def through(cls, points, *, speed: float, u_limit: float, w_limit: float, closed: bool,
                numpy_only: bool = False) -> "PathSpline":
        """The spline through ``points`` (N x 2): chord-length parameter, periodic if ``closed``; scipy's
        ``CubicSpline``, or with ``numpy_only`` the same spline solved with numpy alone (a node on the robot,
        :func:`spline_coefficients`)."""
        P = np.asarray(points, dtype=float)
        if numpy_only:
            if closed and np.hypot(*(P[0] - P[-1])) > 1e-12:
                P = np.vstack([P, P[:1]])
            d = np.hypot(*np.diff(P, axis=0).T)
            if len(P) < 2 or (d < 1e-9).any():
                raise ValueError("a path needs two waypoints at least, no two consecutive ones equal")
            u = np.concatenate([[0.0], np.cumsum(d)])
            closed = closed and len(P) > 3
            return cls(u, spline_coefficients(u, P, closed), speed=speed, u_limit=u_limit, w_limit=w_limit,
                       closed=closed)
        from scipy.interpolate import CubicSpline  # (construction only: evaluation needs numpy alone)

        if closed and np.hypot(*(P[0] - P[-1])) > 1e-12:
            P = np.vstack([P, P[:1]])
        d = np.hypot(*np.diff(P, axis=0).T)
        if (d < 1e-9).any():
            raise ValueError("two consecutive waypoints coincide")
        u = np.concatenate([[0.0], np.cumsum(d)])
        bc = "periodic" if closed else ("natural" if len(P) > 2 else "not-a-knot")
        if len(P) == 2:  # (a straight segment: the spline is the line)
            c = np.zeros((4, 1, 2))
            c[2, 0] = (P[1] - P[0]) / d[0]
            c[3, 0] = P[0]
            return cls(u, c, speed=speed, u_limit=u_limit, w_limit=w_limit, closed=False)
        cs = CubicSpline(u, P, bc_type=bc)
        return cls(cs.x, cs.c, speed=speed, u_limit=u_limit, w_limit=w_limit, closed=closed)

    @property
    def n_segments(self) -> int:
        """Spline segments (waypoints less one)."""
        return len(self.x) - 1

    @property
    def end(self) -> float:
        """The last knot: the parameter at the path's end (a lap's length in chord length)."""
        return float(self.x[-1])

    def params(self) -> dict:
        """The flat numbers a kernel or a parameter file carries."""
        return {"knots": self.x.tolist(), "coef_x": self.c[:, :, 0].T.ravel().tolist(),
                "coef_y": self.c[:, :, 1].T.ravel().tolist(), "speed": self.speed, "u_limit": self.u_limit,
                "w_limit": self.w_limit, "closed": self.closed}

    @classmethod
    def from_params(cls, d: dict) -> "PathSpline":
        """The spline of :meth:`params`' numbers (a parameter file's ``reference.path.*``)."""
        x = np.asarray(d["knots"], dtype=float)
        K = len(x) - 1
        c = np.stack([np.asarray(d["coef_x"], float).reshape(K, 4).T, np.asarray(d["coef_y"], float).reshape(K, 4).T],
                     axis=-1)
        return cls(x, c, speed=d["speed"], u_limit=d["u_limit"], w_limit=d["w_limit"], closed=bool(d["closed"]))

    def view(self, pad: int | None = None):
        """The spline as :func:`evaluate` reads it (plain floats, in ``pad`` segment slots)."""
        nums = view_numbers(self, pad or self.n_segments)
        return numbers(nums.__getitem__, pad or self.n_segments)

    # -- numpy conveniences (plots, obstacle placement, the recorder) -----------------------------
    def at_time(self, t, dt: float = 0.01):
        """``(h_d, h_d_dot)`` at times ``t`` (arrays (2,) + shape(t)) along the timing law (midpoint rule on a
        grid of ``dt``, as the simulator)."""
        from .ops import NP

        t = np.atleast_1d(np.asarray(t, dtype=float))
        n = int(math.ceil(max(float(t.max()), 0.0) / dt)) + 2
        V = self.view()
        table = getattr(self, "_table", None)
        if table is None or table[0] != dt or len(table[1]) < n:
            us = np.empty(max(n, 2 * len(table[1]) if table else n))
            u = 0.0
            for i in range(len(us)):  # (the same operations as the simulator's, in numpy, on one number)
                us[i] = u
                u = float(advance(NP, V, u, dt, 1.0))
            self._table = table = (dt, us)
        ui = np.interp(t / dt, np.arange(len(table[1])), table[1])
        hx, hy, vx, vy = evaluate(NP, V, ui, 1.0)
        return np.array([hx, hy]), np.array([vx, vy])


def read_points(path, topic: str | None) -> np.ndarray:
    """Waypoints from a CSV file of ``x,y`` lines (``topic`` None; a header line is skipped) or from the first
    ``nav_msgs/Path`` on ``topic`` of a rosbag2 folder (rosbags, imported here); ValueError names what is wrong."""
    from pathlib import Path

    p = Path(path)
    if topic is None:
        if not p.is_file():
            raise ValueError(f"path file {p}: not found")
        rows = []
        for i, line in enumerate(p.read_text().splitlines(), start=1):
            parts = [q.strip() for q in line.replace(";", ",").split(",") if q.strip()]
            if not parts or line.lstrip().startswith("#"):
                continue
            try:
                rows.append((float(parts[0]), float(parts[1])))
            except (ValueError, IndexError):
                if rows or i > 1:
                    raise ValueError(f"path file {p}:{i}: not an x,y line: {line[:60]!r}") from None
        return np.array(rows, dtype=float).reshape(-1, 2)
    from rosbags.highlevel import AnyReader

    if not p.is_dir():
        raise ValueError(f"path bag {p}: not a rosbag2 folder")
    with AnyReader([p]) as reader:
        conns = [c for c in reader.connections if c.topic == topic]
        if not conns:
            raise ValueError(f"path bag {p}: no topic {topic} (it has {', '.join(sorted({c.topic for c in reader.connections}))})")
        if conns[0].msgtype != "nav_msgs/msg/Path":
            raise ValueError(f"path bag {p}: {topic} is {conns[0].msgtype}, not nav_msgs/msg/Path")
        for conn, _, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            return np.array([(q.pose.position.x, q.pose.position.y) for q in msg.poses], dtype=float).reshape(-1, 2)
    raise ValueError(f"path bag {p}: no message on {topic}")


def spline_coefficients(u, P, closed: bool) -> np.ndarray:
    """Coefficients (4, K, 2) of the cubic spline through ``P`` at knots ``u``: natural ends, or periodic when
    ``closed`` (``P[-1] == P[0]``); scipy's ``CubicSpline`` with ``bc_type`` ``natural``/``periodic``, solved for
    the knots' second derivatives with numpy alone."""
    u, P = np.asarray(u, float), np.asarray(P, float)
    n = len(u) - 1
    h = np.diff(u)
    if n == 1:
        M = np.zeros((2, 2))
    elif closed:  # M_0 = M_n; rows i = 0..n-1 wrap around
        A, r = np.zeros((n, n)), np.zeros((n, 2))
        for i in range(n):
            hp, hn = h[i - 1], h[i]  # (h[-1] is the last segment's: the wrap)
            A[i, (i - 1) % n] += hp
            A[i, i] += 2.0 * (hp + hn)
            A[i, (i + 1) % n] += hn
            r[i] = 6.0 * ((P[i + 1] - P[i]) / hn - (P[i] - P[i - 1 if i > 0 else n - 1]) / hp)
        M = np.linalg.solve(A, r)
        M = np.vstack([M, M[:1]])
    else:
        A, r = np.zeros((n - 1, n - 1)), np.zeros((n - 1, 2))
        for i in range(1, n):
            A[i - 1, i - 1] = 2.0 * (h[i - 1] + h[i])
            if i > 1:
                A[i - 1, i - 2] = h[i - 1]
            if i < n - 1:
                A[i - 1, i] = h[i]
            r[i - 1] = 6.0 * ((P[i + 1] - P[i]) / h[i] - (P[i] - P[i - 1]) / h[i - 1])
        M = np.vstack([np.zeros((1, 2)), np.linalg.solve(A, r), np.zeros((1, 2))])
    c = np.empty((4, n, 2))
    hh = h[:, None]
    c[0] = (M[1:] - M[:-1]) / (6.0 * hh)
    c[1] = M[:-1] / 2.0
    c[2] = (P[1:] - P[:-1]) / hh - hh * (2.0 * M[:-1] + M[1:]) / 6.0
    c[3] = P[:-1]
    return c


@functools.lru_cache(maxsize=64)
def cached_spline(points: tuple, speed: float, u_limit: float, w_limit: float, closed: bool) -> PathSpline:
    """:meth:`PathSpline.through`, once per distinct path (its timing table is then built once too)."""
    return PathSpline.through(points, speed=speed, u_limit=u_limit, w_limit=w_limit, closed=closed)


#: The knot that pads a path of fewer segments than the kernel's slots (a segment that never holds).
FAR = 1e30


def view_numbers(sp: PathSpline, K: int) -> dict:
    """The per-case numbers of a path in ``K`` segment slots: segment ``j`` holds for ``lo_j <= u < hi_j``
    (the first from -inf, the last real one to +inf: beyond the knots the end segments extend), ``x_j`` its
    knot, ``c{m}_{j}_{axis}`` its coefficients; padded slots never hold."""
    if K < sp.n_segments:
        raise ValueError(f"a path of {sp.n_segments} segments does not fit {K} slots")
    n = sp.n_segments
    out = {"end": sp.end, "closed": float(sp.closed), "speed": sp.speed, "u_limit": sp.u_limit,
           "w_limit": sp.w_limit}
    for j in range(K):
        real = j < n
        out[f"lo_{j}"] = (-FAR if j == 0 else float(sp.x[j])) if real else FAR
        out[f"hi_{j}"] = (FAR if j == n - 1 else float(sp.x[j + 1])) if real else FAR
        out[f"x_{j}"] = float(sp.x[j]) if real else 0.0
        for m in range(4):
            for a, ax in enumerate("xy"):
                out[f"c{m}_{j}_{ax}"] = float(sp.c[m, j, a]) if real else 0.0
    return out


def number_names(K: int) -> tuple:
    """The names :func:`view_numbers` gives, in order."""
    names = ["end", "closed", "speed", "u_limit", "w_limit"]
    for j in range(K):
        names += [f"lo_{j}", f"hi_{j}", f"x_{j}"] + [f"c{m}_{j}_{ax}" for m in range(4) for ax in "xy"]
    return tuple(names)


class _Numbers:
    """A path's numbers by name (floats for numpy, symbols in a kernel) and its slot count."""

    def __init__(self, get, K: int):
        self.get, self.K = get, K

    def __getattr__(self, name):
        return self.get(name)


def numbers(get, K: int) -> _Numbers:
    """The view :func:`evaluate` reads: ``get(name)`` gives the number of :func:`number_names`."""
    return _Numbers(get, K)


def _wrap(ops, V, u):
    """A closed path's parameter brought into [0, end); an open one's held at most at its end."""
    wrapped = u - V.end * ops.floor(u / V.end)
    return ops.where(V.closed > 0.5, wrapped, ops.fmin(u, V.end))


def _segment(ops, V, u):
    """The coefficients ``sel[m][axis]`` of the segment holding ``u``, and ``u - x_j``."""
    sel = [[u * 0.0, u * 0.0] for _ in range(4)]
    base = u * 0.0
    for j in range(V.K):
        m = ops.as_float(ops.and_(u >= V.get(f"lo_{j}"), u < V.get(f"hi_{j}")))
        base = base + m * V.get(f"x_{j}")
        for q in range(4):
            for a, ax in enumerate("xy"):
                sel[q][a] = sel[q][a] + m * V.get(f"c{q}_{j}_{ax}")
    return sel, u - base


def _derivatives(sel, d):
    pos, der, der2 = [], [], []
    for a in range(2):
        c0, c1, c2, c3 = (sel[q][a] for q in range(4))
        pos.append(c3 + d * (c2 + d * (c1 + d * c0)))
        der.append(c2 + d * (2.0 * c1 + d * (3.0 * c0)))
        der2.append(2.0 * c1 + d * (6.0 * c0))
    return pos, der, der2


def _dudt(ops, V, uw, der, der2):
    """``du/dt`` of the timing law at ``uw`` (from the spline's first and second derivatives there)."""
    sp2 = der[0] * der[0] + der[1] * der[1]
    sp = ops.sqrt(sp2)
    cross = ops.fabs(der[0] * der2[1] - der[1] * der2[0])
    # v = min(speed, u_limit, w_limit / kappa), kappa = cross / sp^3: w_limit sp^3 / cross where it binds.
    v = ops.fmin(V.speed, V.u_limit)
    cap = V.w_limit * sp2 * sp
    v = ops.where(cross * v > cap, cap / ops.fmax(cross, 1e-300), v)
    k = v / ops.fmax(sp, 1e-12)
    return ops.where(ops.or_(V.closed > 0.5, uw < V.end), k, 0.0)  # (an open path stops at its end)


def local(ops, V, u):
    """``(pos, der, k)`` at parameter ``u``: the position, the spline's derivative and the timing law's
    ``du/dt`` there (one segment look-up for all three)."""
    uw = _wrap(ops, V, u)
    sel, d = _segment(ops, V, uw)
    pos, der, der2 = _derivatives(sel, d)
    return pos, der, _dudt(ops, V, uw, der, der2)


def geometry(ops, V, u):
    """``(pos, der, der2)`` at parameter ``u``: the position and the spline's first and second derivatives
    (the path's shape alone, whatever its timing)."""
    sel, d = _segment(ops, V, _wrap(ops, V, u))
    return _derivatives(sel, d)


def evaluate(ops, V, u, run_rate=1.0):
    """``(hx, hy, vx, vy)``: the position on the path at parameter ``u`` and its velocity under the timing
    law (times ``run_rate``: a reference that waits moves at its clock's rate)."""
    pos, der, k = local(ops, V, u)
    k = k * run_rate
    return pos[0], pos[1], der[0] * k, der[1] * k


def rate(ops, V, u):
    """``du/dt`` at ``u``."""
    return local(ops, V, u)[2]


def advance(ops, V, u, dt, run_rate=1.0, k=None):
    """The path parameter one step ``dt`` on (the midpoint rule; ``run_rate``: the reference clock's rate;
    ``k``: ``du/dt`` at ``u`` when the caller has it from :func:`local`)."""
    k1 = (rate(ops, V, u) if k is None else k) * run_rate
    return u + dt * rate(ops, V, u + 0.5 * dt * k1) * run_rate
