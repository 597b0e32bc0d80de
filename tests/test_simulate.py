"""Simulated sessions: placements, board geometry, error tables, inverse kinematics, noise."""

from __future__ import annotations

import math
from datetime import datetime

import numpy as np
import pytest

from ccmma_cli import kinematics
from ccmma_cli.arm import PAPER_TABLE2, arm_from_dict, load_arm
from ccmma_cli.errors import SimulationError
from ccmma_cli.simulate import (
    NoiseModel,
    Placement,
    board_positions,
    board_to_base,
    error_table,
    simulate_session,
    solve_ik,
)

PAPER_PLACEMENT = Placement(700.0, -450.0, 0.0, 90.0)
QUIET = NoiseModel(revolute_rad=0.0, prismatic_mm=0.0, seating_mm=0.0)


@pytest.fixture(scope="module")
def paper_arm():
    return load_arm("ccmma-4dof")


@pytest.fixture(scope="module")
def compact_arm():
    return load_arm("compact-4dof")


@pytest.fixture(scope="module")
def noisy_paper(paper_arm):
    """500 samples of the paper's arm with the paper's Table 2 errors and default noise."""
    return simulate_session(paper_arm, PAPER_TABLE2, [PAPER_PLACEMENT], seed=3)


def _holes_base(session, placements):
    return np.stack([board_to_base(p, session.board_positions_mm) for p in placements])


def _scatter_rms(session, p):
    """RMS distance of every sample to the centroid of its hole (per placement)."""
    d2 = []
    for g in np.unique(session.placement):
        for k in range(session.n_holes):
            m = (session.placement == g) & (session.hole == k)
            d2.append(np.sum((p[m] - p[m].mean(axis=0)) ** 2, axis=1))
    return float(np.sqrt(np.mean(np.concatenate(d2))))


def _in_ranges(arm, q):
    return np.all((q >= arm.ranges[:, 0]) & (q <= arm.ranges[:, 1]))


# --- options --------------------------------------------------------------------------------


def test_placement_parse_good():
    assert Placement.parse("700,-450,0,90") == Placement(700.0, -450.0, 0.0, 90.0, 0.0)
    p = Placement.parse(" 1.5, -2 ,3e2, 45, 20 ")
    assert (p.x_mm, p.y_mm, p.z_mm, p.yaw_deg, p.rise_deg) == (1.5, -2.0, 300.0, 45.0, 20.0)
    assert Placement.parse(str(p)) == p


@pytest.mark.parametrize("text", ["1,2,3", "1,2,3,4,5,6", "a,b,c,d", "1,2,,4", "1,2,3,nan", "1,2,3,4,95", ""])
def test_placement_parse_bad(text):
    with pytest.raises(SimulationError) as info:
        Placement.parse(text)
    assert info.value.field == "--placement"
    assert "X,Y,Z,YAW_DEG" in str(info.value) or "rise" in str(info.value)


def test_noise_model_rejects_bad_values():
    with pytest.raises(SimulationError):
        NoiseModel(seating_mm=-1.0)
    with pytest.raises(SimulationError):
        NoiseModel(outlier_fraction=1.5)
    with pytest.raises(SimulationError):
        NoiseModel(outlier_mm=(4.0, 1.0))


# --- board geometry -------------------------------------------------------------------------


def test_board_to_base_horizontal():
    b = board_to_base(PAPER_PLACEMENT, board_positions(10, 100.0))
    np.testing.assert_allclose(b[0], [700.0, -450.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(b[9], [700.0, 450.0, 0.0], atol=1e-12)


def test_board_to_base_rising():
    pitch, rise, yaw = 100.0, 20.0, 30.0
    p = Placement(400.0, -300.0, -150.0, yaw, rise)
    board = board_positions(10, pitch)
    b = board_to_base(p, board)
    k = np.arange(10)
    np.testing.assert_allclose(np.linalg.norm(b - b[0], axis=1), k * pitch, atol=1e-9)
    np.testing.assert_allclose(b[:, 2] - b[0, 2], k * pitch * math.sin(math.radians(rise)), atol=1e-9)
    r, y = math.radians(rise), math.radians(yaw)
    direction = np.array([math.cos(r) * math.cos(y), math.cos(r) * math.sin(y), math.sin(r)])
    np.testing.assert_allclose(b, np.array([400.0, -300.0, -150.0]) + np.outer(k * pitch, direction),
                               atol=1e-9)
    # A point off the board's x axis keeps its distance to the origin (a rigid motion).
    off = board_to_base(p, np.array([[0.0, 50.0, 20.0]]))[0]
    assert abs(np.linalg.norm(off - b[0]) - math.hypot(50.0, 20.0)) < 1e-9


# --- error tables ---------------------------------------------------------------------------


def test_error_table_kinds(paper_arm, tmp_path):
    assert np.array_equal(error_table("zero", paper_arm, None), np.zeros((4, 5)))
    np.testing.assert_array_equal(error_table("paper", paper_arm, None), PAPER_TABLE2)
    a = error_table("random", paper_arm, np.random.default_rng(5))
    b = error_table("random", paper_arm, np.random.default_rng(5), scale=2.0)
    np.testing.assert_allclose(b, 2.0 * a)
    assert a.shape == (4, 5) and np.all(a != 0)
    many = np.stack([error_table("random", paper_arm, np.random.default_rng(s)) for s in range(300)])
    std = many.std(axis=(0, 1))
    np.testing.assert_allclose(std, [0.1, 0.05, 0.001, 0.001, 0.002], rtol=0.15)
    f = tmp_path / "errs.yaml"
    f.write_text("errors:\n  - {l: 0.5}\n  - {d: 0.1}\n  - {}\n  - {theta: 0.002}\n")
    t = error_table(str(f), paper_arm, None)
    assert t[0, 0] == 0.5 and t[1, 1] == 0.1 and t[3, 4] == 0.002 and np.count_nonzero(t) == 3


def test_error_table_refusals(paper_arm, tmp_path):
    three = arm_from_dict({"format": "ccmma-arm", "format_version": 1, "name": "three", "joints": [
        {"type": "prismatic", "l": 100.0, "range": [-100.0, 100.0]},
        {"type": "revolute", "l": 300.0, "range_deg": [-150, 150]},
        {"type": "revolute", "l": 200.0, "range_deg": [-150, 150]}]})
    with pytest.raises(SimulationError, match="Table 2"):
        error_table("paper", three, None)
    with pytest.raises(SimulationError, match="zero"):
        error_table(str(tmp_path / "missing.yaml"), paper_arm, None)
    bad = tmp_path / "bad.yaml"
    bad.write_text("errors:\n  - {l: 0.5}\n")
    with pytest.raises(SimulationError, match="4 mappings"):
        error_table(str(bad), paper_arm, None)


# --- inverse kinematics ---------------------------------------------------------------------


def _generic_arm(joints):
    return arm_from_dict({"format": "ccmma-arm", "format_version": 1, "name": "generic", "joints": joints,
                          "tool_mm": [10.0, 0.0, 30.0]})


@pytest.mark.parametrize("joints", [
    # A spatial arm: base rotation, shoulder and elbow about horizontal axes, a slide, a wrist.
    [{"type": "revolute", "d": 200.0, "alpha": math.pi / 2, "range_deg": [-170, 170]},
     {"type": "revolute", "l": 400.0, "range_deg": [-120, 120]},
     {"type": "revolute", "l": 300.0, "beta": 0.01, "range_deg": [-150, 150]},
     {"type": "prismatic", "l": 50.0, "range": [-50.0, 50.0]},
     {"type": "revolute", "l": 80.0, "alpha": -math.pi / 2, "range_deg": [-150, 150]}],
    # Fewer joints than coordinates: a planar two-link arm (targets taken on its surface).
    [{"type": "revolute", "l": 400.0, "range_deg": [-150, 150]},
     {"type": "revolute", "l": 300.0, "range_deg": [-150, 150]}],
])
def test_solve_ik_generic_chains(joints):
    arm = _generic_arm(joints)
    rng = np.random.default_rng(11)
    errors = rng.normal(size=(arm.n_joints, 5)) * [0.1, 0.05, 0.001, 0.001, 0.002]
    q_ref = rng.uniform(arm.ranges[:, 0] * 0.9, arm.ranges[:, 1] * 0.9, size=(40, arm.n_joints))
    targets = kinematics.positions(arm, q_ref, errors)
    q, ok = solve_ik(arm, errors, targets, rng, n_starts=8)
    assert ok.mean() > 0.9
    assert _in_ranges(arm, q[ok])
    assert np.max(np.linalg.norm(kinematics.positions(arm, q[ok], errors) - targets[ok], axis=1)) < 1e-9
    # An unreachable target is reported as such, not as a wrong solution.
    far, ok_far = solve_ik(arm, errors, np.array([[1e4, 0.0, 0.0]]), rng, n_starts=4)
    assert not ok_far[0] and np.all(np.isnan(far))


# --- sessions -------------------------------------------------------------------------------


def test_zero_noise_samples_hit_their_hole(paper_arm):
    s, truth = simulate_session(paper_arm, PAPER_TABLE2, [PAPER_PLACEMENT], poses_per_hole=20, noise=QUIET)
    assert s.n_samples == 200 and s.readings.shape == (200, 4)
    holes = _holes_base(s, [PAPER_PLACEMENT])
    p = kinematics.positions(paper_arm, s.readings, truth.errors)
    dev = np.linalg.norm(p - holes[s.placement, s.hole], axis=1)
    assert dev.max() < 1e-8
    assert _in_ranges(paper_arm, s.readings)
    # The nominal model does not hit the holes: the errors matter.
    assert np.linalg.norm(kinematics.positions(paper_arm, s.readings) - holes[s.placement, s.hole],
                          axis=1).max() > 0.1


def test_session_fields(paper_arm):
    pls = [PAPER_PLACEMENT, Placement(700.0, -450.0, -200.0, 90.0, 20.0)]
    s, truth = simulate_session(paper_arm, PAPER_TABLE2, pls, n_holes=4, pitch_mm=80.0, poses_per_hole=5,
                                seed=9, angle_unit="deg")
    N = 2 * 4 * 5
    assert s.arm_name == "ccmma-4dof" and s.n_samples == N
    assert s.units == ("mm", "deg", "deg", "deg")
    assert np.all(np.abs(s.readings[:, 1:]) < math.pi)          # canonical rad, not deg
    assert s.hole.dtype == np.int64 and s.placement.dtype == np.int64
    np.testing.assert_array_equal(s.placement, np.repeat([0, 1], 20))
    np.testing.assert_array_equal(s.hole, np.tile(np.repeat(np.arange(4), 5), 2))
    np.testing.assert_array_equal(s.time_s, np.arange(N) * 2.0)
    np.testing.assert_array_equal(s.board_positions_mm, [[0, 0, 0], [80, 0, 0], [160, 0, 0], [240, 0, 0]])
    assert s.pitch_mm == 80.0 and s.n_holes == 4 and not s.board_positions_certified
    assert s.has_truth and s.meta == {"notes": "simulated by ccmma"}
    assert datetime.fromisoformat(s.created).utcoffset().total_seconds() == 0
    np.testing.assert_array_equal(truth.errors, PAPER_TABLE2)
    a = truth.attrs
    assert a["generator"] == "ccmma-simulate" and a["generator_version"] == 1 and a["seed"] == 9
    assert a["placements"] == [700.0, -450.0, 0.0, 90.0, 0.0, 700.0, -450.0, -200.0, 90.0, 20.0]
    assert a["poses_per_hole"] == 5 and a["outlier_indices"] == [] and a["outlier_fraction"] == 0.0
    assert (a["revolute_noise_rad"], a["prismatic_noise_mm"], a["seating_noise_mm"]) == (1.5e-5, 0.005, 0.015)
    with pytest.raises(SimulationError):
        simulate_session(paper_arm, PAPER_TABLE2, pls, angle_unit="grad")


def test_noise_scatter_true_vs_nominal(paper_arm, noisy_paper):
    s, truth = noisy_paper
    noise = NoiseModel()
    p_true = kinematics.positions(paper_arm, s.readings, truth.errors)
    # Expected variance of one sample: seating (3 axes) + encoder noise through the Jacobian.
    q, J, h = s.readings, paper_arm.n_joints, 1e-6
    sigma = np.where(paper_arm.revolute, noise.revolute_rad, noise.prismatic_mm)
    var = np.full(s.n_samples, 3 * noise.seating_mm**2)
    for j in range(J):
        dq = np.zeros(J)
        dq[j] = h
        col = (kinematics.positions(paper_arm, q + dq, truth.errors) - p_true) / h
        var += sigma[j] ** 2 * np.sum(col**2, axis=1)
    n = 50
    expected = math.sqrt(np.mean(var) * (n - 1) / n)
    rms_true = _scatter_rms(s, p_true)
    assert 0.85 * expected < rms_true < 1.15 * expected, (rms_true, expected)
    rms_nominal = _scatter_rms(s, kinematics.positions(paper_arm, s.readings, None))
    assert rms_nominal > 3.0 * rms_true, (rms_nominal, rms_true)


def test_both_elbow_branches_and_broad_poses(paper_arm, noisy_paper):
    s, _ = noisy_paper
    assert _in_ranges(paper_arm, s.readings)
    for k in range(s.n_holes):
        q = s.readings[s.hole == k]
        up = np.mean(q[:, 2] > 0)
        assert 0.2 < up < 0.8, (k, up)          # both signs of the joint-3 reading, in every hole
        assert np.ptp(q[:, 1]) > math.radians(20)   # the redundant family is sampled broadly
        assert np.ptp(q[:, 3]) > math.radians(60)


def test_deterministic(paper_arm):
    kw = dict(n_holes=3, poses_per_hole=10, noise=NoiseModel(outlier_fraction=0.1))
    a, ta = simulate_session(paper_arm, PAPER_TABLE2, [PAPER_PLACEMENT], seed=4, **kw)
    b, tb = simulate_session(paper_arm, PAPER_TABLE2, [PAPER_PLACEMENT], seed=4, **kw)
    c, tc = simulate_session(paper_arm, PAPER_TABLE2, [PAPER_PLACEMENT], seed=5, **kw)
    np.testing.assert_array_equal(a.readings, b.readings)
    np.testing.assert_array_equal(a.hole, b.hole)
    np.testing.assert_array_equal(a.placement, b.placement)
    assert ta.attrs == tb.attrs
    assert not np.array_equal(a.readings, c.readings)
    assert np.abs(a.readings - c.readings).max() > 1e-3
    assert ta.attrs["outlier_indices"] != tc.attrs["outlier_indices"]


def test_unreachable_placement(paper_arm):
    with pytest.raises(SimulationError) as info:
        simulate_session(paper_arm, PAPER_TABLE2, [Placement(5000.0, 0.0, 0.0, 90.0)], poses_per_hole=5)
    msg = str(info.value)
    assert "hole 0" in msg and "placement 0" in msg and "5000.0" in msg and "closer" in msg
    assert info.value.field == "--placement"
    # A long board whose far end leaves the workspace (reach 1250 mm from the screw at x = 100):
    # hole k of placement 1 at y = 60 k, reachable while 600^2 + y^2 <= 1250^2 (y <= 1096 mm);
    # placement 0 (y from -570 to 570) is reachable throughout.
    pls = [Placement(700.0, -570.0, 0.0, 90.0), Placement(700.0, 0.0, 0.0, 90.0)]
    with pytest.raises(SimulationError, match=r"hole 19 of placement 1 .*\(700\.0, 1140\.0, 0\.0\) mm"):
        simulate_session(paper_arm, PAPER_TABLE2, pls, n_holes=20, pitch_mm=60.0, poses_per_hole=2)
    simulate_session(paper_arm, PAPER_TABLE2, pls, n_holes=19, pitch_mm=60.0, poses_per_hole=2)


def test_compact_arm_two_placements(compact_arm):
    pls = [Placement(500.0, -400.0, 0.0, 90.0), Placement(550.0, -400.0, -100.0, 90.0, 20.0)]
    errors = error_table("random", compact_arm, np.random.default_rng(2))
    s, truth = simulate_session(compact_arm, errors, pls, poses_per_hole=10, noise=QUIET, seed=1)
    assert s.arm_name == "compact-4dof" and s.n_samples == 200
    holes = _holes_base(s, pls)
    p = kinematics.positions(compact_arm, s.readings, truth.errors)
    assert np.linalg.norm(p - holes[s.placement, s.hole], axis=1).max() < 1e-8
    assert _in_ranges(compact_arm, s.readings)
    rising = p[s.placement == 1]
    dz = rising[s.hole[s.placement == 1] == 9, 2].mean() - rising[s.hole[s.placement == 1] == 0, 2].mean()
    assert abs(dz - 900.0 * math.sin(math.radians(20.0))) < 1e-6
    # The screw moves along the rising board; both elbow branches appear here too.
    assert np.ptp(s.readings[s.placement == 1, 0]) > 250.0
    assert 0.1 < np.mean(s.readings[:, 2] > 0.1) < 0.9    # joint 3 has a 0.1 rad zero offset


def test_outliers(paper_arm):
    noise = NoiseModel(outlier_fraction=0.02)
    s, truth = simulate_session(paper_arm, PAPER_TABLE2, [PAPER_PLACEMENT], noise=noise, seed=7)
    idx = np.array(truth.attrs["outlier_indices"])
    assert s.n_samples == 500 and idx.size == 10 and len(set(idx.tolist())) == 10
    p = kinematics.positions(paper_arm, s.readings, truth.errors)
    dev = np.empty(s.n_samples)
    for k in range(s.n_holes):
        m = s.hole == k
        dev[m] = np.linalg.norm(p[m] - p[m].mean(axis=0), axis=1)
    assert np.all(dev[idx] > 0.5)
    others = np.setdiff1d(np.arange(s.n_samples), idx)
    assert np.all(dev[others] < 0.3)
