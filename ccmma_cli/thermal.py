"""Temperatures referred to 20 °C: the length scales that a session's temperatures imply.

Certified board distances and calibrated link lengths are values at 20 °C (ISO 1). A board at
T_b is longer by the factor 1 + alpha_b (T_b - 20); joint j's constant lengths l_j and d_j (nominal
plus error) by 1 + alpha_j (T_j - 20), and the tool offset by 1 + alpha_tool (T - 20) with the
temperature of the last joint. Prismatic readings are not scaled: an encoder's scale is taken as
low-expansion (glass or invar), so only the arm's structure and the board expand.

The kernel takes the scales, never temperatures: `link_scales` (N, J) and `tool_scales` (N,) per
sample. Both are None when nothing expands, so that a session without temperatures is evaluated
exactly as before.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ccmma_cli.arm import ArmModel

REFERENCE_C = 20.0


def joint_temperatures(arm_temperature_C: np.ndarray | None, n_samples: int, n_joints: int) -> np.ndarray | None:
    """(N,) or (N, J) readings -> (N, J) per joint, or None without temperatures."""
    if arm_temperature_C is None:
        return None
    t = np.asarray(arm_temperature_C, dtype=np.float64)
    return np.repeat(t[:, None], n_joints, axis=1) if t.ndim == 1 else t.reshape(n_samples, n_joints)


def link_scales(arm: ArmModel, arm_temperature_C: np.ndarray | None, n_samples: int) -> np.ndarray | None:
    """(N, J) factors for l_j and d_j, or None when the arm does not expand or no temperature is known."""
    t = joint_temperatures(arm_temperature_C, n_samples, arm.n_joints)
    if t is None or not np.any(arm.cte_per_K):
        return None
    return np.ascontiguousarray(1.0 + arm.cte_per_K[None, :] * (t - REFERENCE_C))


def tool_scales(arm: ArmModel, arm_temperature_C: np.ndarray | None, n_samples: int) -> np.ndarray | None:
    """(N,) factors for the tool offset (at the last joint's temperature), or None."""
    t = joint_temperatures(arm_temperature_C, n_samples, arm.n_joints)
    if t is None or not arm.tool_cte_per_K:
        return None
    return np.ascontiguousarray(1.0 + arm.tool_cte_per_K * (t[:, -1] - REFERENCE_C))


def board_scale(board_cte_per_K: float | None, board_temperature_C: np.ndarray | None, placement: int) -> float:
    """The factor of placement `placement`'s certified distances (1.0 without a board temperature)."""
    if board_temperature_C is None or board_cte_per_K is None:
        return 1.0
    return float(1.0 + board_cte_per_K * (board_temperature_C[placement] - REFERENCE_C))


@dataclass(frozen=True)
class Corrections:
    """What the temperatures change, for the result: µm at the longest board distance and per link."""

    board_um: dict          # placement -> change of its longest certified distance, µm
    links_um: dict          # parameter name (l1, d2, ...) -> largest change over the samples, µm
    tool_um: float          # largest change of |tool_mm|, µm

    def to_dict(self) -> dict:
        return {"board_um": {str(k): float(v) for k, v in self.board_um.items()},
                "links_um": {k: float(v) for k, v in self.links_um.items()}, "tool_um": float(self.tool_um)}


def corrections(arm: ArmModel, session, errors: np.ndarray | None = None) -> Corrections:
    """The size of each correction a session's temperatures imply for this arm (errors: (J, 5) or None)."""
    n = session.n_samples
    board = {}
    span = float(np.max(np.linalg.norm(session.board_positions_mm - session.board_positions_mm[0], axis=1)))
    for p in np.unique(session.placement):
        board[int(p)] = (board_scale(session.board_cte_per_K, session.board_temperature_C, int(p)) - 1.0) * span * 1e3
    links = {}
    scales = link_scales(arm, session.arm_temperature_C, n)
    actual = np.asarray(arm.nominal) + (0.0 if errors is None else np.asarray(errors).reshape(arm.n_joints, 5))
    if scales is not None:
        for j in range(arm.n_joints):
            dev = float(np.max(np.abs(scales[:, j] - 1.0)))
            for k, f in ((0, "l"), (1, "d")):
                if actual[j, k] and dev:
                    links[f"{f}{j + 1}"] = dev * abs(actual[j, k]) * 1e3
    tscale = tool_scales(arm, session.arm_temperature_C, n)
    tool = 0.0 if tscale is None else float(np.max(np.abs(tscale - 1.0)) * np.linalg.norm(arm.tool_mm) * 1e3)
    return Corrections(board_um=board, links_um=links, tool_um=tool)


def warm_arm(arm: ArmModel, errors: np.ndarray, temperature_C: float) -> tuple[ArmModel, np.ndarray]:
    """The arm at one temperature as a 20 °C model can express it: the expanded l and d (nominal
    plus error, times the joint's factor) written as errors of the nominal table, and the tool
    expanded. (For the simulator; the calibration applies the factors in the kernel instead.)"""
    s = 1.0 + arm.cte_per_K * (temperature_C - REFERENCE_C)
    e = np.array(errors, dtype=np.float64).reshape(arm.n_joints, 5)
    for k in (0, 1):                                        # l, d
        e[:, k] = (arm.nominal[:, k] + e[:, k]) * s - arm.nominal[:, k]
    tool = np.asarray(arm.tool_mm) * (1.0 + arm.tool_cte_per_K * (temperature_C - REFERENCE_C))
    import dataclasses
    return dataclasses.replace(arm, tool_mm=tool), e


def simulate_warm(arm: ArmModel, errors, placements, *, board_C: float | None, board_cte_per_K: float | None,
                  arm_C: tuple[float, float] | None, n_holes: int, pitch_mm: float, poses_per_hole: int, noise,
                  seed: int, angle_unit: str = "rad"):
    """A session recorded at temperatures: the board at `board_C` (every placement), the arm drifting
    linearly from arm_C[0] to arm_C[1] over the session (holes visited in order; each hole's samples
    at the temperature of its time slot). The readings are those of the expanded arm; the session
    stores the nominal (20 °C) board, the temperatures and the coefficient; the truth is the error
    table at 20 °C. Each hole is simulated with its own arm, so a drift costs one simulation per hole."""
    import dataclasses

    from ccmma_cli.simulate import simulate_session
    bscale = 1.0 if board_C is None else 1.0 + board_cte_per_K * (board_C - REFERENCE_C)
    slots = [(p, k) for p in range(len(placements)) for k in range(n_holes)]
    constant = arm_C is None or arm_C[0] == arm_C[1]
    parts, temps = [], []
    for i, (p, k) in enumerate([(None, None)] if constant else slots):
        t = REFERENCE_C if arm_C is None else arm_C[0] + (arm_C[1] - arm_C[0]) * (i + 0.5) / len(slots)
        warm, e = warm_arm(arm, errors, t)
        places = placements if p is None else [placements[p]]
        s, truth = simulate_session(warm, e, places, n_holes=n_holes, pitch_mm=pitch_mm * bscale,
                                    poses_per_hole=poses_per_hole, noise=noise, seed=seed + i, angle_unit=angle_unit)
        keep = np.ones(s.n_samples, bool) if p is None else s.hole == k
        parts.append((s, keep, 0 if p is None else p))
        temps.append(np.full(int(keep.sum()), t))
    first = parts[0][0]
    readings = np.concatenate([s.readings[m] for s, m, _ in parts])
    hole = np.concatenate([s.hole[m] for s, m, _ in parts])
    placement = np.concatenate([s.placement[m] + p for s, m, p in parts])
    time_s = np.arange(readings.shape[0], dtype=np.float64) * 2.0
    board = first.board_positions_mm / bscale
    session = dataclasses.replace(
        first, readings=readings, hole=hole, placement=placement, time_s=time_s, pitch_mm=float(pitch_mm),
        board_positions_mm=board,
        board_cte_per_K=None if board_C is None else float(board_cte_per_K),
        board_temperature_C=None if board_C is None else np.full(len(placements), float(board_C)),
        arm_temperature_C=None if arm_C is None else np.concatenate(temps))
    attrs = dict(truth.attrs or {})
    attrs.update({"board_C": -1.0 if board_C is None else float(board_C),
                  "arm_C_start": -1.0 if arm_C is None else float(arm_C[0]),
                  "arm_C_end": -1.0 if arm_C is None else float(arm_C[1])})
    return session, dataclasses.replace(truth, errors=np.array(errors, dtype=np.float64).reshape(arm.n_joints, 5),
                                        attrs=attrs)
