"""Levenberg-Marquardt polish (scipy.optimize.least_squares, method 'lm') on the identified set.

GSAA finds the basin; LM reaches the noise floor. The residuals are those whose squares sum to
the objective (MODEL.md §4), and the Jacobian is the same central difference that the
identifiability analysis uses, one population kernel call per evaluation.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ccmma_cli.identify import jacobian
from ccmma_cli.objective import Objective
from ccmma_cli.settings import PolishSettings


@dataclass(frozen=True, eq=False)
class PolishResult:
    x: np.ndarray      # (5J,) full error vector
    fun: float
    nfev: int
    njev: int
    message: str
    wall_s: float


def polish(objective: Objective, start, free_index, settings: PolishSettings) -> PolishResult:
    start = np.asarray(start, dtype=np.float64).ravel().copy()
    free = np.asarray(free_index, dtype=np.int64)
    t0 = time.perf_counter()

    def full(x):
        e = start.copy()
        e[free] = x
        return e

    def fun(x):
        return objective.residuals(full(x)[None, :])[0]

    def jac(x):
        return jacobian(objective, full(x), free)

    if free.size == 0:
        F = float(objective.evaluate(start[None, :])[0])
        return PolishResult(start, F, 1, 0, "nothing to polish: no identified parameter", 0.0)
    # imported here, not at the top: scipy.optimize takes ~0.12 s to import (it brings linprog,
    # sparse, special and fft), which `verify`, `inspect` and `calibrate --no-polish` need not pay
    from scipy.optimize import least_squares

    res = least_squares(fun, start[free], jac=jac, method="lm", ftol=settings.ftol, xtol=settings.ftol,
                        gtol=settings.ftol, max_nfev=settings.max_nfev, x_scale="jac")
    x = full(res.x)
    F = float(objective.evaluate(x[None, :])[0])
    return PolishResult(x=x, fun=F, nfev=int(res.nfev), njev=int(res.njev or 0),
                        message=str(res.message), wall_s=time.perf_counter() - t0)
