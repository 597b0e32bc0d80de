"""The distance error objective (MODEL.md §4) and the statistics (§6) against the numpy reference."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ccmma_cli import kinematics, reference
from ccmma_cli.arm import PAPER_TABLE2, load_arm
from ccmma_cli.design import Summary, make_design
from ccmma_cli.errors import CalibrationError
from ccmma_cli.objective import Objective
from ccmma_cli.simulate import NoiseModel, Placement, simulate_session

RTOL = 1e-10
FLAT = PAPER_TABLE2.ravel()


@pytest.fixture(scope="module")
def paper_arm():
    return load_arm("ccmma-4dof")


@pytest.fixture(scope="module")
def horizontal(paper_arm):
    session, _ = simulate_session(paper_arm, PAPER_TABLE2, [Placement(700.0, -450.0, 0.0, 90.0)],
                                  poses_per_hole=20, seed=1)
    return session


@pytest.fixture(scope="module")
def two_placements(paper_arm):
    session, _ = simulate_session(paper_arm, PAPER_TABLE2,
                                  [Placement(700.0, -450.0, 0.0, 90.0), Placement(700.0, -450.0, -200.0, 90.0, 20.0)],
                                  poses_per_hole=20, seed=2)
    return session


def _population(rng, n_random=3):
    """zero, Table 2 and random error vectors (realistic and 10x realistic sizes)."""
    rand = rng.normal(size=(n_random, 20)) * np.tile([0.1, 0.05, 1e-3, 1e-3, 2e-3], 4)
    rand[-1] *= 10.0
    return np.vstack([np.zeros(20), FLAT, rand])


def _reference_F(arm, readings, hole, placement, board, e, pairwise=False):
    pos = reference.positions(readings, arm.revolute, arm.nominal, e.reshape(arm.n_joints, 5), arm.tool_mm)
    f = reference.objective_pairwise if pairwise else reference.objective
    return f(pos, hole, placement, board)


def _check_against_reference(arm, session, pop):
    obj = Objective.from_session(arm, session)
    F = obj.evaluate(pop)
    assert F.shape == (pop.shape[0],)
    args = (arm, session.readings, session.hole, session.placement, session.board_positions_mm)
    for i, e in enumerate(pop):
        centroid = _reference_F(*args, e)
        pairwise = _reference_F(*args, e, pairwise=True)
        assert centroid == pytest.approx(pairwise, rel=RTOL)
        assert F[i] == pytest.approx(centroid, rel=RTOL)
        assert F[i] == pytest.approx(pairwise, rel=RTOL)
        # one individual at a time gives the same value as in the population
        assert obj.evaluate(e)[0] == pytest.approx(F[i], rel=1e-13)
    # the residual vector's squares sum to F
    r = obj.residuals(pop)
    assert r.shape == (pop.shape[0], obj.n_residuals)
    np.testing.assert_allclose(np.sum(r ** 2, axis=1), F, rtol=RTOL)
    return obj, F


def test_horizontal_session_against_reference(paper_arm, horizontal):
    obj, F = _check_against_reference(paper_arm, horizontal, _population(np.random.default_rng(0)))
    assert obj.design.n_groups == 10
    assert obj.design.n_pairs == 45
    assert F[1] < F[0]            # the true errors fit better than the nominal arm


def test_two_placements_against_reference(paper_arm, two_placements):
    obj, F = _check_against_reference(paper_arm, two_placements, _population(np.random.default_rng(1)))
    d = obj.design
    assert d.n_placements == 2
    assert d.n_groups == 20
    assert d.n_pairs == 2 * 45       # no pair across placements
    np.testing.assert_array_equal(d.group_placement[d.pair_a], d.group_placement[d.pair_b])
    assert F[1] < F[0]


def test_evaluate_returns_a_fresh_array(paper_arm, horizontal):
    obj = Objective.from_session(paper_arm, horizontal)
    a = obj.evaluate(np.zeros((3, 20)))
    b = obj.evaluate(np.tile(FLAT, (3, 1)))
    assert not np.shares_memory(a, b)
    assert a[0] != b[0]
    np.testing.assert_array_equal(obj.evaluate(np.zeros((3, 20))), a)


# ------------------------------------------------------------------------------ random designs


@st.composite
def designs(draw):
    n_holes = draw(st.integers(1, 6))
    placements = draw(st.lists(st.integers(0, 9), min_size=1, max_size=3, unique=True))
    groups = []
    for g in placements:
        holes = draw(st.lists(st.integers(0, n_holes - 1), min_size=1, max_size=n_holes, unique=True))
        groups += [(g, h, draw(st.integers(2, 6))) for h in holes]
    seed = draw(st.integers(0, 2**32 - 1))
    return n_holes, groups, seed


@settings(max_examples=60, deadline=None)
@given(designs())
def test_random_labels_against_reference(paper_arm, case):
    n_holes, groups, seed = case
    rng = np.random.default_rng(seed)
    placement = np.concatenate([[g] * n for g, _, n in groups]).astype(np.int64)
    hole = np.concatenate([[h] * n for _, h, n in groups]).astype(np.int64)
    perm = rng.permutation(placement.size)        # samples in any order
    placement, hole = placement[perm], hole[perm]
    readings = rng.uniform(paper_arm.ranges[:, 0], paper_arm.ranges[:, 1], size=(placement.size, 4))
    board = rng.uniform(-500.0, 500.0, size=(n_holes, 3))
    obj = Objective(paper_arm, readings, hole, placement, board)
    pop = _population(rng, 2)
    F = obj.evaluate(pop)
    for i, e in enumerate(pop):
        pos = reference.positions(readings, paper_arm.revolute, paper_arm.nominal, e.reshape(4, 5),
                                  paper_arm.tool_mm)
        Fc = reference.objective(pos, hole, placement, board)
        Fp = reference.objective_pairwise(pos, hole, placement, board)
        assert Fc == pytest.approx(Fp, rel=RTOL)
        assert F[i] == pytest.approx(Fc, rel=RTOL)
    np.testing.assert_allclose(np.sum(obj.residuals(pop) ** 2, axis=1), F, rtol=RTOL)
    expected_pairs = sum(k * (k - 1) // 2 for k in np.unique([g for g, _, _ in groups], return_counts=True)[1])
    assert obj.design.n_pairs == expected_pairs


def test_identical_positions_give_only_the_length_term(paper_arm):
    """Every sample of a hole at the same reading: the repeatability term is exactly zero."""
    rng = np.random.default_rng(4)
    q = rng.uniform(paper_arm.ranges[:, 0], paper_arm.ranges[:, 1], size=(3, 4))
    readings = np.repeat(q, 4, axis=0)
    hole = np.repeat([0, 1, 2], 4)
    placement = np.zeros(12, dtype=np.int64)
    board = np.array([[0.0, 0, 0], [100.0, 0, 0], [200.0, 0, 0]])
    obj = Objective(paper_arm, readings, hole, placement, board)
    p = kinematics.positions(paper_arm, q)
    D = {(0, 1): 100.0, (0, 2): 200.0, (1, 2): 100.0}
    expected = sum(2.0 * (np.linalg.norm(p[a] - p[b]) - D[a, b]) ** 2 for a, b in D)   # w = 4*4/8
    assert obj.evaluate(None)[0] == pytest.approx(expected, rel=1e-12)


# ------------------------------------------------------------------------------ stats


def _independent_stats(pos, hole, placement, board):
    """MODEL.md §6 straight from the definitions, one group at a time."""
    pos_err = np.empty(pos.shape[0])
    cents = {}
    for g in np.unique(placement):
        for h in np.unique(hole[placement == g]):
            m = (placement == g) & (hole == h)
            c = pos[m].mean(axis=0)
            cents[g, h] = c
            pos_err[m] = np.linalg.norm(pos[m] - c, axis=1)
    length = {}
    for (g, a), ca in cents.items():
        for (g2, b), cb in cents.items():
            if g2 == g and a < b:
                length[g, a, b] = np.linalg.norm(ca - cb) - np.linalg.norm(board[a] - board[b])
    return pos_err, length


def _summary_of(values):
    v = np.abs(np.asarray(values))
    return v.max(), v.mean(), np.sqrt(np.mean((v - v.mean()) ** 2)), v.size


@pytest.mark.parametrize("which", ["zero", "table2", "random"])
@pytest.mark.parametrize("fixture", ["horizontal", "two_placements"])
def test_stats_against_independent_numpy(paper_arm, fixture, which, request):
    session = request.getfixturevalue(fixture)
    e = {"zero": np.zeros(20), "table2": FLAT, "random": _population(np.random.default_rng(9))[3]}[which]
    obj = Objective.from_session(paper_arm, session)
    stats = obj.stats(e.reshape(4, 5))
    pos = kinematics.positions(paper_arm, session.readings, e)
    np.testing.assert_array_equal(stats.positions_mm, pos)
    pos_err, length = _independent_stats(pos, session.hole, session.placement, session.board_positions_mm)
    np.testing.assert_allclose(stats.position_errors_mm, pos_err, rtol=1e-10, atol=1e-12)
    d = obj.design
    got = {(d.group_placement[a], d.group_hole[a], d.group_hole[b]): v
           for a, b, v in zip(d.pair_a, d.pair_b, stats.length_errors_mm, strict=True)}
    assert set(got) == set(length)
    for key, v in length.items():
        assert got[key] == pytest.approx(v, rel=1e-9, abs=1e-11)
    # count: h(h-1)/2 per placement
    per_placement = [np.unique(session.hole[session.placement == g]).size for g in np.unique(session.placement)]
    assert stats.length.count == sum(h * (h - 1) // 2 for h in per_placement) == len(length)
    assert stats.position.count == session.n_samples
    for summary, values in ((stats.position, pos_err), (stats.length, list(length.values()))):
        mx, mean, std, count = _summary_of(values)
        assert summary.max_mm == pytest.approx(mx, rel=1e-9, abs=1e-12)
        assert summary.mean_mm == pytest.approx(mean, rel=1e-9, abs=1e-12)
        assert summary.std_mm == pytest.approx(std, rel=1e-8, abs=1e-12)
        assert summary.count == count
    assert stats.objective == pytest.approx(float(obj.evaluate(e)[0]), rel=RTOL)
    assert set(stats.to_dict()) == {"position", "length"}


def test_summary_is_population_std_of_absolute_values():
    s = Summary.of([-3.0, 1.0, 2.0, -2.0])
    assert s.max_mm == 3.0
    assert s.mean_mm == 2.0
    assert s.std_mm == pytest.approx(np.sqrt(0.5))     # ddof = 0: (1 + 1 + 0 + 0) / 4
    assert s.count == 4
    assert s.to_dict() == {"max": 3.0, "mean": 2.0, "std": s.std_mm, "count": 4}
    empty = Summary.of([])
    assert empty.count == 0 and np.isnan(empty.max_mm)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(allow_nan=True, allow_infinity=True, width=64), max_size=300),
       st.integers(0, 6))
def test_summary_is_numpys_max_mean_std_bit_for_bit(values, scale):
    """Summary.of and of_magnitudes (one scratch array, no second mean) give the very bits of
    numpy's abs().max(), .mean(), .std(); NaN where numpy gives NaN."""
    with np.errstate(all="ignore"):
        v = np.asarray(values, dtype=np.float64) * 10.0 ** (scale - 3)
        a = np.abs(v)
        want = (a.max(), a.mean(), a.std()) if a.size else (np.nan,) * 3
        for got in (Summary.of(v), Summary.of_magnitudes(a.copy(), np.empty_like(a))):
            assert got.count == a.size
            for g, w in zip((got.max_mm, got.mean_mm, got.std_mm), want, strict=True):
                assert (np.isnan(g) and np.isnan(w)) or np.float64(g).tobytes() == np.float64(w).tobytes()


def test_summary_of_large_arrays_is_numpys_bit_for_bit():
    rng = np.random.default_rng(8)
    for n in (1, 7, 4097, 1_000_003):
        a = np.abs(rng.standard_normal(n)) * 0.03
        got = Summary.of_magnitudes(a, np.empty(n))
        assert (got.max_mm, got.mean_mm, got.std_mm) == (a.max(), a.mean(), a.std())


@pytest.mark.parametrize("sort", [True, False])
def test_make_design_order_is_the_stable_sort_of_placement_and_hole(sort):
    """Sorted input takes the identity shortcut; either way the order, labels and groups are
    those of a stable sort by (placement, hole)."""
    rng = np.random.default_rng(11)
    board = np.column_stack([np.arange(10) * 100.0, np.zeros(10), np.zeros(10)])
    hole = rng.integers(0, 10, 5000)
    placement = rng.integers(3, 6, 5000)
    if sort:
        o = np.lexsort((hole, placement))
        hole, placement = hole[o], placement[o]
    d = make_design(hole, placement, board)
    want = np.lexsort((np.arange(hole.size), hole, placement))
    assert np.array_equal(d.order, want)
    pairs = np.stack([placement, hole], axis=1)
    _, inv = np.unique(pairs, axis=0, return_inverse=True)
    assert np.array_equal(d.labels, inv.ravel())
    assert np.array_equal(d.group_count, np.bincount(inv.ravel()))
    assert np.array_equal(np.diff(d.group_start), d.group_count)


def test_make_design_refuses_a_group_of_one_sample():
    board = np.array([[0.0, 0, 0], [100.0, 0, 0]])
    make_design([0, 0, 1, 1], [0, 0, 0, 0], board)          # fine
    with pytest.raises(CalibrationError) as info:
        make_design([0, 0, 1], [0, 0, 0], board)
    assert "hole 1" in str(info.value)
    with pytest.raises(CalibrationError):                   # same hole, but alone in placement 1
        make_design([0, 0, 1, 1, 0], [0, 0, 0, 0, 1], board)


def test_make_design_groups_and_pairs():
    board = np.array([[0.0, 0, 0], [100.0, 0, 0], [300.0, 0, 0]])
    hole = [2, 0, 2, 0, 1, 1, 1, 0]
    placement = [0, 0, 0, 0, 0, 5, 5, 5]
    with pytest.raises(CalibrationError):        # placement 0 hole 1 and placement 5 hole 0 have 1 sample
        make_design(hole, placement, board)
    hole = [2, 0, 2, 0, 1, 1, 1, 0, 0, 1]
    placement = [0, 0, 0, 0, 0, 5, 5, 5, 5, 0]
    d = make_design(hole, placement, board)
    assert d.n_groups == 5
    np.testing.assert_array_equal(d.group_placement, [0, 0, 0, 5, 5])
    np.testing.assert_array_equal(d.group_hole, [0, 1, 2, 0, 1])
    np.testing.assert_array_equal(d.group_count, [2, 2, 2, 2, 2])
    np.testing.assert_array_equal(d.group_start, [0, 2, 4, 6, 8, 10])
    np.testing.assert_array_equal(np.asarray(hole)[d.order], [0, 0, 1, 1, 2, 2, 0, 0, 1, 1])
    pairs = sorted(zip(d.pair_a.tolist(), d.pair_b.tolist(), d.pair_dist_mm.tolist(), strict=True))
    assert pairs == [(0, 1, 100.0), (0, 2, 300.0), (1, 2, 200.0), (3, 4, 100.0)]
    np.testing.assert_allclose(d.pair_weight, 1.0)          # 2 * 2 / 4


# ------------------------------------------------------------------------------ noise level


def _predicted_mean_position_error(arm, session, errors, noise: NoiseModel, rng) -> float:
    """Mean |p_r - c_gh| expected from the simulated noise alone: seating (per axis) plus encoder
    noise propagated through the kinematics Jacobian, then the hole centroid removed (Monte Carlo)."""
    q = session.readings
    N, J = q.shape
    p0 = kinematics.positions(arm, q, errors)
    Jq = np.empty((N, 3, J))
    for j in range(J):
        h = 1e-7 if arm.revolute[j] else 1e-5
        qq = q.copy()
        qq[:, j] += h
        Jq[:, :, j] = (kinematics.positions(arm, qq, errors) - p0) / h
    sigma_q = np.where(arm.revolute, noise.revolute_rad, noise.prismatic_mm)
    draws = 200
    eps = noise.seating_mm * rng.standard_normal((draws, N, 3))
    eps += np.einsum("nij,dnj->dni", Jq, sigma_q * rng.standard_normal((draws, N, J)))
    out = np.empty((draws, N))
    labels = session.placement * 1000 + session.hole
    for lab in np.unique(labels):
        m = labels == lab
        e = eps[:, m] - eps[:, m].mean(axis=1, keepdims=True)
        out[:, m] = np.linalg.norm(e, axis=2)
    return float(out.mean())


def test_position_error_at_truth_is_at_the_noise_level(paper_arm, horizontal):
    obj = Objective.from_session(paper_arm, horizontal)
    at_truth = obj.stats(PAPER_TABLE2).position
    nominal = obj.stats(np.zeros((4, 5))).position
    predicted = _predicted_mean_position_error(paper_arm, horizontal, PAPER_TABLE2, NoiseModel(),
                                               np.random.default_rng(0))
    assert 0.8 * predicted < at_truth.mean_mm < 1.25 * predicted
    assert nominal.mean_mm >= 5.0 * at_truth.mean_mm


def test_noise_free_session_fits_exactly(paper_arm):
    quiet = NoiseModel(revolute_rad=0.0, prismatic_mm=0.0, seating_mm=0.0)
    session, _ = simulate_session(paper_arm, PAPER_TABLE2, [Placement(700.0, -450.0, 0.0, 90.0)],
                                  poses_per_hole=5, noise=quiet, seed=4)
    obj = Objective.from_session(paper_arm, session)
    stats = obj.stats(FLAT)
    assert stats.position.max_mm < 1e-7
    assert stats.length.max_mm < 1e-7
    assert obj.evaluate(np.zeros(20))[0] > 1e6 * obj.evaluate(FLAT)[0]
