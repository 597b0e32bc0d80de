"""Levenberg-Marquardt polish (scipy.optimize.least_squares, method 'lm') on the identified set.

GSAA finds the basin; LM reaches the noise floor. The residuals are those whose squares sum to
the objective (MODEL.md §4), and the Jacobian is the one the identifiability analysis uses
(analytic, accumulated by `Objective.jacobian_summary`).

MINPACK is given a compressed problem with the same iterations: at every point x the
accumulated R factor [[R, z], [0, rho]] of [J | r] (`Objective.jacobian_summary`, block by
block, never the (3N + K) x n Jacobian) yields n + 1 residuals f = [z, rho] and the Jacobian
[R; 0]. They have the norm |r|, the Gram matrix J^T J, the gradient J^T r and the column norms
of the real problem, which is all that MINPACK's lmder uses (its QR, the LM parameter, the
'jac' scaling, the ftol/xtol/gtol tests), so the steps are those of the full problem up to
rounding. The cost: every residual evaluation accumulates the Jacobian (it comes with the same
pass), and the following Jacobian call at that point is free.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ccmma_cli.identify import steps
from ccmma_cli.objective import Objective
from ccmma_cli.settings import PolishSettings

FINAL_STEPS = 2     # Gauss-Newton steps after MINPACK stops, each kept only if it shortens the next one


@dataclass(frozen=True, eq=False)
class PolishResult:
    x: np.ndarray      # (5J,) full error vector
    fun: float
    nfev: int
    njev: int
    message: str
    wall_s: float


def compressed_problem(objective: Objective, errors, free) -> np.ndarray:
    """(n + 1, n + 1) upper triangular [[R, z], [0, rho]]: the R factor of [J | r] at `errors`
    for the free columns (J^T J = R^T R, J^T r = R^T z, |r|^2 = |z|^2 + rho^2)."""
    free = np.asarray(free, dtype=np.int64)
    s = objective.jacobian_summary(errors, free, steps(objective)[free], nuisance=False, resid=True)
    rows = np.vstack([s.R.reshape(-1, s.R.shape[2]), np.column_stack([s.J_l, s.r_l])])
    return np.linalg.qr(rows, mode="r")


def polish(objective: Objective, start, free_index, settings: PolishSettings) -> PolishResult:
    start = np.asarray(start, dtype=np.float64).ravel().copy()
    free = np.asarray(free_index, dtype=np.int64)
    t0 = time.perf_counter()
    cache: dict[bytes, np.ndarray] = {}

    def full(x):
        e = start.copy()
        e[free] = x
        return e

    def factor(x):
        key = np.asarray(x, dtype=np.float64).tobytes()
        R = cache.get(key)
        if R is None:
            R = compressed_problem(objective, full(x), free)
            if len(cache) > 4:
                cache.clear()
            cache[key] = R
        return R

    def fun(x):
        return factor(x)[:, -1].copy()

    def jac(x):
        return factor(x)[:, :-1].copy()

    if free.size == 0:
        F = float(objective.evaluate(start[None, :])[0])
        return PolishResult(start, F, 1, 0, "nothing to polish: no identified parameter", 0.0)
    # imported here, not at the top: scipy.optimize takes ~0.12 s to import (it brings linprog,
    # sparse, special and fft), which `verify`, `inspect` and `calibrate --no-polish` need not pay
    from scipy.optimize import least_squares

    res = least_squares(fun, start[free], jac=jac, method="lm", ftol=settings.ftol, xtol=settings.ftol,
                        gtol=settings.ftol, max_nfev=settings.max_nfev, x_scale="jac")
    x = full(res.x)
    nfev = int(res.nfev)
    # MINPACK's ftol test stops once a step would lower F by less than ftol * F; at 1e-12 that
    # leaves x up to ~1e-5 sigma from the minimum, and where it stops depends on the rounding of
    # every earlier step. Gauss-Newton steps on the same analytic factor finish the descent. A
    # step is kept when it shortens z (|z| = |R dx|, the Gauss-Newton step in the metric of J^T J,
    # zero at the minimum): F itself cannot tell points this close apart (its change, ~1e-20 F,
    # is below its rounding). docs/DESIGN.md, "Scale".
    k = free.size
    R = factor(x[free])
    for _ in range(FINAL_STEPS):
        try:
            step = np.linalg.solve(R[:k, :k], -R[:k, k])
        except np.linalg.LinAlgError:
            break
        if not np.all(np.isfinite(step)):
            break
        trial = x.copy()
        trial[free] += step
        R_trial = factor(trial[free])
        nfev += 1
        if not np.linalg.norm(R_trial[:k, k]) < np.linalg.norm(R[:k, k]):
            break
        x, R = trial, R_trial
    F = float(objective.evaluate(x[None, :])[0])
    return PolishResult(x=x, fun=F, nfev=nfev, njev=int(res.njev or 0),
                        message=str(res.message), wall_s=time.perf_counter() - t0)
