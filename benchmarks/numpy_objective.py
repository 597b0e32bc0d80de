"""A fair, vectorized numpy evaluator of the distance error objective: the baseline of the kernel.

`reference.positions` is a per-sample Python loop (obviously correct, ~60 us per sample) and would
flatter the kernel by four orders of magnitude. These evaluators give numpy the same advantages
the kernel has: the readings' joint transforms M_j(q) (Rz(q) for a revolute joint, Tz(q) for a
prismatic one) are built once per session, the samples are pre-sorted by group, and each
individual only builds its J constant MDH transforms C_j (the paper's Eq. 1). Then

- `matmul` (the baseline the targets use): for each individual, the (N, 4, 4) joint transforms
  A_j = M_j C_j, their batched product A_1 A_2 ... A_J (np.matmul over the sample axis), the tip
  T t, and the centroid objective with np.add.reduceat;
- `vector`: the same per individual, but the transforms are applied to the tip vector from the
  last joint back (N x 4x4-by-4 products instead of 4x4-by-4x4), as the kernel does;
- `batched`: `vector` for the whole population at once (einsum over (P, N)), no Python loop
  over individuals.

All three are checked against Objective.evaluate by the benchmark (to 1e-9 relative).
"""

from __future__ import annotations

import numpy as np

from ccmma_cli.objective import Objective
from ccmma_cli.reference import mdh_closed_form


def mdh_constant(nominal_row, error_row) -> np.ndarray:
    """C = Rz(theta) Tz(d) Tx(l) Rx(alpha) Ry(beta) of the actual parameters (Eq. 1), (4, 4)."""
    return mdh_closed_form(*(nominal_row + error_row))


def mdh_constants_population(nominal: np.ndarray, errors: np.ndarray) -> np.ndarray:
    """(J, 5) nominal, (P, 5J) errors -> (P, J, 4, 4) constant transforms, vectorized."""
    P = errors.shape[0]
    J = nominal.shape[0]
    act = nominal[None, :, :] + errors.reshape(P, J, 5)
    l, d, a, b, th = (act[..., k] for k in range(5))
    ct, st, ca, sa, cb, sb = np.cos(th), np.sin(th), np.cos(a), np.sin(a), np.cos(b), np.sin(b)
    C = np.zeros((P, J, 4, 4))
    C[..., 0, 0] = ct * cb - st * sa * sb
    C[..., 0, 1] = -st * ca
    C[..., 0, 2] = ct * sb + st * sa * cb
    C[..., 0, 3] = l * ct
    C[..., 1, 0] = st * cb + ct * sa * sb
    C[..., 1, 1] = ct * ca
    C[..., 1, 2] = st * sb - ct * sa * cb
    C[..., 1, 3] = l * st
    C[..., 2, 0] = -ca * sb
    C[..., 2, 1] = sa
    C[..., 2, 2] = ca * cb
    C[..., 2, 3] = d
    C[..., 3, 3] = 1.0
    return C


class NumpyObjective:
    """The same F as Objective.evaluate, in vectorized numpy (see the module doc)."""

    def __init__(self, objective: Objective):
        self.objective = objective
        arm = objective.arm
        d = objective.design
        self.design = d
        self.nominal = np.asarray(arm.nominal, dtype=np.float64)
        self.J = arm.n_joints
        q = np.asarray(objective.readings, dtype=np.float64)[d.order]   # sorted by group
        N = q.shape[0]
        M = np.zeros((self.J, N, 4, 4))
        M[:, :, np.arange(4), np.arange(4)] = 1.0
        for j in range(self.J):
            if arm.revolute[j]:
                c, s = np.cos(q[:, j]), np.sin(q[:, j])
                M[j, :, 0, 0] = c
                M[j, :, 0, 1] = -s
                M[j, :, 1, 0] = s
                M[j, :, 1, 1] = c
            else:
                M[j, :, 2, 3] = q[:, j]
        self.M = M                                                       # (J, N, 4, 4)
        self.tip = np.append(np.asarray(arm.tool_mm, dtype=np.float64), 1.0)
        self.starts = d.group_start[:-1]
        self.counts = d.group_count.astype(np.float64)
        self.labels_sorted = np.repeat(np.arange(d.n_groups), d.group_count)
        self.sqrt_w = np.sqrt(d.pair_weight)

    # -------------------------------------------------------------- the centroid objective

    def _objective(self, pos: np.ndarray) -> float:
        """pos (N, 3) sorted by group -> F (centroid form, MODEL.md §4)."""
        d = self.design
        cents = np.add.reduceat(pos, self.starts, axis=0) / self.counts[:, None]
        dev = pos - cents[self.labels_sorted]
        ell = np.linalg.norm(cents[d.pair_a] - cents[d.pair_b], axis=1) - d.pair_dist_mm
        return float(np.einsum("ij,ij->", dev, dev) + np.dot(d.pair_weight, ell * ell))

    def _objective_population(self, pos: np.ndarray) -> np.ndarray:
        """pos (P, N, 3) sorted by group -> (P,)."""
        d = self.design
        cents = np.add.reduceat(pos, self.starts, axis=1) / self.counts[None, :, None]
        dev = pos - cents[:, self.labels_sorted]
        ell = np.linalg.norm(cents[:, d.pair_a] - cents[:, d.pair_b], axis=2) - d.pair_dist_mm
        return np.einsum("pij,pij->p", dev, dev) + (ell * ell) @ d.pair_weight

    # -------------------------------------------------------------- three evaluators

    def positions_matmul(self, e: np.ndarray) -> np.ndarray:
        """One individual (5J,): (N, 3) sorted positions by the product of (N, 4, 4) transforms."""
        e = e.reshape(self.J, 5)
        T = self.M[0] @ mdh_constant(self.nominal[0], e[0])
        for j in range(1, self.J):
            T = T @ (self.M[j] @ mdh_constant(self.nominal[j], e[j]))
        return T[:, :3, :] @ self.tip

    def positions_vector(self, e: np.ndarray) -> np.ndarray:
        """One individual (5J,): (N, 3) sorted positions, transforms applied to the tip vector."""
        e = e.reshape(self.J, 5)
        v = mdh_constant(self.nominal[-1], e[-1]) @ self.tip          # (4,)
        v = np.einsum("nij,j->ni", self.M[-1], v)                      # (N, 4)
        for j in range(self.J - 2, -1, -1):
            v = v @ mdh_constant(self.nominal[j], e[j]).T
            v = np.einsum("nij,nj->ni", self.M[j], v)
        return v[:, :3]

    def evaluate_matmul(self, pop: np.ndarray) -> np.ndarray:
        pop = np.atleast_2d(np.asarray(pop, dtype=np.float64))
        return np.array([self._objective(self.positions_matmul(e)) for e in pop])

    def evaluate_vector(self, pop: np.ndarray) -> np.ndarray:
        pop = np.atleast_2d(np.asarray(pop, dtype=np.float64))
        return np.array([self._objective(self.positions_vector(e)) for e in pop])

    def evaluate_batched(self, pop: np.ndarray) -> np.ndarray:
        pop = np.atleast_2d(np.asarray(pop, dtype=np.float64))
        C = mdh_constants_population(self.nominal, pop)                # (P, J, 4, 4)
        v = C[:, -1] @ self.tip                                        # (P, 4)
        v = np.einsum("nij,pj->pni", self.M[-1], v)                    # (P, N, 4)
        for j in range(self.J - 2, -1, -1):
            v = np.einsum("pij,pnj->pni", C[:, j], v)
            v = np.einsum("nij,pnj->pni", self.M[j], v)
        return self._objective_population(np.ascontiguousarray(v[..., :3]))

    evaluators = ("matmul", "vector", "batched")

    def evaluator(self, name: str):
        return getattr(self, f"evaluate_{name}")
