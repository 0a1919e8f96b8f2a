"""A counter-based random generator written in exact floating-point arithmetic.

Every random effect of the simulator (LiDAR range noise, dropped scans,
control-timer jitter, random wheel slip) is a pure function of a key
``(seed, rollout key, stream, counter, index)``: no generator state is carried
between steps, so a draw is the same whichever engine computes it, in whatever
order, on however many threads.

The hash works on integers held exactly in doubles: the state is an integer in
``[0, P)`` with the prime ``P = 67,108,859 < 2**26``, so every product of two
states is below ``2**52`` and exact.  Keys are added, then the state is sent
through the cube map ``x -> x**3 mod P`` twice (a bijection, since ``P = 2 mod
3``; the nonlinearity that a linear congruential map lacks).  ``mod`` is
``x - floor(x / P) P`` with a one-step correction: IEEE division, floor,
multiplication and subtraction are correctly rounded in numpy and in C alike,
so the numpy and compiled engines produce the same bits.

Normal deviates are Irwin-Hall sums of four 13-bit uniforms, scaled to unit
variance: bounded by ``2 sqrt(3)`` (about 3.46 sigma), which lets the
simulator skip obstacles that no noisy beam can bring within reach.

>>> import numpy as np
>>> from smc_tune.runtime.ops import NP
>>> u = uniform(NP, key(NP, 0, 1, 2), np.arange(20000.0))
>>> bool(abs(u.mean() - 0.5) < 0.01)
True
"""

from __future__ import annotations

import math

__all__ = ["P", "NORMAL_BOUND", "key", "mix", "uniform", "normal", "STREAMS"]

P = 67108859.0
"""The modulus: the largest prime below 2**26 that is 2 mod 3."""

NORMAL_BOUND = 2.0 * math.sqrt(3.0)
"""``|normal(...)| <= NORMAL_BOUND`` always."""

_A = 39746527.0  # multiplier of the index before it is added (odd, < P)
_HALF = 8192.0  # 2**13: a state splits into two 13-bit uniforms

#: Stream constants: one per kind of random effect, so that streams never share draws.
STREAMS = {"noise": 101.0, "drop": 211.0, "jitter": 307.0, "slip_r": 401.0, "slip_l": 503.0, "cmd_lat": 601.0,
           "scan_lat": 701.0}


_INV_P = 1.0 / P


def _mod(ops, x):
    # floor(x / P) from a product, off by at most one either way; r is exact.
    r = x - ops.floor(x * _INV_P) * P
    r = ops.where(r < 0.0, r + P, r)
    return ops.where(r >= P, r - P, r)


def _cube(ops, x):
    return _mod(ops, _mod(ops, x * x) * x)


def mix(ops, h, k, c: float = 0.0):
    """Fold the whole number ``k`` (``0 <= k < 2**26``) and constant ``c`` into the state ``h``."""
    return _cube(ops, _cube(ops, _mod(ops, h + _mod(ops, k * _A) + c)))


def key(ops, seed, rollout, stream):
    """State of a rollout's stream: ``seed`` and ``rollout`` are whole numbers below ``2**26``."""
    return mix(ops, mix(ops, seed * 0.0 + 12345.0, seed, 7.0), rollout, stream)


def uniform(ops, h, counter):
    """One uniform in (0, 1) for ``counter`` (a whole number) of the stream state ``h``."""
    return (mix(ops, h, counter, 11.0) + 0.5) / P


def normal(ops, h, counter, index=None, *, state=None):
    """A unit-variance deviate (Irwin-Hall of four uniforms), bounded by :data:`NORMAL_BOUND`.

    ``counter`` and ``index`` (e.g. scan number and beam) are whole numbers.
    ``state``: ``mix(ops, h, counter, 13.0)`` when the caller has it (one per
    scan, shared by its beams).
    """
    g = mix(ops, h, counter, 13.0) if state is None else state
    if index is not None:
        g = mix(ops, g, index, 17.0)
    g2 = _cube(ops, _mod(ops, g + 19.0))
    s = 0.0
    for v in (g, g2):
        hi = ops.floor(v / _HALF)
        lo = v - hi * _HALF
        s = s + (hi + 0.5) / _HALF + (lo + 0.5) / _HALF
    return (s - 2.0) * math.sqrt(3.0)
