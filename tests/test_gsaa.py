"""GSAA (MODEL.md §7): pure operators, Metropolis statistics, the solver's determinism and stopping."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from ccmma_cli.gsaa import (
    Gsaa,
    GsaaSettings,
    adaptive_probability,
    blend_crossover,
    correlated_mutation,
    log_fitness,
    metropolis,
    population_step,
    reflect_into_box,
    reheat_population,
    tournament,
)

CENTRE = np.array([0.3, -0.5, 0.1, 0.7, -0.2])
LOWER, UPPER = -np.ones(5), np.ones(5)


def quadratic(x):
    return np.sum((x - CENTRE) ** 2, axis=1)


def _solver(seed, **overrides):
    return Gsaa(quadratic, LOWER, UPPER, dataclasses.replace(GsaaSettings(), **overrides),
                np.random.default_rng(seed))


FINITE = st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False)


# ------------------------------------------------------------------------------ operators


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), f=hnp.arrays(np.float64, st.integers(2, 30), elements=FINITE),
       floor=st.floats(0.0, 1.0))
def test_operators_are_pure_functions_of_the_generator(seed, f, floor):
    rng = np.random.default_rng(seed)
    P = f.size
    u = rng.random((P, 4))
    mates = rng.random((P, 4))
    sigma = rng.random(4) * 0.1
    F_parent = rng.random(P) + 0.1
    F_child = rng.random(P) + 0.1
    inputs = [f, u, mates, sigma, F_parent, F_child]
    saved = [a.copy() for a in inputs]
    calls = [
        lambda g: adaptive_probability(f, g, floor),
        lambda g: tournament(f, g, P, 2),
        lambda g: blend_crossover(u, mates, g, 0.3),
        lambda g: correlated_mutation(u, g, np.diag(sigma)),
        lambda g: reheat_population(u[0], P, g, 0.01),
        lambda g: metropolis(F_parent, F_child, 0.5, g),
    ]
    for call in calls:
        first = call(np.random.default_rng(seed))
        second = call(np.random.default_rng(seed))
        np.testing.assert_array_equal(first, second)
    for a, b in zip(inputs, saved, strict=True):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(reflect_into_box(u * 3 - 1), reflect_into_box(u * 3 - 1))


def test_operators_consume_the_generator():
    """Two successive calls with one generator differ (the state advances)."""
    f = np.linspace(0.0, 1.0, 50)
    g = np.random.default_rng(0)
    assert not np.array_equal(adaptive_probability(f, g, 0.0), adaptive_probability(f, g, 0.0))
    u = np.random.default_rng(1).random((50, 3))
    L = np.eye(3)
    assert not np.array_equal(correlated_mutation(u, g, L), correlated_mutation(u, g, L))


@settings(max_examples=100, deadline=None)
@given(seed=st.integers(0, 2**32 - 1),
       f=hnp.arrays(np.float64, st.integers(2, 40), elements=FINITE).filter(lambda a: np.ptp(a) > 0),
       floor=st.floats(0.0, 1.0))
def test_adaptive_probability_floor_for_the_best_and_range(seed, f, floor):
    p = adaptive_probability(f, np.random.default_rng(seed), floor)
    assert p.shape == f.shape
    assert np.all(p >= floor) and np.all(p <= 1.0)
    best = f == f.max()
    np.testing.assert_array_equal(p[best], floor)


def test_adaptive_probability_is_eq5():
    """p = max(floor, rand * (f_max - f) / (f_max - f_min)): the worst gets rand, the best 0."""
    f = np.array([3.0, 1.0, 2.0, 0.0])
    draws = np.random.default_rng(4).random(4)
    p = adaptive_probability(f, np.random.default_rng(4), 0.0)
    np.testing.assert_allclose(p, draws * np.array([0.0, 2 / 3, 1 / 3, 1.0]))
    p = adaptive_probability(f, np.random.default_rng(4), 0.25)
    np.testing.assert_allclose(p, np.maximum(0.25, draws * np.array([0.0, 2 / 3, 1 / 3, 1.0])))


def test_adaptive_probability_of_a_converged_population_stays_in_range():
    p = adaptive_probability(np.full(10, 2.0), np.random.default_rng(0), 0.3)
    assert np.all((p >= 0.3) & (p <= 1.0))


def test_log_fitness_orders_by_objective():
    F = np.array([1e-8, 1.0, 1e3, 0.0])
    f = log_fitness(F)
    assert np.all(np.isfinite(f))
    assert f[3] > f[0] > f[1] > f[2]


def test_metropolis_always_accepts_improvements():
    rng = np.random.default_rng(0)
    F_parent = rng.uniform(1.0, 10.0, 5000)
    F_child = F_parent * rng.uniform(1e-6, 0.999, 5000)
    for t in (1e-12, 1e-3, 1.0, 100.0):
        assert metropolis(F_parent, F_child, t, np.random.default_rng(1)).all()


@pytest.mark.parametrize("dE, t", [(0.1, 0.5), (0.5, 0.5), (1.0, 0.5), (0.2, 0.05), (2.0, 3.0)])
def test_metropolis_accepts_worse_with_boltzmann_probability(dE, t):
    n = 20000
    F_parent = np.full(n, 0.37)
    F_child = F_parent * np.exp(dE)             # worse by dE on the log scale
    accepted = metropolis(F_parent, F_child, t, np.random.default_rng(12))
    assert abs(accepted.mean() - np.exp(-dE / t)) < 0.02


def test_metropolis_rejects_much_worse_at_low_temperature():
    F_parent = np.ones(20000)
    assert not metropolis(F_parent, F_parent * 10.0, 1e-3, np.random.default_rng(0)).any()


@settings(max_examples=200, deadline=None)
@given(hnp.arrays(np.float64, hnp.array_shapes(min_dims=1, max_dims=2, max_side=20),
                  elements=st.floats(-1e3, 1e3, allow_nan=False)))
def test_reflect_into_box_stays_in_the_unit_box(u):
    r = reflect_into_box(u)
    assert r.shape == u.shape
    assert np.all((r >= 0.0) & (r <= 1.0))
    inside = (u >= 0.0) & (u <= 1.0)
    np.testing.assert_array_equal(r[inside], u[inside])


def test_reflect_into_box_reflects_small_overshoots():
    np.testing.assert_allclose(reflect_into_box(np.array([-0.1, 1.1, 0.5, -0.75, 1.25])),
                               [0.1, 0.9, 0.5, 0.75, 0.75])


def test_tournament_picks_the_fitter_entrant():
    f = np.arange(10.0)
    winners = tournament(f, np.random.default_rng(3), 2000, 10)
    assert winners.mean() > 8.5                     # 10 entrants: the max of 10 draws wins
    winners = tournament(f, np.random.default_rng(3), 2000, 1)
    assert abs(winners.mean() - 4.5) < 0.3          # one entrant: uniform


def test_blend_crossover_stays_in_the_extended_segment():
    rng = np.random.default_rng(0)
    a, b = rng.random((500, 3)), rng.random((500, 3))
    child = blend_crossover(a, b, np.random.default_rng(1), 0.3)
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    span = hi - lo
    assert np.all(child >= lo - 0.3 * span - 1e-12) and np.all(child <= hi + 0.3 * span + 1e-12)


# ------------------------------------------------------------------------------ the solver


def test_solver_reaches_the_minimum_of_a_quadratic():
    for seed in (0, 1):
        res = _solver(seed).solve()
        assert res.fun < 1e-6, res.message
        assert res.nit <= GsaaSettings().generations
        np.testing.assert_allclose(res.x, CENTRE, atol=1e-3)
        assert res.fun == pytest.approx(float(quadratic(res.x[None, :])[0]), rel=1e-9, abs=1e-300)
        assert np.all(res.x >= LOWER) and np.all(res.x <= UPPER)


def test_same_seed_same_history_different_seed_different():
    a = _solver(7, generations=60, stop_generations=1000).solve()
    b = _solver(7, generations=60, stop_generations=1000).solve()
    c = _solver(8, generations=60, stop_generations=1000).solve()
    assert set(a.history) == {"best", "mean", "temperature", "nfev"}
    for key in a.history:
        assert np.array_equal(a.history[key], b.history[key]), key
    np.testing.assert_array_equal(a.x, b.x)
    assert a.fun == b.fun and a.nfev == b.nfev
    assert not np.array_equal(a.history["best"], c.history["best"])
    assert not np.array_equal(a.x, c.x)


def test_elitism_best_never_increases_and_is_the_minimum_seen():
    s = _solver(3, generations=150, stop_generations=1000, initial_temperature=5.0)
    means = []
    for _ in range(150):
        next(s)
        means.append(float(np.mean(s.F)))
        assert s.best_F == pytest.approx(float(quadratic(s.best_x[None, :])[0]), rel=1e-12, abs=1e-300)
        assert s.best_F <= float(s.F.min())
    best = np.asarray(s.history["best"])
    assert best.size == 151
    assert np.all(np.diff(best) <= 0.0)
    assert best[-1] < best[0]
    np.testing.assert_array_equal(s.history["mean"][1:], means)


def test_temperature_cools_geometrically():
    s = _solver(0, generations=20, stop_generations=1000, cooling=0.8, initial_temperature=2.0)
    s.solve()
    np.testing.assert_allclose(s.history["temperature"], 2.0 * 0.8 ** np.arange(21))


def test_callback_returning_true_stops():
    calls = []

    def callback(solver):
        calls.append(solver.nit)
        return solver.nit >= 5

    res = _solver(0).solve(callback=callback)
    assert res.nit == 5
    assert calls == [1, 2, 3, 4, 5]
    assert "callback" in res.message
    assert len(res.history["best"]) == 6


def test_target_objective_stops():
    target = 1e-3
    res = _solver(0).solve(target=target)
    assert res.fun <= target
    assert res.history["best"][-2] > target          # stopped at the first generation that reached it
    assert res.nit < GsaaSettings().generations
    assert "target" in res.message


def test_generation_limit_and_nfev():
    res = _solver(0, generations=10, stop_generations=1000).solve()
    assert res.nit == 10
    assert "generation limit" in res.message
    assert res.history["nfev"][0] == GsaaSettings().population
    assert res.nfev == res.history["nfev"][-1]
    assert np.all(np.diff(res.history["nfev"]) >= 0)


def test_x0_seeds_one_individual():
    s = Gsaa(quadratic, LOWER, UPPER, GsaaSettings(), np.random.default_rng(0), x0=CENTRE)
    assert s.best_F == pytest.approx(0.0, abs=1e-28)
    np.testing.assert_allclose(s.best_x, CENTRE, atol=1e-15)


def test_bad_bounds_are_refused():
    with pytest.raises(ValueError):
        Gsaa(quadratic, np.ones(5), -np.ones(5), GsaaSettings(), np.random.default_rng(0))
    with pytest.raises(ValueError):
        Gsaa(quadratic, -np.ones(5), np.ones(4), GsaaSettings(), np.random.default_rng(0))


def test_population_step_follows_the_population_shape():
    """The mutation covariance is scale^2 cov(u) + floor^2 I: a population stretched along a
    tilted line gives steps stretched along that line."""
    rng = np.random.default_rng(3)
    t = rng.standard_normal(400)
    u = np.stack([0.5 + 0.1 * t, 0.5 + 0.1 * t + 0.001 * rng.standard_normal(400)], axis=1)
    L = population_step(u, 0.5, 1e-6)
    np.testing.assert_allclose(L @ L.T, 0.25 * np.cov(u, rowvar=False) + 1e-12 * np.eye(2), rtol=1e-12)
    steps = correlated_mutation(np.zeros((5000, 2)), rng, L)
    assert abs(np.corrcoef(steps.T)[0, 1]) > 0.99
    # a degenerate population (all equal) still gives a valid step from the floor
    L0 = population_step(np.full((10, 2), 0.3), 0.5, 1e-3)
    np.testing.assert_allclose(L0 @ L0.T, 1e-6 * np.eye(2), rtol=1e-9, atol=1e-15)


def test_reheat_keeps_the_best_and_stays_in_the_box():
    best = np.array([0.0, 1.0, 0.5])
    u = reheat_population(best, 50, np.random.default_rng(0), 0.05)
    assert u.shape == (50, 3) and np.array_equal(u[0], best)
    assert np.all((u >= 0) & (u <= 1)) and u[1:].std(axis=0).min() > 0.01
