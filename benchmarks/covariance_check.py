"""One-off check of the sandwich covariance that the stated uncertainty draws from (issue 18,
docs/METROLOGY.md): over simulated sessions (the paper's arm, random true errors, the paper's
board, 20 poses per hole), each fit by LM over the identified set from the truth, the Mahalanobis
distance of the estimate from the same fit on the noise-free session, and the spread of each
standardised deviation. Not timed and not part of `make bench`.

    .venv/bin/python benchmarks/covariance_check.py [FIRST_SEED LAST_SEED_EXCLUSIVE]   (default 100 140)
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from ccmma_cli import identify  # noqa: E402
from ccmma_cli.arm import load_arm  # noqa: E402
from ccmma_cli.objective import Objective  # noqa: E402
from ccmma_cli.simulate import NoiseModel, Placement, error_table, simulate_session  # noqa: E402


def main(first: int = 100, last: int = 140) -> None:
    arm = load_arm("ccmma-4dof")
    placement = Placement(700, -450, 0, 90)
    z, mahalanobis, free = [], [], None
    for seed in range(first, last):
        truth = error_table("random", arm, np.random.default_rng(seed))
        noisy = Objective.from_session(arm, simulate_session(arm, truth, [placement], poses_per_hole=20, seed=seed)[0])
        clean = Objective.from_session(arm, simulate_session(arm, truth, [placement], poses_per_hole=20, seed=seed,
                                                             noise=NoiseModel(0.0, 0.0, 0.0))[0])
        free = identify.analyse(clean, truth.ravel(), 0.01).free_index

        def fit(obj, x0, free=free):
            def res(x):
                e = x0.copy()
                e[free] = x
                return obj.residuals(e[None])[0]
            e = x0.copy()
            e[free] = least_squares(res, x0[free], method="lm", x_scale="jac", xtol=1e-15, ftol=1e-15).x
            return e

        start = np.zeros(truth.size)
        start[free] = truth.ravel()[free]
        reference = fit(clean, start)
        estimate = fit(noisy, reference)
        sigma, _, cov = identify.uncertainty(noisy, estimate, free)
        d = (estimate - reference)[free]
        z.append(d / sigma)
        mahalanobis.append(float(d @ np.linalg.solve(cov, d)))
    names = [arm.parameter_names[k] for k in free]
    print(f"{last - first} sessions, {len(names)} identified ({', '.join(names)})")
    print(f"mean Mahalanobis distance {np.mean(mahalanobis):.2f} (expected {len(names)})")
    print("std of (estimate - reference) / sigma:", dict(zip(names, np.round(np.std(z, axis=0, ddof=1), 3).tolist(),
                                                              strict=True)))


if __name__ == "__main__":
    main(*map(int, sys.argv[1:3]))
