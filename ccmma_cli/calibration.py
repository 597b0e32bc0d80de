"""Orchestration: (arm, session, optimizer config, seed) -> Calibration. No printing, no files."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ccmma_cli import identify
from ccmma_cli.arm import ArmModel
from ccmma_cli.errors import CalibrationError
from ccmma_cli.gsaa import Gsaa, SolverResult
from ccmma_cli.objective import Design, ErrorStats, Objective
from ccmma_cli.polish import PolishResult, polish
from ccmma_cli.session import Session
from ccmma_cli.settings import OptimizerConfig


@dataclass(frozen=True, eq=False)
class Calibration:
    """Everything a calibration found; `result.py` writes it, the CLI renders it."""

    arm: ArmModel
    errors: np.ndarray                      # (J, 5) identified table, fixed parameters 0
    identifiability: identify.Identifiability          # at the solution (the one reported)
    identifiability_start: identify.Identifiability    # at the nominal arm (the one searched)
    uncertainty: dict                       # identified name -> standard uncertainty (mm / rad)
    dof: int
    before: ErrorStats
    after: ErrorStats
    objective_start: float
    objective_gsaa: float
    objective_polish: float | None
    gsaa: SolverResult
    polish: PolishResult | None
    seed: int
    config: OptimizerConfig
    lower: np.ndarray                       # (n_free,) search box of the identified set
    upper: np.ndarray
    wall_s: float
    design: Design
    notes: tuple[str, ...] = ()

    @property
    def objective_final(self) -> float:
        return self.objective_polish if self.objective_polish is not None else self.objective_gsaa

    @property
    def improvement(self) -> dict:
        """The paper's ratios: mean position error and max length error, before / after."""
        def ratio(a, b):
            return float(a / b) if b > 0 else float("inf")
        return {"position_mean": ratio(self.before.position.mean_mm, self.after.position.mean_mm),
                "length_max": ratio(self.before.length.max_mm, self.after.length.max_mm)}


def calibrate(arm: ArmModel, session: Session, config: OptimizerConfig, seed: int = 0,
              do_polish: bool | None = None, callback: Callable | None = None) -> Calibration:
    """Identify the arm's errors from a session (MODEL.md §4-7): rank analysis at the nominal
    arm, GSAA over the identified set inside the config's bounds, LM polish, rank analysis again
    at the solution (re-polished without any parameter that no longer passes), uncertainties."""
    t0 = time.perf_counter()
    if session.n_joints != arm.n_joints:
        raise CalibrationError(f"the session has {session.n_joints} reading columns but the arm "
                               f"'{arm.name}' has {arm.n_joints} joints", path=session.source,
                               field="/readings", fix="pass the arm the session was recorded with (--arm)")
    do_polish = config.polish.enabled if do_polish is None else do_polish
    objective = Objective.from_session(arm, session)
    n = objective.n_params
    zero = np.zeros(n)
    before = objective.stats(zero)
    start = identify.analyse(objective, zero, config.tolerance)
    if start.rank == 0:
        raise CalibrationError("no parameter error is identifiable from this session", path=session.source,
                               fix="record more poses per hole, more holes or another placement (see ccmma plan)")
    free = start.free_index
    half = config.bounds.half_widths(arm.n_joints)[free]

    def population_objective(x):
        pop = np.zeros((x.shape[0], n))
        pop[:, free] = x
        return objective.evaluate(pop)

    rng = np.random.default_rng(seed)
    solver = Gsaa(population_objective, -half, half, config.gsaa, rng, x0=np.zeros(free.size))
    gsaa_result = solver.solve(callback=callback)
    x = zero.copy()
    x[free] = gsaa_result.x
    notes = []
    pol = None
    if do_polish:
        pol = polish(objective, x, free, config.polish)
        if pol.fun <= gsaa_result.fun:
            x = pol.x
        else:
            notes.append("the polish ended above the GSAA result; the GSAA result is kept")
    final = identify.analyse(objective, x, config.tolerance)
    if set(final.identified) != set(start.identified):
        dropped = sorted(set(start.identified) - set(final.identified), key=arm.parameter_names.index)
        added = sorted(set(final.identified) - set(start.identified), key=arm.parameter_names.index)
        x[np.setdiff1d(np.arange(n), final.free_index)] = 0.0
        if dropped:
            notes.append(f"no longer identifiable at the solution, fixed at 0: {', '.join(dropped)}")
        if added:
            notes.append(f"identifiable at the solution, added: {', '.join(added)}")
        if do_polish:
            pol2 = polish(objective, x, final.free_index, config.polish)
            pol = PolishResult(x=pol2.x, fun=pol2.fun, nfev=pol.nfev + pol2.nfev, njev=pol.njev + pol2.njev,
                               message=pol2.message, wall_s=pol.wall_s + pol2.wall_s)
            x = pol.x
    F_final = float(objective.evaluate(x[None, :])[0])
    sigma, dof, _ = identify.uncertainty(objective, x, final.free_index, F_final)
    names = arm.parameter_names
    uncertainty = {names[k]: float(s) for k, s in zip(final.free_index, sigma, strict=True)}
    after = objective.stats(x)
    return Calibration(arm=arm, errors=x.reshape(arm.n_joints, 5), identifiability=final,
                       identifiability_start=start, uncertainty=uncertainty, dof=int(dof), before=before,
                       after=after, objective_start=float(before.objective),
                       objective_gsaa=float(gsaa_result.fun),
                       objective_polish=None if pol is None else F_final, gsaa=gsaa_result, polish=pol,
                       seed=int(seed), config=config, lower=-half, upper=half,
                       wall_s=time.perf_counter() - t0, design=objective.design, notes=tuple(notes))
