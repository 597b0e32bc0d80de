"""The kernels' compile-time structure (docs/DESIGN.md, "Start-up time"): the kernels over pieces
and samples run on Python threads (`_kernels._on_threads`) with results that do not depend on
the thread count or the split, and no kernel is compiled twice for one run's calls."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numba
import numpy as np
import pytest

from ccmma_cli import _kernels
from ccmma_cli.arm import load_arm
from ccmma_cli.objective import Objective
from ccmma_cli.session import read_session

SAMPLES = Path(__file__).resolve().parent.parent / "sample_sessions"


def _large_objective(n: int) -> Objective:
    """The Table 2 session's samples repeated to n, each moved a little, with length factors on
    every other joint and the tool: above the kernels' *_THREAD_SAMPLES."""
    s = read_session(SAMPLES / "paper-table2.h5")
    arm = load_arm(s.arm_name)
    r = -(-n // s.readings.shape[0])
    rng = np.random.default_rng(3)
    readings = np.tile(s.readings, (r, 1))[:n] + 1e-4 * rng.standard_normal((n, s.readings.shape[1]))
    obj = Objective(arm, readings, np.tile(s.hole, r)[:n], np.tile(s.placement, r)[:n], s.design_board, None)
    J = arm.n_joints
    obj._lscale = 1.0 + 1e-4 * rng.standard_normal((J + 1, n))
    obj._lon = np.array([(j + 1) % 2 for j in range(J)] + [1], dtype=np.int64)
    return obj


def _outputs(obj: Objective, e: np.ndarray) -> list[np.ndarray]:
    obj._summary_cache = []
    P = obj.n_params
    js = obj.jacobian_summary(e, np.arange(P), np.full(P, 1e-3))
    st = obj.stats(e)
    trig = np.empty_like(obj._trig_t)
    _kernels.trig_joint_major(obj.readings, np.ascontiguousarray(obj.design.order, dtype=np.int64), obj._jtype,
                              trig)
    return [js.R, js.move_sq, js.centroids, st.positions_mm, st.position_errors_mm, trig]


@pytest.mark.skipif(numba.config.NUMBA_NUM_THREADS < 2, reason="needs two numba threads")
def test_threaded_kernels_do_not_depend_on_the_threads():
    n = max(_kernels.JACOBIAN_THREAD_SAMPLES, _kernels.POSITIONS_THREAD_SAMPLES, _kernels.TRIG_THREAD_SAMPLES) + 1234
    obj = _large_objective(n)
    e = 1e-3 * np.random.default_rng(4).standard_normal(obj.n_params)
    before = numba.get_num_threads()
    try:
        runs = []
        for threads in (1, 2, min(3, numba.config.NUMBA_NUM_THREADS)):
            numba.set_num_threads(threads)
            runs.append(_outputs(obj, e))
    finally:
        numba.set_num_threads(before)
    assert np.array_equal(runs[0][5], obj._trig_t)
    for other in runs[1:]:
        for a, b in zip(runs[0], other, strict=True):
            assert a.tobytes() == b.tobytes()


@pytest.mark.skipif(numba.config.NUMBA_NUM_THREADS < 2, reason="needs two numba threads")
def test_on_threads_gives_the_next_range_to_whichever_thread_is_free():
    """A thread held up on one range (page faults, a slower vCPU) does not hold up the others:
    the rest of the ranges go to the thread that is free, not half to each."""
    ran: dict[str, list[int]] = {}

    def kernel(i0, i1):
        if i0 == 0:
            time.sleep(0.5)
        ran.setdefault(threading.current_thread().name, []).append(i0)

    before = numba.get_num_threads()
    try:
        numba.set_num_threads(2)
        _kernels._on_threads(kernel, (), np.array([0, 64_000]), 1, split_items=False)
    finally:
        numba.set_num_threads(before)
    assert len(ran) == 2
    slow = next(name for name, starts in ran.items() if 0 in starts)
    fast = next(name for name in ran if name != slow)
    assert sorted(ran[slow] + ran[fast]) == sorted(set(ran[slow] + ran[fast]))
    assert len(ran[fast]) >= 2 * _kernels.CHUNKS_PER_THREAD - 2   # all but the slow one's range(s)


@pytest.mark.skipif(numba.config.NUMBA_NUM_THREADS < 2, reason="needs two numba threads")
def test_on_threads_stops_every_thread_on_an_error_and_keeps_ctrl_c():
    """A thread's error stops the others after their current range (not all 64 ranges run), and
    an interrupt in the calling thread is what goes up even when a thread also failed."""
    main = threading.current_thread()
    ran = []

    def kernel(what, i0, i1):
        time.sleep(0.005)
        ran.append(i0)
        if threading.current_thread() is not main:
            raise ValueError("from a thread")
        if what == "interrupt":
            time.sleep(0.05)     # the thread has failed by now
            raise KeyboardInterrupt

    before = numba.get_num_threads()
    try:
        numba.set_num_threads(2)
        with pytest.raises(ValueError, match="from a thread"):
            _kernels._on_threads(kernel, ("ok",), np.array([0, 64_000]), 1, split_items=False)
        assert len(ran) < 10
        with pytest.raises(KeyboardInterrupt):
            _kernels._on_threads(kernel, ("interrupt",), np.array([0, 64_000]), 1, split_items=False)
    finally:
        numba.set_num_threads(before)


def test_on_threads_covers_every_item_once_and_reraises():
    start = np.array([0, 5, 5, 9000, 9001, 20000, 30000], dtype=np.int64)
    seen = []

    def kernel(tag, i0, i1):
        seen.extend(range(i0, i1))
        if tag == "fail" and i0 <= 4 < i1:
            raise ValueError("from a thread")

    before = numba.get_num_threads()
    try:
        numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
        _kernels._on_threads(kernel, ("ok",), start, 1)
        assert sorted(seen) == list(range(start.size - 1))
        seen.clear()
        _kernels._on_threads(kernel, ("ok",), np.array([7, 20007]), 1, split_items=False)
        assert sorted(seen) == list(range(7, 20007))
        with pytest.raises(ValueError, match="from a thread"):
            _kernels._on_threads(kernel, ("fail",), start, 1)
    finally:
        numba.set_num_threads(before)


_ONE_BUILD = """
import json, numpy as np
from ccmma_cli import _kernels
from ccmma_cli.arm import load_arm
from ccmma_cli.objective import Objective
from ccmma_cli.session import read_session
s = read_session(%r)
obj = Objective.from_session(load_arm(s.arm_name), s)
P = obj.n_params
F = obj.evaluate(1e-3 * np.random.default_rng(5).standard_normal((40, P)))
obj.jacobian_summary(np.zeros(P), np.arange(P), np.full(P, 1e-3))
obj.stats(np.zeros(P))
names = ("_joint_constants_at", "objective_population", "_chain_block", "_jacobian_pieces", "_positions_pieces",
         "_position_errors", "_trig_joint_major", "qr_merge")
print(json.dumps({n: len(getattr(_kernels, n).signatures) for n in names}))
print(F.tobytes().hex())
"""


def test_one_build_per_kernel_and_the_same_results_from_the_cache(tmp_path):
    """Each kernel of a calibration's calls is compiled for one signature: a second build (the
    prange index's int64 and uint64, a literal argument) costs its compile time again in the
    first run after install. A fresh process with an empty numba cache (from the cache, the
    callees of a kernel are not loaded at all)."""
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path))
    r = subprocess.run([sys.executable, "-c", _ONE_BUILD % str(SAMPLES / "paper-table2.h5")], env=env,
                       capture_output=True, text=True, timeout=600, cwd=SAMPLES.parent)
    assert r.returncode == 0, r.stderr[-2000:]
    builds = json.loads(r.stdout.strip().splitlines()[-2])
    assert builds == {n: 1 for n in builds}
    # the same F from the kernels this process compiled and from those a later process loads
    # from the cache it wrote (the objective's fastmath flags: _kernels.OBJECTIVE_FASTMATH)
    again = subprocess.run([sys.executable, "-c", _ONE_BUILD % str(SAMPLES / "paper-table2.h5")], env=env,
                           capture_output=True, text=True, timeout=600, cwd=SAMPLES.parent)
    assert again.returncode == 0, again.stderr[-2000:]
    assert again.stdout.strip().splitlines()[-1] == r.stdout.strip().splitlines()[-1]
