"""Public forward kinematics: validates and casts, then calls the numba kernels."""

from __future__ import annotations

import numpy as np

from ccmma_cli import _kernels
from ccmma_cli.arm import ArmModel
from ccmma_cli.errors import CcmmaError
from ccmma_cli.thermal import Scales


def joint_types(arm: ArmModel) -> np.ndarray:
    """(J,) int64 kernel codes: 1 revolute, 0 prismatic."""
    return np.ascontiguousarray(arm.revolute.astype(np.int64))


def reading_trig(arm: ArmModel, readings: np.ndarray) -> np.ndarray:
    """(N, J) readings (mm / rad) -> (N, J, 2) C-contiguous: (cos q, sin q) for revolute
    columns, (q, 0) for prismatic ones. Computed once per session."""
    q = np.asarray(readings, dtype=np.float64)
    if q.ndim != 2 or q.shape[1] != arm.n_joints:
        raise CcmmaError(f"readings must have shape (N, {arm.n_joints}), got {q.shape}",
                         field="readings")
    return np.ascontiguousarray(reading_trig_t(arm, q).transpose(2, 0, 1))


def reading_trig_t(arm: ArmModel, readings: np.ndarray, order=None) -> np.ndarray:
    """The same values joint-major, (J, 2, N) C-contiguous, of the samples in `order` (default
    all, as given): one joint's values contiguous over samples, as the objective kernel reads
    them. One kernel pass (numpy twin: `reference.reading_trig_t`)."""
    q = np.asarray(readings, dtype=np.float64)
    if q.ndim != 2 or q.shape[1] != arm.n_joints:
        raise CcmmaError(f"readings must have shape (N, {arm.n_joints}), got {q.shape}",
                         field="readings")
    order = np.arange(q.shape[0]) if order is None else np.asarray(order, dtype=np.int64)
    out = np.empty((arm.n_joints, 2, order.shape[0]))
    _kernels.trig_joint_major(np.ascontiguousarray(q), np.ascontiguousarray(order), joint_types(arm), out)
    return out


def as_population(arm: ArmModel, errors) -> np.ndarray:
    """None, (J, 5), (5J,), (P, J, 5) or (P, 5J) -> (P, 5J) C-contiguous float64."""
    J = arm.n_joints
    if errors is None:
        return np.zeros((1, 5 * J))
    e = np.asarray(errors, dtype=np.float64)
    if e.shape in ((J, 5), (5 * J,)):
        e = e.reshape(1, 5 * J)
    elif e.ndim == 3 and e.shape[1:] == (J, 5):
        e = e.reshape(e.shape[0], 5 * J)
    if e.ndim != 2 or e.shape[1] != 5 * J:
        raise CcmmaError(f"error tables must have shape (P, {J}, 5) or (P, {5 * J}), got {e.shape}",
                         field="errors")
    if not np.all(np.isfinite(e)):
        raise CcmmaError("error tables contain NaN or Inf", field="errors")
    return np.ascontiguousarray(e)


def positions_population(arm: ArmModel, readings: np.ndarray, errors, scales=None) -> np.ndarray:
    """Probe positions (P, N, 3) in mm for a population of error tables (at 20 °C); `scales`
    (thermal.Scales of these samples, or None) expands the arm to the temperatures they were read at."""
    trig = reading_trig(arm, readings)
    pop = as_population(arm, errors)
    out = np.empty((pop.shape[0], trig.shape[0], 3))
    consts = np.empty((pop.shape[0], arm.n_joints, 12))
    lscale, lon = (Scales.off() if scales is None else scales).kernel_rows(arm.n_joints)
    if lscale.shape[1] not in (1, trig.shape[0]):
        raise CcmmaError(f"{lscale.shape[1]} temperature factors for {trig.shape[0]} samples", field="scales")
    _kernels.positions_population(trig, joint_types(arm), np.ascontiguousarray(arm.nominal.ravel()),
                                  pop, np.ascontiguousarray(arm.tool_mm), lscale, lon, consts, out)
    return out


def positions(arm: ArmModel, readings: np.ndarray, errors=None, scales=None) -> np.ndarray:
    """Probe positions (N, 3) in mm for one error table (None: the nominal arm)."""
    pop = as_population(arm, errors)
    if pop.shape[0] != 1:
        raise CcmmaError("positions() takes one error table; use positions_population()",
                         field="errors")
    return positions_population(arm, readings, pop, scales)[0]
