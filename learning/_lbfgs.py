"""Unconstrained L-BFGS for the CRF's training objective.

Two-loop recursion over a :class:`CurvatureMemory` of the last curvature pairs and a
backtracking Armijo line search, stopping by scipy's relative-decrease rule. Written here rather
than taken from scipy because the CRF needs what L-BFGS-B does not give: a start from a given
curvature memory (leave-one-out folds start from the all-data fit's), and no bound-handling
bookkeeping, which cost as much per iteration as a painting objective evaluation.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

__all__ = ["CurvatureMemory", "Minimum", "minimize_lbfgs"]


@dataclass
class CurvatureMemory:
    """L-BFGS curvature pairs ``s = x_{k+1} - x_k``, ``y = g_{k+1} - g_k``, oldest first.

    A fit leaves its last pairs in ``LinearChainCRF.curvature_``; a leave-one-out fold that
    starts from the all-data optimum starts from its curvature too, so its first step is
    already quasi-Newton (the fold's Hessian is the all-data one minus one demonstration).
    """

    s: list[np.ndarray] = field(default_factory=list)
    y: list[np.ndarray] = field(default_factory=list)

    def copy(self) -> CurvatureMemory:
        return CurvatureMemory(list(self.s), list(self.y))

    def add(self, s: np.ndarray, y: np.ndarray, size: int) -> None:
        # s·y > 0 always holds for l2 > 0 (strongly convex); skip a pair that would make
        # the inverse-Hessian estimate indefinite (l2 = 0, rounding).
        if s @ y > 1e-12 * np.sqrt((s @ s) * (y @ y)):
            self.s.append(s)
            self.y.append(y)
            del self.s[:-size], self.y[:-size]

    def direction(self, gradient: np.ndarray) -> np.ndarray:
        """``-H gradient`` by the two-loop recursion; steepest descent when empty."""
        q = gradient.copy()
        if not self.s:
            return -q
        rhos = [1.0 / (s @ y) for s, y in zip(self.s, self.y, strict=True)]
        alphas = []
        for s, y, rho in zip(self.s[::-1], self.y[::-1], rhos[::-1], strict=True):
            a = rho * (s @ q)
            q -= a * y
            alphas.append(a)
        s, y = self.s[-1], self.y[-1]
        q *= (s @ y) / (y @ y)
        for s, y, rho, a in zip(self.s, self.y, rhos, alphas[::-1], strict=True):
            q += (a - rho * (y @ q)) * s
        return -q


@dataclass(frozen=True)
class Minimum:
    """What :func:`minimize_lbfgs` found: the point, its value, the work done, the memory."""

    x: np.ndarray
    fun: float
    n_iter: int
    n_evaluations: int
    converged: bool
    memory: CurvatureMemory


def minimize_lbfgs(
    fun: Callable[[np.ndarray], tuple[float, np.ndarray]],
    x0: np.ndarray,
    *,
    max_iter: int,
    ftol: float,
    gtol: float,
    n_corrections: int,
    memory: CurvatureMemory | None = None,
) -> Minimum:
    """Unconstrained L-BFGS with a backtracking Armijo line search.

    The CRF objective is smooth and (for l2 > 0) strongly convex, so every step satisfies the
    curvature condition and Armijo alone keeps the search sound; the unit quasi-Newton step is
    accepted almost always, so an iteration costs about one evaluation. Stops when the relative
    decrease ``(f_k - f_{k+1}) / max(|f_k|, |f_{k+1}|, 1) <= ftol`` (scipy's L-BFGS-B rule)
    or ``max |g| <= gtol``. ``memory`` is copied, never changed.
    """
    memory = CurvatureMemory() if memory is None else memory.copy()
    x = np.array(x0, dtype=float)
    f, g = fun(x)
    n_eval = 1
    if np.max(np.abs(g)) <= gtol:
        return Minimum(x, f, 0, n_eval, True, memory)
    n_iter = 0
    converged = False
    while n_iter < max_iter:
        d = memory.direction(g)
        slope = g @ d
        if not slope < 0:  # lost curvature information: restart from steepest descent
            memory = CurvatureMemory()
            d = -g
            slope = -(g @ g)
        step = 1.0 if memory.s else 1.0 / np.sqrt(-slope)
        for _ in range(40):
            x_new = x + step * d
            f_new, g_new = fun(x_new)
            n_eval += 1
            if f_new <= f + 1e-4 * step * slope:
                break
            # Minimizer of the quadratic through f, slope and f_new, kept in [0.1, 0.5] step.
            curve = f_new - f - step * slope
            guess = -slope * step * step / (2.0 * curve) if curve > 0 else 0.5 * step
            step = min(max(guess, 0.1 * step), 0.5 * step)
        else:
            break  # no decrease possible at this precision: x is as good as it gets
        n_iter += 1
        memory.add(x_new - x, g_new - g, n_corrections)
        decrease = (f - f_new) / max(abs(f), abs(f_new), 1.0)
        x, f, g = x_new, f_new, g_new
        if decrease <= ftol or np.max(np.abs(g)) <= gtol:
            converged = True
            break
    return Minimum(x, float(f), n_iter, n_eval, converged, memory)
