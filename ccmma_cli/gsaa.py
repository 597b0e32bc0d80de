"""GSAA: the paper's Genetic Simulated Annealing Algorithm (MODEL.md §7) as a solver object.

`Gsaa.__next__` runs one generation, `solve()` loops and reports through a callback; parameters
live in the unit box [0, 1]^n; all randomness comes from one `np.random.Generator`, and the
operators below are pure functions of arrays and that generator.

Where this departs from the paper, and why (docs/DESIGN.md has the measurements):
- Fitness is f = -log F, not -F. Eq. 5 scales pc and pm by (f_max - f) / (f_max - f_min); with
  f = -F a population whose objectives span decades is dominated by its worst member, every
  other individual gets p ~ 0, and the search stalls. The log makes the ranking scale-free.
- pc and pm have floors (`crossover_floor`, `mutation_floor`): taken literally, Eq. 5 gives
  p -> 0 for everyone once the population converges (f_max ~ f_min) and the run freezes above
  the noise floor. The best individual is still protected, by elitism.
- Metropolis acceptance compares a child with its own parent on the log scale,
  dE = log F_child - log F_parent, accepted when dE < 0 or with probability exp(-dE / t)
  (the paper prints exp(dE / t), which exceeds 1 for a worse child).
- Mutation is Gaussian with the population's own covariance (times `mutation_scale`, plus a
  small floor), so steps shrink as it converges and follow a tilted, narrow valley of correlated
  parameters (l2/l3/beta2 on the paper's arm) instead of shrinking in every direction at once;
  crossover is a blend (BLX-alpha) with a mate chosen by a 3-way tournament.
- Elitism keeps the best seen; a copy of it also replaces the worst while the worst is more than
  `elite_gap` behind in log F (fast early descent), but not near the optimum, where copies would
  collapse the population in a flat valley.
- Reheat (simulated annealing's restart): when the best has improved by less than `reheat_rtol`
  over `reheat_generations`, the population is spread again around the best (`reheat_scale` in
  the unit box) and the temperature raised to `reheat_temperature`. Measured: without it 1-3 of
  10 seeds stalled at 1.1-65x the floor with wide theta bounds.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class GsaaSettings:
    population: int = 60
    generations: int = 600
    cooling: float = 0.95
    initial_temperature: float = 0.5
    crossover_floor: float = 0.5
    mutation_floor: float = 0.25
    blend_alpha: float = 0.3
    mutation_scale: float = 0.6
    mutation_floor_scale: float = 1e-6
    tournament_size: int = 3
    stop_rtol: float = 1e-4
    stop_generations: int = 30
    elite_gap: float = 0.5
    reheat_rtol: float = 1e-3
    reheat_generations: int = 12
    reheat_scale: float = 0.005
    reheat_temperature: float = 0.01


@dataclass(frozen=True, eq=False)
class SolverResult:
    """x (physical units), fun, nfev, nit, message; and the per-generation history."""

    x: np.ndarray
    fun: float
    nfev: int
    nit: int
    message: str
    history: dict = field(default_factory=dict)
    wall_s: float = 0.0


# ---------------------------------------------------------------- operators (pure functions)

def log_fitness(F: np.ndarray) -> np.ndarray:
    """Higher is better; scale-free so that Eq. 5 ranks a population spanning decades."""
    return -np.log(np.maximum(F, 1e-300))


def adaptive_probability(f: np.ndarray, rng: np.random.Generator, floor: float) -> np.ndarray:
    """Paper Eq. 5, p = rand(0,1) (f_max - f) / (f_max - f_min), with a floor (see module doc)."""
    span = float(f.max() - f.min())
    rel = (f.max() - f) / span if span > 0 else np.ones_like(f)
    return np.maximum(floor, rng.random(f.shape[0]) * rel)


def tournament(f: np.ndarray, rng: np.random.Generator, n: int, size: int) -> np.ndarray:
    """Indices of n winners of `size`-way tournaments (higher fitness wins)."""
    entrants = rng.integers(0, f.shape[0], size=(n, size))
    return entrants[np.arange(n), np.argmax(f[entrants], axis=1)]


def blend_crossover(parents: np.ndarray, mates: np.ndarray, rng: np.random.Generator,
                    alpha: float) -> np.ndarray:
    """BLX-alpha: each gene uniformly in the segment parent..mate extended by alpha each side."""
    gamma = rng.uniform(-alpha, 1.0 + alpha, size=parents.shape)
    return parents + gamma * (mates - parents)


def population_step(u: np.ndarray, scale: float, floor: float) -> np.ndarray:
    """(n, n) lower-triangular L with L L^T = scale^2 cov(u) + floor^2 I: mutation steps shaped
    like the population's own spread, so that they follow a narrow, tilted valley of the
    objective instead of shrinking in every direction at once."""
    n = u.shape[1]
    cov = np.cov(u, rowvar=False).reshape(n, n) * scale ** 2 + floor ** 2 * np.eye(n)
    try:
        return np.linalg.cholesky(cov)
    except np.linalg.LinAlgError:  # a degenerate population: fall back to the per-gene spread
        return np.diag(np.sqrt(np.clip(np.diag(cov), floor ** 2, None)))


def correlated_mutation(u: np.ndarray, rng: np.random.Generator, L: np.ndarray) -> np.ndarray:
    """Add N(0, L L^T) to every individual."""
    return u + rng.standard_normal(u.shape) @ L.T


def reflect_into_box(u: np.ndarray) -> np.ndarray:
    """Fold values outside [0, 1] back inside (a reflection keeps the step's size)."""
    u = np.abs(u)
    u = np.where(u > 1.0, 2.0 - u, u)
    return np.clip(u, 0.0, 1.0)


def reheat_population(best_u: np.ndarray, P: int, rng: np.random.Generator, scale: float) -> np.ndarray:
    """A new population around the best individual (kept as row 0): N(best, scale^2) per gene in
    the unit box, reflected inside. Used when the search has stalled with a collapsed population."""
    u = best_u[None, :] + scale * rng.standard_normal((P, best_u.size))
    u[0] = best_u
    return reflect_into_box(u)


def metropolis(F_parent: np.ndarray, F_child: np.ndarray, t: float,
               rng: np.random.Generator) -> np.ndarray:
    """Accept a child when it improves; a worse one with probability exp(-dE / t), dE on log F."""
    dE = np.log(np.maximum(F_child, 1e-300)) - np.log(np.maximum(F_parent, 1e-300))
    draw = rng.random(F_parent.shape[0])
    with np.errstate(over="ignore"):
        p = np.exp(-np.maximum(dE, 0.0) / max(t, 1e-300))
    return (dE < 0) | (draw < p)


# ---------------------------------------------------------------- the solver

class Gsaa:
    """One generation per `next()`. `func` maps (P, n) physical parameters to (P,) objectives."""

    def __init__(self, func: Callable[[np.ndarray], np.ndarray], lower, upper,
                 settings: GsaaSettings, rng: np.random.Generator, x0=None):
        self.func = func
        self.lower = np.asarray(lower, dtype=np.float64)
        self.upper = np.asarray(upper, dtype=np.float64)
        if self.lower.shape != self.upper.shape or np.any(self.upper <= self.lower):
            raise ValueError("bounds must have equal shapes and lower < upper")
        self.settings = settings
        self.rng = rng
        n, P = self.lower.size, settings.population
        self.u = rng.random((P, n))
        if x0 is not None:  # seed one individual with the start point (the nominal arm)
            self.u[0] = np.clip(self._to_unit(np.asarray(x0, dtype=np.float64)), 0.0, 1.0)
        self.F = self._evaluate(self.u)
        self.nfev = P
        self.nit = 0
        self.temperature = settings.initial_temperature
        b = int(np.argmin(self.F))
        self.best_u, self.best_F = self.u[b].copy(), float(self.F[b])
        self.reheats = 0
        self._last_reheat = 0
        self.history = {"best": [self.best_F], "mean": [float(np.mean(self.F))],
                        "temperature": [self.temperature], "nfev": [self.nfev]}

    def _to_unit(self, x):
        return (x - self.lower) / (self.upper - self.lower)

    def _to_phys(self, u):
        return self.lower + u * (self.upper - self.lower)

    def _evaluate(self, u):
        return np.asarray(self.func(self._to_phys(u)), dtype=np.float64)

    @property
    def best_x(self) -> np.ndarray:
        return self._to_phys(self.best_u)

    def __iter__(self):
        return self

    def __next__(self) -> tuple[np.ndarray, float]:
        s, rng = self.settings, self.rng
        P, n = self.u.shape
        f = log_fitness(self.F)
        pc = adaptive_probability(f, rng, s.crossover_floor)
        pm = adaptive_probability(f, rng, s.mutation_floor)
        do_cross = rng.random(P) < pc
        do_mut = rng.random(P) < pm
        mates = self.u[tournament(f, rng, P, s.tournament_size)]
        child = np.where(do_cross[:, None], blend_crossover(self.u, mates, rng, s.blend_alpha), self.u)
        L = population_step(self.u, s.mutation_scale, s.mutation_floor_scale)
        child = np.where(do_mut[:, None], correlated_mutation(child, rng, L), child)
        child = reflect_into_box(child)
        changed = np.flatnonzero(do_cross | do_mut)
        F_child = self.F.copy()
        if changed.size:
            F_child[changed] = self._evaluate(child[changed])
            self.nfev += int(changed.size)
        accept = metropolis(self.F, F_child, self.temperature, rng)
        self.u = np.where(accept[:, None], child, self.u)
        self.F = np.where(accept, F_child, self.F)
        b = int(np.argmin(self.F))
        if self.F[b] < self.best_F:
            self.best_u, self.best_F = self.u[b].copy(), float(self.F[b])
        else:
            # elitism: the best seen is never lost. While the worst is far behind (more than
            # elite_gap in log F) a copy of the best also replaces it, which speeds the early
            # descent; near the optimum, where the spread is small, copies would collapse the
            # population's diversity in a flat valley, so the best is only put back if lost.
            w = int(np.argmax(self.F))
            far = np.log(self.F[w]) - np.log(max(self.best_F, 1e-300)) > s.elite_gap
            if self.F[b] > self.best_F or far:
                self.u[w], self.F[w] = self.best_u, self.best_F
        self.temperature *= s.cooling
        self.nit += 1
        if self._stalled(s.reheat_generations, s.reheat_rtol) and self.nit - self._last_reheat >= s.reheat_generations:
            # simulated-annealing reheat: the population has collapsed short of the optimum
            # (a narrow valley of weakly determined parameters); spread it again around the elite
            self.u = reheat_population(self.best_u, P, rng, s.reheat_scale)
            self.F[0] = self.best_F
            self.F[1:] = self._evaluate(self.u[1:])
            self.nfev += P - 1
            self.temperature = max(self.temperature, s.reheat_temperature)
            self.reheats += 1
            self._last_reheat = self.nit
        self.history["best"].append(self.best_F)
        self.history["mean"].append(float(np.mean(self.F)))
        self.history["temperature"].append(self.temperature)
        self.history["nfev"].append(self.nfev)
        return self.best_x, self.best_F

    def _stalled(self, k: int, rtol: float) -> bool:
        best = self.history["best"]
        if len(best) <= k:
            return False
        old = best[-1 - k]
        return (old - best[-1]) <= rtol * abs(old)

    def converged(self) -> bool:
        return self._stalled(self.settings.stop_generations, self.settings.stop_rtol)

    def solve(self, callback: Callable | None = None, target: float | None = None) -> SolverResult:
        """Run generations until the stopping rule, the generation limit, a target objective,
        or a callback that returns True."""
        t0 = time.perf_counter()
        message = f"reached the generation limit ({self.settings.generations})"
        for _ in range(self.settings.generations):
            next(self)
            if callback is not None and callback(self):
                message = "stopped by the callback"
                break
            if target is not None and self.best_F <= target:
                message = f"reached the target objective {target:g}"
                break
            if self.converged():
                message = (f"converged: best objective improved by less than {self.settings.stop_rtol:g} "
                           f"(relative) over {self.settings.stop_generations} generations")
                break
        hist = {k: np.asarray(v) for k, v in self.history.items()}
        return SolverResult(x=self.best_x, fun=self.best_F, nfev=self.nfev, nit=self.nit,
                            message=message, history=hist, wall_s=time.perf_counter() - t0)
