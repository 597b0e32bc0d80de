"""The distance error model (MODEL.md §4) and the reported statistics (§6).

An `Objective` is built once per (arm, session): it sorts the samples by hole group, computes
the readings' sin/cos, lists the hole pairs of every placement with their certified distances
and weights, and keeps scratch arrays for the kernel. Evaluating a population of error vectors
is then one kernel call.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ccmma_cli import _kernels
from ccmma_cli.arm import ArmModel
from ccmma_cli.errors import CalibrationError
from ccmma_cli.kinematics import as_population, joint_types, positions_population, reading_trig

BLOCK = 128  # samples pushed through the chain together in the kernel (measured: 64-128 best)


@dataclass(frozen=True, eq=False)
class Design:
    """Which samples belong together and which distances are known.

    A group is one hole of one placement. Samples are processed in `order` (sorted by group);
    group g holds sorted samples group_start[g] .. group_start[g+1]-1."""

    order: np.ndarray            # (N,) original index of each sorted sample
    labels: np.ndarray           # (N,) group of each sample, original order
    group_start: np.ndarray      # (G+1,)
    group_placement: np.ndarray  # (G,)
    group_hole: np.ndarray       # (G,)
    group_count: np.ndarray      # (G,)
    pair_a: np.ndarray           # (K,) group indices, same placement, a < b
    pair_b: np.ndarray           # (K,)
    pair_dist_mm: np.ndarray     # (K,) certified distance between the two holes
    pair_weight: np.ndarray      # (K,) n_a n_b / (n_a + n_b)

    @property
    def n_groups(self) -> int:
        return int(self.group_count.shape[0])

    @property
    def n_pairs(self) -> int:
        return int(self.pair_a.shape[0])

    @property
    def n_placements(self) -> int:
        return int(np.unique(self.group_placement).shape[0])


def make_design(hole, placement, board_positions_mm) -> Design:
    hole = np.asarray(hole, dtype=np.int64)
    placement = np.asarray(placement, dtype=np.int64)
    board = np.asarray(board_positions_mm, dtype=np.float64)
    order = np.lexsort((np.arange(hole.shape[0]), hole, placement))
    keys = np.stack([placement, hole], axis=1)
    uniq, labels, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    labels = labels.ravel()
    if np.any(counts < 2):
        g = int(np.argmin(counts))
        raise CalibrationError(f"placement {uniq[g, 0]} hole {uniq[g, 1]} has {counts[g]} sample; "
                               "a hole needs at least 2 (3 or more to say anything)", field="/hole")
    start = np.zeros(len(uniq) + 1, dtype=np.int64)
    start[1:] = np.cumsum(counts)
    pa, pb, dist, w = [], [], [], []
    for a in range(len(uniq)):
        for b in range(a + 1, len(uniq)):
            if uniq[a, 0] != uniq[b, 0]:
                continue  # distances are only known within one placement
            pa.append(a)
            pb.append(b)
            dist.append(float(np.linalg.norm(board[uniq[a, 1]] - board[uniq[b, 1]])))
            w.append(counts[a] * counts[b] / (counts[a] + counts[b]))
    return Design(order=order, labels=labels, group_start=start,
                  group_placement=uniq[:, 0].copy(), group_hole=uniq[:, 1].copy(),
                  group_count=counts.astype(np.int64),
                  pair_a=np.array(pa, dtype=np.int64), pair_b=np.array(pb, dtype=np.int64),
                  pair_dist_mm=np.array(dist, dtype=np.float64),
                  pair_weight=np.array(w, dtype=np.float64))


@dataclass(frozen=True)
class Summary:
    """max, mean, population std (ddof = 0) and count of a set of errors, mm."""

    max_mm: float
    mean_mm: float
    std_mm: float
    count: int

    @classmethod
    def of(cls, values) -> Summary:
        v = np.abs(np.asarray(values, dtype=np.float64))
        if v.size == 0:
            return cls(float("nan"), float("nan"), float("nan"), 0)
        return cls(float(v.max()), float(v.mean()), float(v.std()), int(v.size))

    def to_dict(self) -> dict:
        return {"max": self.max_mm, "mean": self.mean_mm, "std": self.std_mm, "count": self.count}


@dataclass(frozen=True, eq=False)
class ErrorStats:
    """MODEL.md §6 for one parameter vector: position errors |p_r - c_gh| per sample (original
    order) and signed length errors |c_a - c_b| - D_ab per hole pair."""

    position: Summary
    length: Summary
    position_errors_mm: np.ndarray   # (N,)
    length_errors_mm: np.ndarray     # (K,) signed
    positions_mm: np.ndarray         # (N, 3)
    centroids_mm: np.ndarray         # (G, 3)
    objective: float

    def to_dict(self) -> dict:
        return {"position": self.position.to_dict(), "length": self.length.to_dict()}


class Objective:
    """F(E) = sum_r |p_r - c_gh|^2 + sum_ab w_ab (|c_a - c_b| - D_ab)^2 for error vectors E of
    length 5J (flat, `arm.parameter_names` order)."""

    def __init__(self, arm: ArmModel, readings, hole, placement, board_positions_mm):
        self.arm = arm
        self.design = make_design(hole, placement, board_positions_mm)
        readings = np.asarray(readings, dtype=np.float64)
        self.readings = readings
        self.n_samples = int(readings.shape[0])
        # joint-major (J, 2, N) in group order: one joint's values contiguous over samples
        self._trig_t = np.ascontiguousarray(reading_trig(arm, readings)[self.design.order].transpose(1, 2, 0))
        self._jtype = joint_types(arm)
        self._nominal = np.ascontiguousarray(arm.nominal.ravel())
        self._tool = np.ascontiguousarray(arm.tool_mm, dtype=np.float64)
        self._scratch: dict[int, tuple[np.ndarray, ...]] = {}
        self.n_params = 5 * arm.n_joints

    @classmethod
    def from_session(cls, arm: ArmModel, session) -> Objective:
        return cls(arm, session.readings, session.hole, session.placement, session.board_positions_mm)

    @property
    def n_residuals(self) -> int:
        return 3 * self.n_samples + self.design.n_pairs

    def _buffers(self, P: int):
        buf = self._scratch.get(P)
        if buf is None:
            J, G = self.arm.n_joints, self.design.n_groups
            buf = (np.empty((P, J, 12)), np.empty((P, G, 3)), np.empty((P, 3, BLOCK)), np.empty(P))
            self._scratch = {P: buf}  # keep one size: populations are evaluated at one P
        return buf

    def evaluate(self, errors) -> np.ndarray:
        """(P, 5J) error vectors -> (P,) objective values (a fresh array)."""
        pop = as_population(self.arm, errors)
        consts, cents, block, out = self._buffers(pop.shape[0])
        d = self.design
        _kernels.objective_population(self._trig_t, self._jtype, self._nominal, pop, self._tool,
                                      d.group_start, d.pair_a, d.pair_b, d.pair_dist_mm,
                                      d.pair_weight, consts, cents, block, out)
        return out.copy()

    def positions(self, errors) -> np.ndarray:
        """(P, 5J) -> (P, N, 3) probe positions in the original sample order."""
        return positions_population(self.arm, self.readings, errors)

    def residuals_from_positions(self, pos: np.ndarray) -> np.ndarray:
        """(P, N, 3) positions -> (P, 3N + K) residuals [e_r (x, y, z per sample, original
        order), sqrt(w_ab) * l_ab]. Their squares sum to F."""
        d = self.design
        srt = pos[:, d.order, :]
        sums = np.add.reduceat(srt, d.group_start[:-1], axis=1)
        cents = sums / d.group_count[None, :, None]
        e = pos - cents[:, d.labels, :]
        ell = np.linalg.norm(cents[:, d.pair_a] - cents[:, d.pair_b], axis=2) - d.pair_dist_mm
        return np.concatenate([e.reshape(pos.shape[0], -1), np.sqrt(d.pair_weight) * ell], axis=1)

    def residuals(self, errors) -> np.ndarray:
        """(P, 5J) error vectors -> (P, 3N + K) residuals."""
        return self.residuals_from_positions(self.positions(errors))

    def stats(self, errors) -> ErrorStats:
        """The statistics of MODEL.md §6 for one error vector (5J,) or table (J, 5)."""
        pop = as_population(self.arm, errors)
        if pop.shape[0] != 1:
            raise ValueError("stats() takes one error vector")
        pos = self.positions(pop)[0]
        d = self.design
        cents = np.add.reduceat(pos[d.order], d.group_start[:-1], axis=0) / d.group_count[:, None]
        pos_err = np.linalg.norm(pos - cents[d.labels], axis=1)
        ell = np.linalg.norm(cents[d.pair_a] - cents[d.pair_b], axis=1) - d.pair_dist_mm
        F = float(np.sum(pos_err ** 2) + np.sum(d.pair_weight * ell ** 2))
        return ErrorStats(position=Summary.of(pos_err), length=Summary.of(ell),
                          position_errors_mm=pos_err, length_errors_mm=ell, positions_mm=pos,
                          centroids_mm=cents, objective=F)
