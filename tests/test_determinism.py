"""Bit-for-bit determinism of the objective kernel whatever the heap looks like.

The polish's last evaluation of a suite run could differ by ~1e-14 relative between identical
runs in one process (docs/DESIGN.md, "Threads"): LLVM guards each vectorized loop of the kernel
with a runtime check that its arrays do not overlap, and its ranges are conservative, so a
scratch array allocated just after the session's readings sent some blocks down the scalar
loop; with reassociation allowed there, that loop summed in another order. Whether numpy put
the scratch there depended on the process's allocation history. These tests place the scratch
right after (and right before) the readings on purpose and compare bytes with an ordinary
allocation, near the solution, where F is smallest and the last bits show.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from ccmma_cli import _kernels
from ccmma_cli.arm import load_arm
from ccmma_cli.objective import BLOCK, Objective
from ccmma_cli.session import read_session, read_truth
from ccmma_cli.simulate import Placement, error_table, simulate_session

SESSION = Path(__file__).resolve().parents[1] / "sample_sessions" / "paper-table2.h5"
GAPS = list(range(0, 24)) + [31, 32, 33, 64, 100, 127, 128, 129, 200]   # float64 slots between


def _zeros_session(seed: int, placements):
    """A 4-axis session with encoder zero offsets up to 2.6 rad, drawn the way the benchmark
    suite draws its 4axis-zeros problems (where the difference was found), and its true errors."""
    arm = load_arm("ccmma-4dof")
    rng = np.random.default_rng(1000 + seed)
    errors = error_table("random", arm, rng)
    ranges = arm.ranges.copy()
    ranges[arm.revolute] = (-math.pi, math.pi)
    arm = dataclasses.replace(arm, ranges=ranges)
    errors[arm.revolute, 4] += rng.uniform(-2.6, 2.6, size=int(arm.revolute.sum()))
    session, _ = simulate_session(arm, errors, placements, poses_per_hole=30 if len(placements) == 1 else 20,
                                  seed=2000 + seed)
    return arm, session, errors.ravel()


def _case(name: str):
    if name == "table2":
        session = read_session(SESSION)
        arm = load_arm("ccmma-4dof")
        truth = np.asarray(read_truth(SESSION).errors, dtype=np.float64).ravel()
    elif name == "zeros-1p":
        arm, session, truth = _zeros_session(12, [Placement(700, -450, 0, 90)])
    else:
        arm, session, truth = _zeros_session(1, [Placement(700, -450, 0, 90), Placement(700, -450, -200, 90, 20)])
    rng = np.random.default_rng(7)
    pop = truth[None, :] + rng.normal(0.0, 1e-7, (3, truth.size))   # near the floor: F small
    pop[0] = truth
    return arm, session, Objective.from_session(arm, session), pop


CASES = ("zeros-1p", "zeros-2p", "table2")


@pytest.fixture(scope="module", params=CASES)
def case(request):
    return _case(request.param)


def _evaluate(obj: Objective, pop: np.ndarray, trig_t: np.ndarray, block: np.ndarray) -> np.ndarray:
    d = obj.design
    P = pop.shape[0]
    out = np.empty(P)
    _kernels.objective_population(trig_t, obj._jtype, obj._nominal, pop, obj._tool, obj._lscale, obj._lon,
                                  d.group_start, d.pair_a, d.pair_b, d.pair_dist_mm, d.pair_weight,
                                  np.empty((P, obj.arm.n_joints, 12)), np.empty((P, d.n_groups, 3)), block, out)
    return out


@pytest.mark.parametrize("P", [1, 3])
def test_objective_independent_of_scratch_placement(case, P):
    _, _, obj, pop = case
    pop = np.ascontiguousarray(pop[:P])
    ref = obj.evaluate(pop)
    T = obj._trig_t
    n_block = P * 3 * BLOCK
    differ = []
    for gap in GAPS:
        for scratch_first in (False, True):
            raw = np.empty(T.size + gap + n_block)
            if scratch_first:
                block = raw[:n_block].reshape(P, 3, BLOCK)
                trig = raw[n_block + gap:].reshape(T.shape)
            else:
                trig = raw[:T.size].reshape(T.shape)
                block = raw[T.size + gap:].reshape(P, 3, BLOCK)
            trig[...] = T
            out = _evaluate(obj, pop, trig, block)
            if out.tobytes() != ref.tobytes():
                differ.append((gap, scratch_first, float(np.max(np.abs(out - ref) / ref))))
    assert not differ, f"F depends on where the scratch lies (gap, scratch first, max rel): {differ}"


def test_objective_repeated_in_fresh_objectives(case):
    """Fresh objectives (fresh readings and scratch, wherever the heap puts them) and other
    population sizes in between: the same bytes every time."""
    arm, session, obj, pop = case
    ref = obj.evaluate(pop[:1]).tobytes()
    rng = np.random.default_rng(3)
    for _ in range(12):
        junk = [np.empty(int(k)) for k in rng.integers(1, 6000, size=8)]   # shuffle the heap
        fresh = Objective.from_session(arm, session)
        fresh.evaluate(np.repeat(pop[:1], int(rng.integers(2, 40)), axis=0))
        assert fresh.evaluate(pop[:1]).tobytes() == ref
        del junk
