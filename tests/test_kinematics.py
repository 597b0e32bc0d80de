"""Forward kinematics (MODEL.md §1): Eq. 1 closed form, kernels against the plain numpy reference."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ccmma_cli import kinematics, reference
from ccmma_cli.arm import PAPER_TABLE2, ArmModel, load_arm
from ccmma_cli.errors import CcmmaError

ROOT = Path(__file__).resolve().parent.parent
ANGLE = st.floats(-np.pi, np.pi, allow_nan=False, allow_infinity=False)
LENGTH = st.floats(-800.0, 800.0, allow_nan=False, allow_infinity=False)

# The contract: kernel and reference agree to 1e-12 mm for positions of the order of a metre; the
# paper's arm (positions up to 1.35 m) is held to exactly that (observed: <= 7e-13 mm). Both are exact
# to a few ulps of the largest coordinate met along the chain, not of the result, and 1e-12 mm is only
# ~9 ulps of a metre: hypothesis found 4-joint chains with a metre of prismatic travel where they differ
# by 1.05e-12 mm. Against an extended-precision (long double) evaluation over 1000 random chains the
# kernel's error was <= 1.3 eps * chain_scale and the reference's own <= 2.7 eps * chain_scale, so for
# random chains (up to 7 joints of 800 mm, readings of a metre) the tolerance scales with that magnitude:
# 4e-12 mm per metre of `chain_scale` (~18 eps * chain_scale), never less than 4e-12 mm.
TOL_PER_M = 4e-12


@pytest.fixture(scope="module")
def paper_arm():
    return load_arm("ccmma-4dof")


def _random_readings(arm: ArmModel, rng: np.random.Generator, n: int) -> np.ndarray:
    return rng.uniform(arm.ranges[:, 0], arm.ranges[:, 1], size=(n, arm.n_joints))


def _random_errors(rng: np.random.Generator, shape) -> np.ndarray:
    """Error tables (..., J, 5), realistic sizes: 0.1 mm, 0.05 mm, 1 mrad, 1 mrad, 2 mrad."""
    return rng.normal(size=tuple(shape) + (5,)) * np.array([0.1, 0.05, 1e-3, 1e-3, 2e-3])


def chain_scale(arm: ArmModel, readings: np.ndarray, errors: np.ndarray) -> float:
    """An upper bound (mm) of every coordinate met along the chain."""
    e = np.abs(np.asarray(errors).reshape(-1, arm.n_joints, 5)).max(axis=0)
    links = np.sum(np.abs(arm.nominal[:, :2]) + e[:, :2])
    slides = float(np.sum(np.abs(readings[:, ~arm.revolute]).max(axis=0))) if (~arm.revolute).any() else 0.0
    return float(links + slides + np.sum(np.abs(arm.tool_mm)))


def tolerance(arm, readings, errors) -> float:
    return TOL_PER_M * max(1.0, chain_scale(arm, readings, errors) / 1000.0)


# ------------------------------------------------------------------------------ Eq. 1


@settings(max_examples=200, deadline=None)
@given(l=LENGTH, d=LENGTH, alpha=ANGLE, beta=ANGLE, theta=ANGLE)
def test_eq1_closed_form_is_the_product_of_five_transforms(l, d, alpha, beta, theta):
    closed = reference.mdh_closed_form(l, d, alpha, beta, theta)
    product = reference.mdh_elementary(l, d, alpha, beta, theta)
    np.testing.assert_allclose(closed, product, rtol=0, atol=1e-12)
    # and it is a rigid transform
    R = closed[:3, :3]
    np.testing.assert_allclose(R @ R.T, np.eye(3), rtol=0, atol=1e-14)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-14)
    np.testing.assert_array_equal(closed[3], [0.0, 0.0, 0.0, 1.0])


def test_eq1_elementary_order():
    """Rz(theta) first: a 90° theta turns the link l onto +y; alpha and beta then leave the origin alone."""
    T = reference.mdh_elementary(100.0, 5.0, 0.3, -0.2, np.pi / 2)
    np.testing.assert_allclose(T[:3, 3], [0.0, 100.0, 5.0], atol=1e-12)


# ------------------------------------------------------------------------------ the paper's arm


@pytest.mark.parametrize("which", ["zero", "table2", "random"])
def test_paper_arm_kernel_matches_reference(paper_arm, which):
    rng = np.random.default_rng(11)
    q = _random_readings(paper_arm, rng, 500)
    errors = {"zero": np.zeros((4, 5)), "table2": PAPER_TABLE2,
              "random": _random_errors(rng, (4,))}[which]
    got = kinematics.positions(paper_arm, q, errors)
    ref = reference.positions(q, paper_arm.revolute, paper_arm.nominal, errors, paper_arm.tool_mm)
    assert np.abs(ref).max() > 500.0   # positions of the order of a metre
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12)


def test_paper_arm_nominal_by_hand(paper_arm):
    """All joints at zero: the chain is stretched along x at z = z1 + 40 + 40 - 40."""
    q = np.array([[12.5, 0.0, 0.0, 0.0], [0.0, np.pi / 2, 0.0, 0.0]])
    p = kinematics.positions(paper_arm, q)
    np.testing.assert_allclose(p[0], [1350.0, 0.0, 52.5], atol=1e-12)
    np.testing.assert_allclose(p[1], [100.0, 1250.0, 40.0], atol=1e-12)


def test_errors_none_is_the_nominal_arm(paper_arm):
    q = _random_readings(paper_arm, np.random.default_rng(2), 20)
    np.testing.assert_array_equal(kinematics.positions(paper_arm, q),
                                  kinematics.positions(paper_arm, q, np.zeros((4, 5))))
    np.testing.assert_array_equal(kinematics.positions(paper_arm, q),
                                  kinematics.positions(paper_arm, q, np.zeros(20)))


def test_population_equals_per_individual_calls(paper_arm):
    rng = np.random.default_rng(5)
    q = _random_readings(paper_arm, rng, 300)
    pop = _random_errors(rng, (7, 4))
    together = kinematics.positions_population(paper_arm, q, pop)
    assert together.shape == (7, 300, 3)
    flat = kinematics.positions_population(paper_arm, q, pop.reshape(7, 20))
    np.testing.assert_array_equal(together, flat)
    for i in range(7):
        np.testing.assert_array_equal(together[i], kinematics.positions(paper_arm, q, pop[i]))
        np.testing.assert_array_equal(together[i], kinematics.positions(paper_arm, q, pop[i].ravel()))


# ------------------------------------------------------------------------------ random chains


@st.composite
def chains(draw):
    J = draw(st.integers(1, 7))
    revolute = draw(st.lists(st.booleans(), min_size=J, max_size=J))
    nominal = [[draw(LENGTH), draw(LENGTH), draw(ANGLE), draw(ANGLE), draw(ANGLE)] for _ in range(J)]
    tool = draw(st.lists(st.floats(-100.0, 100.0, allow_nan=False), min_size=3, max_size=3))
    ranges = [[-2 * np.pi, 2 * np.pi] if r else [-1000.0, 1000.0] for r in revolute]
    arm = ArmModel(name="random-chain", joint_types=tuple("revolute" if r else "prismatic" for r in revolute),
                   joint_names=tuple(f"q{j + 1}" for j in range(J)), nominal=np.array(nominal),
                   ranges=np.array(ranges), tool_mm=np.array(tool))
    seed = draw(st.integers(0, 2**32 - 1))
    n = draw(st.integers(1, 30))
    P = draw(st.integers(1, 5))
    rng = np.random.default_rng(seed)
    q = _random_readings(arm, rng, n)
    # wide errors too: up to a few mm and 0.2 rad
    errors = rng.normal(size=(P, J, 5)) * np.array([2.0, 2.0, 0.1, 0.1, 0.1]) * rng.uniform(0, 1)
    return arm, q, errors


@settings(max_examples=150, deadline=None)
@given(chains())
def test_random_chain_kernel_matches_reference(case):
    arm, q, errors = case
    got = kinematics.positions_population(arm, q, errors)
    tol = tolerance(arm, q, errors)
    for i in range(errors.shape[0]):
        ref = reference.positions(q, arm.revolute, arm.nominal, errors[i], arm.tool_mm)
        np.testing.assert_allclose(got[i], ref, rtol=0, atol=tol)
        np.testing.assert_array_equal(got[i], kinematics.positions(arm, q, errors[i]))


def test_prismatic_reading_moves_along_its_axis():
    """A single prismatic joint with d = 3: the tip moves along z by the reading."""
    arm = ArmModel(name="slide", joint_types=("prismatic",), joint_names=("z",),
                   nominal=np.array([[10.0, 3.0, 0.0, 0.0, 0.0]]), ranges=np.array([[-5.0, 5.0]]),
                   tool_mm=np.array([1.0, 2.0, 0.0]))
    p = kinematics.positions(arm, np.array([[0.0], [4.0], [-2.5]]))
    np.testing.assert_allclose(p, [[11.0, 2.0, 3.0], [11.0, 2.0, 7.0], [11.0, 2.0, 0.5]], atol=1e-15)


# ------------------------------------------------------------------------------ input validation


def test_wrong_readings_shape_is_refused(paper_arm):
    for bad in (np.zeros((10, 3)), np.zeros((10, 5)), np.zeros(4), np.zeros((2, 4, 1))):
        with pytest.raises(CcmmaError) as info:
            kinematics.positions(paper_arm, bad)
        assert info.value.field == "readings"


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_errors_are_refused(paper_arm, bad):
    q = np.zeros((3, 4))
    e = PAPER_TABLE2.copy()
    e[2, 3] = bad
    with pytest.raises(CcmmaError) as info:
        kinematics.positions(paper_arm, q, e)
    assert info.value.field == "errors"
    pop = np.zeros((3, 20))
    pop[1, 7] = bad
    with pytest.raises(CcmmaError):
        kinematics.positions_population(paper_arm, q, pop)


def test_wrong_error_shapes_are_refused(paper_arm):
    q = np.zeros((3, 4))
    for bad in (np.zeros(19), np.zeros((5, 4)), np.zeros((2, 3, 5)), np.zeros((2, 2, 4, 5))):
        with pytest.raises(CcmmaError):
            kinematics.positions_population(paper_arm, q, bad)
    with pytest.raises(CcmmaError):   # positions() takes one table
        kinematics.positions(paper_arm, q, np.zeros((2, 20)))


# ------------------------------------------------------------------------------ the Python bodies

_NOJIT_SCRIPT = textwrap.dedent("""
    import sys
    import numpy as np
    import numba
    assert numba.config.DISABLE_JIT, "NUMBA_DISABLE_JIT not in effect"
    from ccmma_cli import _kernels, kinematics, reference
    from ccmma_cli.arm import PAPER_TABLE2, load_arm
    from ccmma_cli.objective import Objective
    assert not hasattr(_kernels.positions_population, "py_func"), "kernels are still jitted"
    arm = load_arm("ccmma-4dof")
    rng = np.random.default_rng(3)
    n_holes, per_hole = 4, 5
    q = rng.uniform(arm.ranges[:, 0], arm.ranges[:, 1], size=(n_holes * per_hole, 4))
    hole = np.repeat(np.arange(n_holes), per_hole)
    placement = np.zeros_like(hole)
    board = np.zeros((n_holes, 3))
    board[:, 0] = 100.0 * np.arange(n_holes)
    pop = np.stack([np.zeros(20), PAPER_TABLE2.ravel(), rng.normal(size=20) * 1e-3])
    bad = 0
    for e in pop:
        got = kinematics.positions(arm, q, e)
        ref = reference.positions(q, arm.revolute, arm.nominal, e.reshape(4, 5), arm.tool_mm)
        if not np.allclose(got, ref, rtol=0, atol=1e-12):
            print("positions differ", np.abs(got - ref).max()); bad += 1
    F = Objective(arm, q, hole, placement, board).evaluate(pop)
    for i, e in enumerate(pop):
        ref = reference.positions(q, arm.revolute, arm.nominal, e.reshape(4, 5), arm.tool_mm)
        Fr = reference.objective(ref, hole, placement, board)
        if not abs(F[i] - Fr) <= 1e-10 * abs(Fr):
            print("objective differs", F[i], Fr); bad += 1
    sys.exit(1 if bad else 0)
""")


def test_kernels_python_bodies_without_jit():
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    proc = subprocess.run([sys.executable, "-c", _NOJIT_SCRIPT], cwd=ROOT, env=env, capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
