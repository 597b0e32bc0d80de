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
