"""Array back-ends for the control law and the robot model.

The law, the actuation pipeline and the LiDAR geometry are written once, as
functions of an ``ops`` namespace.  :data:`NP` evaluates them on numpy arrays
(the deployable controller and the reference simulator); :func:`casadi_ops`
returns the same namespace over CasADi ``SX`` symbols, from which the
compiled batch kernel and the automatic-differentiation gradient are built.

Only numpy is imported here: CasADi is imported when :func:`casadi_ops` is
called, so ``smc_tune.runtime.controller`` stays importable on a robot without it.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np

__all__ = ["NP", "SCALAR", "casadi_ops"]


def _np_where(cond, a, b):
    return np.where(cond, a, b)


NP = SimpleNamespace(
    name="numpy",
    sin=np.sin,
    cos=np.cos,
    tanh=np.tanh,
    sqrt=np.sqrt,
    atan2=np.arctan2,
    acos=np.arccos,
    floor=np.floor,
    ceil=np.ceil,
    fabs=np.abs,
    sign=np.sign,
    fmin=np.minimum,
    fmax=np.maximum,
    where=_np_where,
    and_=np.logical_and,
    or_=np.logical_or,
    not_=np.logical_not,
    isfinite=np.isfinite,
    as_float=lambda b: np.asarray(b, dtype=float),
)
"""numpy back-end: element-wise over arrays of any (broadcastable) shape."""


def casadi_ops(smooth: float | None = None) -> SimpleNamespace:
    """CasADi ``SX`` back-end.

    Parameters
    ----------
    smooth : float, optional
        When given, switches are replaced by smooth blends of this width
        (``where`` becomes a logistic blend of its two branches and
        ``fmin``/``fmax`` soft versions), so that the closed loop is
        differentiable for gradient-based tuning.  ``None`` keeps the exact,
        non-smooth operations.
    """
    import casadi as ca

    def isfinite(x):
        # x - x is 0 for finite x and NaN for +-inf and NaN.
        return (x - x) == 0

    ops = SimpleNamespace(
        name="casadi",
        sin=ca.sin,
        cos=ca.cos,
        tanh=ca.tanh,
        sqrt=ca.sqrt,
        atan2=ca.atan2,
        acos=ca.acos,
        floor=ca.floor,
        ceil=ca.ceil,
        fabs=ca.fabs,
        sign=ca.sign,
        fmin=ca.fmin,
        fmax=ca.fmax,
        where=lambda c, a, b: ca.if_else(c, a, b),
        and_=ca.logic_and,
        or_=ca.logic_or,
        not_=ca.logic_not,
        isfinite=isfinite,
        as_float=lambda b: b,
    )
    if smooth is not None:
        w = float(smooth)
        ops.name = "casadi-smooth"
        ops.sign = lambda x: ca.tanh(x / w)
        ops.fabs = lambda x: ca.sqrt(x * x + w * w)
        ops.fmin = lambda a, b: 0.5 * (a + b - ca.sqrt((a - b) ** 2 + w * w))
        ops.fmax = lambda a, b: 0.5 * (a + b + ca.sqrt((a - b) ** 2 + w * w))
    return ops


def _sign(x):
    return 1.0 if x > 0 else (-1.0 if x < 0 else 0.0)


SCALAR = SimpleNamespace(
    name="scalar",
    sin=math.sin,
    cos=math.cos,
    tanh=math.tanh,
    sqrt=math.sqrt,
    atan2=math.atan2,
    acos=math.acos,
    floor=lambda x: float(math.floor(x)),
    ceil=lambda x: float(math.ceil(x)),
    fabs=abs,
    sign=_sign,
    fmin=min,
    fmax=max,
    where=lambda c, a, b: a if c else b,
    and_=lambda a, b: bool(a) and bool(b),
    or_=lambda a, b: bool(a) or bool(b),
    not_=lambda a: not a,
    isfinite=math.isfinite,
    as_float=float,
)
"""Plain-Python back-end on floats (the benchmark's reference loop)."""
