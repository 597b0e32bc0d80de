"""Equivalent error tables (aliases.py): the identities are exact, and fold returns the in-box table."""

from __future__ import annotations

import numpy as np
import pytest

from ccmma_cli import aliases, reference
from ccmma_cli.arm import ArmModel, load_arm

PI = np.pi


def arm_with(tool_mm, types=("prismatic", "revolute", "revolute", "revolute")) -> ArmModel:
    base = load_arm("ccmma-4dof")
    J = len(types)
    nominal = np.zeros((J, 5))
    nominal[:, 0] = [100.0, 600.0, 500.0, 150.0, 80.0, 60.0, 40.0][:J]
    nominal[:, 1] = [0.0, 40.0, 40.0, -40.0, 30.0, 20.0, 10.0][:J]
    nominal[1:, 2] = [0.0, PI / 2, 0.0, -PI / 2, PI / 2, 0.0][: J - 1]
    return ArmModel(name="test", joint_types=tuple(types), joint_names=tuple(f"q{j + 1}" for j in range(J)),
                    nominal=nominal, ranges=np.tile([-2.5, 2.5], (J, 1)), tool_mm=np.asarray(tool_mm, float),
                    source=base.source)


def tip(arm: ArmModel, errors: np.ndarray, readings: np.ndarray) -> np.ndarray:
    return reference.positions(readings, arm.revolute, arm.nominal, errors.reshape(arm.n_joints, 5), arm.tool_mm)


def scramble(arm: ArmModel, x: np.ndarray, rng: np.random.Generator, on_axis: bool) -> np.ndarray:
    """Apply random flips and turns (and 2 pi shifts) to a table: an equivalent, aliased table."""
    J = arm.n_joints
    e = x.reshape(J, 5)
    rows, carry = [], False
    for j in range(J):
        flip, turn = bool(rng.integers(2)), bool(rng.integers(2))
        if j == J - 1 and not on_axis:
            flip = turn = flip and turn
        row, carry = aliases._apply(arm.nominal[j], e[j], carry, flip, turn)
        row[2:] += 2 * PI * rng.integers(-1, 2, size=3)
        rows.append(row)
    return np.concatenate(rows)


@pytest.mark.parametrize("J,tool", [(4, (0, 0, 0)), (4, (15, 5, -35)), (6, (0, 0, 120)), (7, (20, -10, 150))])
def test_flip_and_turn_leave_every_tip_where_it_was(J, tool):
    types = ("prismatic",) + ("revolute",) * (J - 1)
    arm = arm_with(tool, types)
    rng = np.random.default_rng(J)
    q = rng.uniform(-2, 2, size=(40, J))
    q[:, 0] *= 100
    x = rng.normal(size=5 * J) * np.tile([0.2, 0.1, 0.002, 0.002, 0.003], J)
    for _ in range(10):
        y = scramble(arm, x, rng, on_axis=tool[0] == tool[1] == 0)
        np.testing.assert_allclose(tip(arm, y, q), tip(arm, x, q), rtol=0, atol=1e-9)


@pytest.mark.parametrize("J,tool", [(4, (0, 0, 0)), (4, (15, 5, -35)), (6, (0, 0, 120)), (7, (20, -10, 150))])
def test_equivalent_finds_the_in_box_table_back(J, tool):
    types = ("prismatic",) + ("revolute",) * (J - 1)
    arm = arm_with(tool, types)
    rng = np.random.default_rng(100 + J)
    half = np.tile([1.0, 1.0, 0.01, 0.01, 0.01], J)
    for _ in range(10):
        x = rng.uniform(-0.5, 0.5, size=5 * J) * half
        y = scramble(arm, x, rng, on_axis=tool[0] == tool[1] == 0)
        got = aliases.equivalent(arm, y, half)
        np.testing.assert_allclose(got.x, x, rtol=0, atol=1e-9)


def test_an_in_box_table_is_left_bit_for_bit():
    arm = arm_with((0, 0, 0))
    x = np.random.default_rng(1).uniform(-0.5, 0.5, 20) * np.tile([1.0, 1.0, 0.01, 0.01, 0.01], 4)
    got = aliases.equivalent(arm, x, np.tile([1.0, 1.0, 0.01, 0.01, 0.01], 4))
    assert not got.changed and got.moves == () and np.array_equal(got.x, x)


def test_fold_keeps_the_table_when_the_objective_disagrees():
    arm = arm_with((0, 0, 0))
    half = np.tile([1.0, 1.0, 0.01, 0.01, 0.01], 4)
    y = np.zeros(20)
    y[15], y[19] = -300.0, PI          # l4 -> -l4 with theta4 + pi: in-box equivalent is 0
    assert aliases.fold(arm, y, half, lambda e: 1.0).changed
    kept = aliases.fold(arm, y, half, lambda e: float(np.sum(e ** 2)))   # "objective" that sees the difference
    assert not kept.changed and np.array_equal(kept.x, y)


def test_wrap():
    np.testing.assert_allclose(aliases.wrap([PI, -PI, 3 * PI, 0.1 - 2 * PI]), [PI, PI, PI, 0.1])
