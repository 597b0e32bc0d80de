"""The blocked Jacobian kernels and the inverse-kinematics kernel against their numpy twins in
`reference.py`; the small-matrix rank analysis and polish problem against the full Jacobian;
the same bits on one and two threads."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg

from ccmma_cli import _kernels, identify, polish, reference, simulate
from ccmma_cli.arm import PAPER_TABLE2, load_arm
from ccmma_cli.objective import Objective
from ccmma_cli.simulate import Placement, simulate_session

ROOT = Path(__file__).resolve().parent.parent
TWO = [Placement(500.0, -400.0, 0.0, 90.0), Placement(550.0, -400.0, -100.0, 90.0, 20.0)]


@pytest.fixture(scope="module")
def compact():
    """The compact arm (tool offset), two placements, 8 poses per hole: 160 samples."""
    arm = load_arm("compact-4dof")
    truth = simulate.error_table("random", arm, np.random.default_rng(4))
    session, _ = simulate_session(arm, truth, TWO, poses_per_hole=8, seed=5)
    return arm, session, truth


def _gram(R):
    return R.T @ R


@pytest.mark.parametrize("nuisance,resid", [(True, True), (False, True), (True, False)])
def test_jacobian_summary_matches_reference(compact, nuisance, resid):
    arm, s, truth = compact
    obj = Objective.from_session(arm, s)
    cols = np.array([0, 2, 5, 8, 12, 14, 19])
    h = identify.steps(obj)[cols]
    e = truth.ravel() * 0.5
    S = obj.jacobian_summary(e, cols, h, nuisance=nuisance, resid=resid)
    grams, J_l, r_l, cents, move = reference.jacobian_summary(
        s.readings, s.hole, s.placement, s.board_positions_mm, arm.revolute, arm.nominal, arm.tool_mm,
        e, cols, h, nuisance=nuisance, resid=resid)
    places = np.unique(obj.design.group_placement)
    assert S.R.shape[0] == places.size
    for qi, q in enumerate(places):
        got, want = _gram(S.R[qi]), grams[int(q)]
        # relative to the columns' norms, plus the central differences' rounding (columns that
        # a rigid motion explains are pure rounding, different in each implementation)
        bound = 1e-7 * np.sqrt(np.outer(np.diag(want), np.diag(want))) + 1e-9 * np.max(np.diag(want))
        assert np.all(np.abs(got - want) <= bound)
    np.testing.assert_allclose(S.J_l, J_l, rtol=1e-7, atol=1e-9 * np.abs(J_l).max())
    np.testing.assert_allclose(S.r_l, r_l, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(S.centroids, cents, rtol=1e-12)
    np.testing.assert_allclose(S.move_sq, move, rtol=1e-7)


def test_qr_merge_and_reduce_match_numpy():
    rng = np.random.default_rng(0)
    A = rng.normal(size=(90, 6))
    A[:, 4] = A[:, 1] - 2 * A[:, 2]             # an exactly dependent column
    A[:, 5] = 0.0                                # and a zero one
    piece_R = np.zeros((3, 6, 6))
    for p, rows in enumerate(np.split(A, [40, 75])):
        Wt = np.ascontiguousarray(rows.T)
        _kernels.qr_merge(piece_R[p], Wt, rows.shape[0])
        np.testing.assert_allclose(_gram(piece_R[p]), rows.T @ rows, atol=1e-11)
    out = np.empty((1, 6, 6))
    # three pieces of one group, no leading columns to drop
    _kernels.qr_reduce_groups(piece_R, np.zeros(3, dtype=np.int64), np.zeros(1, dtype=np.int64), 0, out)
    want = np.linalg.qr(A, mode="r")
    np.testing.assert_allclose(np.abs(out[0]), np.abs(want), atol=1e-11)
    assert np.allclose(np.tril(out[0], -1), 0.0)
    assert abs(out[0][4, 4]) < 1e-12 * abs(out[0][0, 0])
    # two groups of one owner, each with a leading ones column: the trailing blocks are the R
    # factors of the group-centred rows, stacked
    B = np.column_stack([np.ones(90), A[:, :4]])
    piece_R = np.zeros((3, 5, 5))
    for p, rows in enumerate(np.split(B, [40, 75])):
        _kernels.qr_merge(piece_R[p], np.ascontiguousarray(rows.T), rows.shape[0])
    out = np.empty((1, 4, 4))
    _kernels.qr_reduce_groups(piece_R, np.array([0, 0, 1]), np.zeros(2, dtype=np.int64), 1, out)
    Ac = np.vstack([A[:75, :4] - A[:75, :4].mean(axis=0), A[75:, :4] - A[75:, :4].mean(axis=0)])
    np.testing.assert_allclose(_gram(out[0]), Ac.T @ Ac, atol=1e-10)


def test_rank_analysis_on_small_matrices_equals_the_full_jacobian(compact):
    """The surrogate (stacked R factors + length rows) has the pivoted QR, column norms and
    singular values of the scaled, rigid-projected (N x 5J) Jacobian formed in full."""
    arm, s, truth = compact
    obj = Objective.from_session(arm, s)
    for e in (np.zeros(obj.n_params), truth.ravel()):
        scale = identify.parameter_scales(obj)
        J_full_raw = identify.jacobian(obj, e) / scale
        J_full = identify.project_rigid(J_full_raw, identify.rotation_nuisance(obj, e))
        J_raw, J, _ = identify.rigid_projected(identify.summary_at(obj, e), scale)
        ref = np.linalg.norm(J_full, axis=0).max()
        np.testing.assert_allclose(np.linalg.norm(J_raw, axis=0), np.linalg.norm(J_full_raw, axis=0),
                                   rtol=1e-9, atol=1e-9 * ref)
        np.testing.assert_allclose(_gram(J), _gram(J_full), rtol=1e-8, atol=1e-8 * ref ** 2)
        _, R1, p1 = scipy.linalg.qr(J_full, mode="economic", pivoting=True)
        _, R2, p2 = scipy.linalg.qr(J, mode="economic", pivoting=True)
        d1, d2 = np.abs(np.diag(R1)) / ref, np.abs(np.diag(R2)) / ref
        strong = d1 > 1e-6
        np.testing.assert_array_equal(p1[strong], p2[strong])
        np.testing.assert_allclose(d2[strong], d1[strong], rtol=1e-7)
        assert np.all(d2[~strong] < 1e-6)


def test_compressed_polish_problem_has_the_normal_equations_of_the_full_one(compact):
    arm, s, truth = compact
    obj = Objective.from_session(arm, s)
    free = identify.analyse(obj, truth.ravel(), 0.01).free_index
    x = truth.ravel() * 0.9
    RS = polish.compressed_problem(obj, x, free)
    J = identify.jacobian(obj, x, free)
    r = obj.residuals(x[None, :])[0]
    R, z = RS[:-1, :-1], RS[:-1, -1]
    np.testing.assert_allclose(R.T @ R, J.T @ J, rtol=1e-9, atol=1e-9 * np.abs(J.T @ J).max())
    np.testing.assert_allclose(R.T @ z, J.T @ r, rtol=1e-7, atol=1e-9 * np.abs(J.T @ r).max())
    np.testing.assert_allclose(np.sum(RS[:, -1] ** 2), r @ r, rtol=1e-11)


def test_ik_kernel_matches_reference():
    arm = load_arm("ccmma-4dof")
    rng = np.random.default_rng(2)
    q_true = rng.uniform(arm.ranges[:, 0] * 0.8, arm.ranges[:, 1] * 0.8, size=(12, 4))
    targets = reference.positions(q_true, arm.revolute, arm.nominal, PAPER_TABLE2, arm.tool_mm)
    targets[-1] = [1e4, 0.0, 0.0]                                  # unreachable
    lo, hi = arm.ranges[:, 0], arm.ranges[:, 1]
    q0 = rng.uniform(lo, hi, size=(12, 3, 4))
    got, ok = simulate._first_solutions(arm, PAPER_TABLE2, targets, q0, lo, hi, 1e-9, 100)
    wrap = arm.revolute & (hi - lo < 2 * np.pi)
    want, ok_ref = reference.ik_first_solution(targets, q0, arm.revolute, arm.nominal, PAPER_TABLE2, arm.tool_mm,
                                               simulate._column_scale(arm), np.where(arm.revolute, 1e-7, 1e-5),
                                               lo, hi, wrap, 0.5 * arm.reach_mm, 1e-9, 100)
    np.testing.assert_array_equal(ok, ok_ref)
    assert ok[:-1].sum() >= 9 and not ok[-1] and np.all(np.isnan(got[-1]))
    hit = reference.positions(got[ok], arm.revolute, arm.nominal, PAPER_TABLE2, arm.tool_mm)
    assert np.max(np.linalg.norm(hit - targets[ok], axis=1)) < 1e-9
    # same start, same iteration: the same pose (the redundant arm's null space lets rounding
    # drift along the family of poses, by far less than the encoder noise)
    assert np.max(np.abs(got[ok] - want[ok])) < 1e-6


_THREADS_SCRIPT = textwrap.dedent("""
    import hashlib, sys
    import numpy as np
    from ccmma_cli import identify, polish, simulate
    from ccmma_cli.arm import load_arm
    arm = load_arm("compact-4dof")
    truth = simulate.error_table("random", arm, np.random.default_rng(4))
    pls = [simulate.Placement(500.0, -400.0, 0.0, 90.0), simulate.Placement(550.0, -400.0, -100.0, 90.0, 20.0)]
    s, _ = simulate.simulate_session(arm, truth, pls, poses_per_hole=int(sys.argv[1]), seed=9)
    from ccmma_cli.objective import Objective
    obj = Objective.from_session(arm, s)
    S = identify.summary_at(obj, truth.ravel())
    ana = identify.analyse(obj, truth.ravel(), 0.01)
    RS = polish.compressed_problem(obj, truth.ravel(), ana.free_index)
    h = hashlib.sha256()
    for a in (s.readings, S.R, S.J_l, S.move_sq, S.centroids, RS, obj.evaluate(truth.ravel()[None])):
        h.update(np.ascontiguousarray(a).tobytes())
    print(h.hexdigest())
""")


def test_same_bits_on_one_and_two_threads():
    """Pieces of 4096 samples: 1,000 poses per hole puts several pieces in a group."""
    out = []
    for threads in ("1", "2"):
        env = dict(os.environ, NUMBA_NUM_THREADS=threads)
        proc = subprocess.run([sys.executable, "-c", _THREADS_SCRIPT, "5000"], cwd=ROOT, env=env,
                              capture_output=True, text=True, timeout=600)
        assert proc.returncode == 0, proc.stderr
        out.append(proc.stdout.strip())
    assert out[0] == out[1] and len(out[0]) == 64


def test_python_bodies_without_jit():
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    proc = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "tests/test_scale.py",
                           "-k", "match_reference or matches_reference or match_numpy"], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "6 passed" in proc.stdout, proc.stdout[-2000:]


def test_stats_kernels_match_reference(compact):
    arm, s, truth = compact
    obj = Objective.from_session(arm, s)
    st = obj.stats(truth)
    pos = reference.positions(s.readings, arm.revolute, arm.nominal, truth, arm.tool_mm)
    cents, err = reference.position_errors(pos, s.hole, s.placement)
    np.testing.assert_allclose(st.positions_mm, pos, rtol=0, atol=1e-9)
    np.testing.assert_allclose(st.centroids_mm, cents, rtol=0, atol=1e-9)
    np.testing.assert_allclose(st.position_errors_mm, err, rtol=1e-9, atol=1e-12)


def _gauss_newton_step_in_sigmas(obj, x, free):
    R = polish.compressed_problem(obj, x, free)
    k = free.size
    step = np.linalg.solve(R[:k, :k], -R[:k, k])
    sigma = identify.uncertainty(obj, x, free)[0]
    return np.max(np.abs(step) / sigma)


@pytest.mark.parametrize("final_steps", [polish.FINAL_STEPS, 0])
def test_the_polish_ends_at_the_minimum_not_where_ftol_fired(final_steps, monkeypatch):
    """MINPACK's ftol = 1e-12 may stop up to ~1e-5 sigma short of the minimum (from the nominal arm
    on this session 2e-10 sigma); the Gauss-Newton steps after it leave a step at the rounding
    level, 2e-11 sigma (docs/DESIGN.md, "Scale")."""
    from ccmma_cli.session import read_session
    from ccmma_cli.settings import PolishSettings
    s = read_session(ROOT / "sample_sessions" / "paper-two-placements.h5")
    arm = load_arm(s.arm_name)
    obj = Objective.from_session(arm, s)
    free = identify.analyse(obj, np.zeros(obj.n_params), 0.01).free_index
    monkeypatch.setattr(polish, "FINAL_STEPS", final_steps)
    res = polish.polish(obj, np.zeros(obj.n_params), free, PolishSettings())
    left = _gauss_newton_step_in_sigmas(obj, res.x, free)
    if final_steps:
        assert left < 1e-10
    else:
        assert left > 1e-10     # what the steps are for: MINPACK alone stops further out here


def _complex_step_gradient(arm, s, x, free):
    return reference.objective_gradient(s.readings, s.hole, s.placement, s.board_positions_mm, arm.revolute,
                                        arm.nominal, arm.tool_mm, x, free)


def test_the_analytic_gradient_is_the_complex_step_one(compact):
    """J^T r from the accumulated factor (R^T z) against dF/dE by the complex step on the plain
    numpy twin: exact to rounding, unlike the central differences above."""
    arm, s, truth = compact
    obj = Objective.from_session(arm, s)
    free = identify.analyse(obj, np.zeros(obj.n_params), 0.01).free_index
    for x in (np.zeros(obj.n_params), 0.5 * truth.ravel()):
        R = polish.compressed_problem(obj, x, free)
        k = free.size
        analytic = 2.0 * R[:k, :k].T @ R[:k, k]          # dF/dE = 2 J^T r = 2 R^T z
        np.testing.assert_allclose(analytic, _complex_step_gradient(arm, s, x, free), rtol=1e-9,
                                   atol=1e-10 * np.abs(analytic).max())


@pytest.mark.parametrize("final_steps", [polish.FINAL_STEPS, 0])
def test_the_polish_ends_where_an_independent_gradient_is_zero(final_steps, monkeypatch):
    """The test above, judged by a check that shares nothing with the kernels: the Newton step
    from the complex-step gradient of F on the numpy twin. With the Gauss-Newton steps it is at
    the rounding level (1.4e-11 sigma on this session); MINPACK alone stops further out here
    (2.2e-10 sigma); a point 1e-6 sigma away reads as 1e-6 sigma."""
    from ccmma_cli.session import read_session
    from ccmma_cli.settings import PolishSettings
    s = read_session(ROOT / "sample_sessions" / "paper-two-placements.h5")
    arm = load_arm(s.arm_name)
    obj = Objective.from_session(arm, s)
    free = identify.analyse(obj, np.zeros(obj.n_params), 0.01).free_index
    monkeypatch.setattr(polish, "FINAL_STEPS", final_steps)
    x = polish.polish(obj, np.zeros(obj.n_params), free, PolishSettings()).x
    sigma = identify.uncertainty(obj, x, free)[0]
    R = polish.compressed_problem(obj, x, free)
    k = free.size
    hessian = 2.0 * R[:k, :k].T @ R[:k, :k]

    def newton_step_in_sigmas(at):
        return np.linalg.solve(hessian, -_complex_step_gradient(arm, s, at, free)) / sigma

    left = np.max(np.abs(newton_step_in_sigmas(x)))
    if final_steps:
        assert left < 1e-10
        off = x.copy()
        off[free[0]] += 1e-6 * sigma[0]
        assert newton_step_in_sigmas(off)[0] == pytest.approx(-1e-6, rel=0.01)
    else:
        assert left > 1e-10     # what the steps are for, seen by the independent check too
