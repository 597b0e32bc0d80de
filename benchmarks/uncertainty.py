"""Section 5: the stated uncertainty's Monte Carlo (issue 18): M = 10,000 draws x N = 500 points
of `measure --uncertainty` (uncertainty.point_uncertainty on the Table 2 session's readings, a
calibration of it), target <= 0.5 s; and, untargeted, the lengths of the same session
(uncertainty.length_uncertainty, 45 rows). Times are medians of several runs with min and max, on
all numba threads and on one; both sources of reading noise are timed (reading_u in the arm
config, and the fallback residual scatter)."""

from __future__ import annotations

import numba

from benchmarks.common import TABLE2_SESSION, mmm, table, target, time_calls
from ccmma_cli import uncertainty as unc
from ccmma_cli.arm import arm_from_dict, load_arm
from ccmma_cli.calibration import calibrate
from ccmma_cli.result import CalibrationModel, build_document
from ccmma_cli.session import read_session
from ccmma_cli.settings import load_optimizer

M, N = 10_000, 500
TARGET_S = 0.5


def _models():
    arm = load_arm("ccmma-4dof")
    session = read_session(TABLE2_SESSION)
    cal = calibrate(arm, session, load_optimizer(None), seed=1)
    doc = build_document(cal, session, session.sha256)
    scatter = CalibrationModel(arm=arm, errors=cal.errors, document=doc, source=str(TABLE2_SESSION))
    arm_doc = arm.to_dict()
    for jd, u in zip(arm_doc["joints"], (0.005, 1.5e-5, 1.5e-5, 1.5e-5), strict=True):
        jd["reading_u"] = u
    with_u = CalibrationModel(arm=arm_from_dict(arm_doc), errors=cal.errors, document=doc, source="reading_u")
    return session, scatter, with_u


def run(quick: bool) -> dict:
    repeats = 3 if quick else 7
    session, scatter, with_u = _models()
    q = session.readings[:N]
    threads = numba.get_num_threads()
    out: dict = {"M": M, "N": N, "threads": threads, "configs": {}}
    for name, model in (("reading_u", with_u), ("residual scatter", scatter)):
        for nt in sorted({threads, 1}, reverse=True):
            numba.set_num_threads(nt)
            try:
                t = time_calls(lambda model=model: unc.point_uncertainty(model, q, draws=M, seed=0), repeats)
            finally:
                numba.set_num_threads(threads)
            out["configs"][f"points, {name}, {nt} thread(s)"] = t
    t = time_calls(lambda: unc.length_uncertainty(scatter, session, draws=M, seed=0), repeats)
    out["configs"][f"lengths of the session (45 rows, {session.n_samples} samples), {threads} thread(s)"] = t
    best = out["configs"][f"points, reading_u, {threads} thread(s)"]["median"]
    fallback = out["configs"][f"points, residual scatter, {threads} thread(s)"]["median"]
    worst = max(best, fallback)
    out["targets"] = {"mc_points_10000x500": target(
        f"measure --uncertainty: {M:,} draws x {N} points <= {TARGET_S} s (median, all threads, the slower "
        "of the two noise sources)", worst, worst <= TARGET_S, unit="s")}
    return out


def render(res: dict) -> str:
    rows = [[k, mmm(v, 1e3)] for k, v in res["configs"].items()]
    return table(f"5. stated uncertainty, Monte Carlo M={res['M']:,} (median [min, max])",
                 ["configuration", "ms per call"], rows)
