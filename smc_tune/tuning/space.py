"""The search space: the four gains (and optionally avoidance-rule settings) under the root condition.

Coordinates
-----------
Optimizers work in ``y``: the logarithms of the four gains, then each rule
setting scaled to [0, 1] over its bounds.  In ``y`` the feasible set

    log(lo) <= log(lambda) <= log(hi),   0 <= rule <= 1,
    log lambda_d + log lambda_i - 2 log lambda_p <= log((1 - delta) / 4)

is a convex polyhedron: the root condition ``lambda_p^2 > 4 lambda_d lambda_i``
with margin ``delta`` is one linear inequality.  (In the gains themselves it is
*not* convex: ``(1, 4, 0)`` and ``(1, 0, 4)`` are feasible, their midpoint is
not; so the Euclidean projection is taken in ``y``, where it is a convex QP.)

The sampled loop's condition (:func:`smc_tune.runtime.records.discrete_margin`),
``4 lambda_d + T^2 lambda_i <= (1 - delta_T) 2 T lambda_p``, is in ``y``

    log(4 exp(y_d) + T^2 exp(y_i)) - y_p <= log(2 T (1 - delta_T)),

a log-sum-exp below a linear function: convex too, so the projection stays one
convex (exponential-cone) problem.

Constraint convention: ``g(x) <= 0`` is feasible, everywhere.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field

import numpy as np

from ..runtime.records import GAIN_NAMES, N_GAINS, Gains

__all__ = ["SearchSpace", "Candidate", "CATEGORIES"]

RULE_NAMES = ("r_o", "release", "hold_time", "u_avoid", "w_avoid", "wait_rate", "settle_time", "phi", "gamma",
              "offset", "offset_time")
#: Categorical rule settings a search may take as a coordinate, with their choices (the index is the value).
CATEGORIES = {"turn": ("left", "away"), "wait": ("off", "after", "during")}


@dataclass(frozen=True)
class Candidate:
    """A point of the search space in physical units."""

    gains: Gains
    rule: dict = field(default_factory=dict)  #: rule setting name -> value

    def as_dict(self) -> dict:
        """Gains and rule settings as one ``name -> value`` dictionary."""
        d = {n: getattr(self.gains, n) for n in GAIN_NAMES}
        d.update(self.rule)
        return d


class SearchSpace:
    """Bounds, root-condition margin and coordinates of a search.

    Parameters
    ----------
    bounds : dict
        ``name -> (lo, hi)`` for the four gains (all ``lo > 0``) and any rule
        settings of :data:`RULE_NAMES` to search.
    margin : float
        ``delta`` in ``4 lambda_d lambda_i <= (1 - delta) lambda_p^2``, in [0, 1).
    discrete : (period, margin), optional
        Also hold the sampled loop's condition at control period ``T`` [s] with margin ``delta_T`` in [0, 1):
        ``discrete_margin(gains, T) >= delta_T``.  ``None``: only the root condition.
    categorical : tuple of str, or dict of str -> choices
        Categorical settings of :data:`CATEGORIES` searched too (mixed-integer), each
        over all its choices or those given: coordinate ``y`` in ``[0, n - 1]`` for ``n`` choices, rounded to the
        index of a choice (``turn``: 0 left, 1 away; ``wait``: 0 off, 1 after, 2 during).  They come last.
    """

    def __init__(self, bounds: dict, margin: float = 0.05, categorical: tuple = (), discrete: tuple | None = None):
        missing = [n for n in GAIN_NAMES if n not in bounds]
        if missing:
            raise ValueError(f"search bounds missing for {', '.join(missing)}")
        unknown = [n for n in bounds if n not in GAIN_NAMES and n not in RULE_NAMES]
        if unknown:
            raise ValueError(f"unknown search parameter(s): {', '.join(unknown)}")
        for n, (lo, hi) in bounds.items():
            if not (math.isfinite(lo) and math.isfinite(hi)) or not lo < hi:
                raise ValueError(f"search.{n}: bounds must satisfy lo < hi, got [{lo}, {hi}]")
            if n in GAIN_NAMES and lo <= 0:
                raise ValueError(f"search.{n}: the lower bound must be > 0 (the search is in log-gains)")
        if not 0 <= margin < 1:
            raise ValueError(f"root margin must be in [0, 1), got {margin}")
        self.bounds = {n: (float(lo), float(hi)) for n, (lo, hi) in bounds.items()}
        self.margin = float(margin)
        if discrete is not None:
            period, dmargin = map(float, discrete)
            if not (period > 0 and math.isfinite(period)) or not 0 <= dmargin < 1:
                raise ValueError(f"discrete: need a period > 0 and a margin in [0, 1), got {discrete}")
            discrete = (period, dmargin)
        self.discrete = discrete
        bad = [n for n in categorical if n not in CATEGORIES]
        if bad:
            raise ValueError(f"unknown categorical setting(s): {', '.join(bad)}; known: {', '.join(CATEGORIES)}")
        cats = categorical if isinstance(categorical, dict) else {n: CATEGORIES[n] for n in categorical}
        for n, ch in cats.items():
            if len(ch) < 2 or any(c not in CATEGORIES[n] for c in ch):
                raise ValueError(f"categorical {n}: at least two of {', '.join(CATEGORIES[n])}, got {list(ch)}")
        self.categorical = tuple(n for n in CATEGORIES if n in cats)
        #: The choices each categorical coordinate takes (its value is an index into them).
        self.choices = {n: tuple(cats[n]) for n in self.categorical}
        self.bounds.update({n: (0.0, float(len(self.choices[n]) - 1)) for n in self.categorical})
        self.rule_names = tuple(n for n in RULE_NAMES if n in bounds) + self.categorical
        self.names = GAIN_NAMES + self.rule_names
        self.lower = np.array([self._to_y1(n, self.bounds[n][0]) for n in self.names])
        self.upper = np.array([self._to_y1(n, self.bounds[n][1]) for n in self.names])
        self._proj = None

    # -- coordinates ---------------------------------------------------------
    @property
    def dim(self) -> int:
        """Number of search coordinates (4 gains and the searched rule settings)."""
        return len(self.names)

    @property
    def categorical_indices(self) -> list:
        """Positions of the categorical coordinates in ``y``."""
        return [self.names.index(n) for n in self.categorical]

    def _to_y1(self, name, v):
        if name in GAIN_NAMES:
            return math.log(v)
        if name in self.categorical:
            return float(self.choices[name].index(v)) if isinstance(v, str) else float(v)
        lo, hi = self.bounds[name]
        return (v - lo) / (hi - lo)

    def to_y(self, cand) -> np.ndarray:
        """Coordinates of a :class:`Candidate`, :class:`Gains` or physical vector."""
        if isinstance(cand, Gains):
            cand = Candidate(cand)
        if isinstance(cand, Candidate):
            d = cand.as_dict()
            return np.array([self._to_y1(n, d[n]) for n in self.names])
        x = np.asarray(cand, dtype=float)
        return np.array([self._to_y1(n, v) for n, v in zip(self.names, x)])

    def to_x(self, y) -> np.ndarray:
        """Physical values ``[lambda_p, lambda_i, lambda_d, k, rule...]`` of coordinates ``y`` (..., dim)."""
        y = np.asarray(y, dtype=float)
        x = np.empty_like(y)
        x[..., :4] = np.exp(y[..., :4])
        for j, n in enumerate(self.rule_names, start=N_GAINS):
            lo, hi = self.bounds[n]
            if n in self.categorical:
                x[..., j] = np.clip(np.floor(y[..., j] + 0.5), lo, hi)  # the index of a choice
            else:
                x[..., j] = lo + (hi - lo) * y[..., j]
        if "release" in self.rule_names and "r_o" in self.rule_names:
            # The rule never releases closer than it triggers: report the effective value.
            jr, jo = self.names.index("release"), self.names.index("r_o")
            x[..., jr] = np.maximum(x[..., jr], x[..., jo])
        return x

    def rule_of(self, values: dict) -> dict:
        """Rule settings of ``{name: physical value}`` (gains left out): a categorical index becomes its
        choice (``{"turn": 1.0}`` -> ``{"turn": "away"}``)."""
        return {n: (self.choices[n][int(round(v))] if n in self.categorical else float(v))
                for n, v in values.items() if n in self.rule_names}

    def sim_values(self, name: str, values):
        """The simulator's value of a rule coordinate's physical values: a categorical index into this space's
        choices becomes the index into :data:`CATEGORIES` (what the simulator reads); others as they are."""
        if name not in self.categorical:
            return values
        glob = np.array([CATEGORIES[name].index(c) for c in self.choices[name]], dtype=float)
        return glob[np.clip(np.rint(values), 0, len(glob) - 1).astype(int)]

    def candidate(self, y) -> Candidate:
        """The candidate at search coordinates ``y``: its gains and rule settings."""
        x = self.to_x(y)
        return Candidate(Gains(*x[:N_GAINS]), self.rule_of(dict(zip(self.rule_names, x[N_GAINS:]))))

    # -- constraints -----------------------------------------------------------
    def root_constraint(self, y) -> np.ndarray:
        """``g(y) <= 0`` form of the root condition with margin (in log coordinates)."""
        y = np.asarray(y, dtype=float)
        return y[..., 2] + y[..., 1] - 2 * y[..., 0] - math.log((1 - self.margin) / 4)

    def discrete_constraint(self, y) -> np.ndarray:
        """``g(y) <= 0`` form of the sampled loop's condition with margin (zeros when it is not held)."""
        y = np.asarray(y, dtype=float)
        if self.discrete is None:
            return np.zeros(y.shape[:-1])
        T, d = self.discrete
        return np.logaddexp(y[..., 2] + math.log(4.0), y[..., 1] + 2 * math.log(T)) - y[..., 0] \
            - math.log(2 * T * (1 - d))

    def root_margin(self, x) -> np.ndarray:
        """``1 - 4 lambda_d lambda_i / lambda_p^2`` of physical vectors (..., dim)."""
        x = np.asarray(x, dtype=float)
        return 1 - 4 * x[..., 2] * x[..., 1] / x[..., 0] ** 2

    def is_feasible(self, y, tol: float = 1e-9) -> np.ndarray:
        """Whether coordinates lie within the bounds and meet the root condition (to ``tol``)."""
        y = np.asarray(y, dtype=float)
        inb = np.all((y >= self.lower - tol) & (y <= self.upper + tol), axis=-1)
        return inb & (self.root_constraint(y) <= tol) & (self.discrete_constraint(y) <= tol)

    def trust_region(self, y0, trust: float | None, gains_only: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """``(lower, upper)``: the box of the search coordinates kept within ``trust`` of ``y0`` (every
        coordinate, or with ``gains_only`` the four log-gains, the rule's keeping their whole range); the whole
        box for ``trust=None``.

        >>> sp = SearchSpace({"lambda_p": (0.1, 10.0), "lambda_i": (0.1, 10.0), "lambda_d": (1e-6, 1.0),
        ...                   "k": (1e-3, 1.0)})
        >>> lo, hi = sp.trust_region(np.log([1.0, 0.11, 0.01, 0.1]), 0.5)
        >>> np.round(np.exp(lo), 4).tolist(), np.round(np.exp(hi), 4).tolist()
        ([0.6065, 0.1, 0.0061, 0.0607], [1.6487, 0.1814, 0.0165, 0.1649])
        """
        lo, hi = self.lower.copy(), self.upper.copy()
        if trust is not None:
            n = len(GAIN_NAMES) if gains_only else self.dim
            y0 = np.asarray(y0, dtype=float)
            lo[:n] = np.maximum(lo[:n], y0[:n] - trust)
            hi[:n] = np.minimum(hi[:n], y0[:n] + trust)
        return lo, hi

    # -- projection (cvxpy) -----------------------------------------------------
    def project(self, y) -> np.ndarray:
        """Euclidean projection of ``y`` (dim,) or (n, dim) onto the feasible polyhedron.

        Solved as a QP with cvxpy (compiled once per space, re-solved with a
        parameter per point).  Feasible points are returned unchanged.
        """
        Y = np.atleast_2d(np.asarray(y, dtype=float))
        out = Y.copy()
        for i, row in enumerate(Y):
            if self.is_feasible(row, tol=0.0):
                continue
            out[i] = self._solve(row)
        return out if np.ndim(y) == 2 else out[0]

    def _solve(self, row):
        import cvxpy as cp

        if self._proj is None:
            v = cp.Variable(self.dim)
            p = cp.Parameter(self.dim)
            cons = [v >= self.lower, v <= self.upper,
                    v[2] + v[1] - 2 * v[0] <= math.log((1 - self.margin) / 4)]
            if self.discrete is not None:
                T, d = self.discrete
                cons.append(cp.log_sum_exp(cp.hstack([v[2] + math.log(4.0), v[1] + 2 * math.log(T)])) - v[0]
                            <= math.log(2 * T * (1 - d)))
            prob = cp.Problem(cp.Minimize(cp.sum_squares(v - p)), cons)
            self._proj = (prob, v, p)
        prob, v, p = self._proj
        p.value = row
        # (The exponential cone of the sampled-loop condition is solved to 1e-9, the polyhedron to 1e-12; an
        # answer Clarabel calls inaccurate at that is still within it, and is tightened onto the set below.)
        tol, kt = (1e-12, 1e-10) if self.discrete is None else (1e-9, 1e-8)
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message="Solution may be inaccurate")
            prob.solve(solver=cp.CLARABEL, tol_gap_abs=tol, tol_gap_rel=tol, tol_feas=tol, tol_ktratio=kt)
        if v.value is None:
            raise RuntimeError(f"projection failed: {prob.status}")
        z = np.asarray(v.value, dtype=float)
        z[3:] = row[3:]  # (no condition couples k and the rule: their projection is the clip below, exactly)
        # Tighten onto the set against the solver's tolerance.
        z = np.clip(z, self.lower, self.upper)
        # (Raising log lambda_p eases both conditions.)
        excess = max(self.root_constraint(z) / 2, self.discrete_constraint(z))
        if excess > 0:
            z[0] += excess + 1e-12
            z = np.clip(z, self.lower, self.upper)
        return z

    def __getstate__(self):
        d = dict(self.__dict__)
        d["_proj"] = None  # cvxpy problems stay in their process
        return d
