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
from ccmma_cli.design import ErrorStats, Summary, make_design
from ccmma_cli.kinematics import as_population, joint_types, positions_population, reading_trig_t
from ccmma_cli.thermal import Scales

BLOCK = 128  # samples pushed through the chain together in the kernel (measured: 64-128 best)
PIECE = 4096  # samples of one group per parallel work item of the Jacobian kernels (fixed partition)
SEARCH_SAMPLES = 20_000  # the global search of a larger session runs on a stratified subset (DESIGN.md, Scale)


@dataclass(frozen=True, eq=False)
class JacobianSummary:
    """What the Jacobian-type algorithms need from the (3N + K) x nc central-difference Jacobian
    of the residuals at one point, accumulated block by block without ever holding it.

    For every placement q, R[q] (c, c) is the R factor of that placement's sample rows
    [omega x e_r (n_nuis columns) | d e_r / d E (nc) | e_r (1 if with_resid)]: the rows of
    different placements are disjoint, so Q_q R[q] is that row block of the matrix and any
    orthogonal-invariant quantity (column norms, Gram matrix, QR, SVD, least squares,
    projections) of the full matrix can be computed from the stacked small factors plus the
    K length rows J_l / r_l. Parameter units (mm, rad); no column scaling."""

    columns: np.ndarray    # (nc,) indices into the 5J vector
    steps: np.ndarray      # (nc,) central-difference steps h
    R: np.ndarray          # (placements, c, c)
    n_nuis: int            # 0 or 3
    with_resid: bool
    J_l: np.ndarray        # (K, nc) Jacobian of the length residuals sqrt(w) l
    r_l: np.ndarray        # (K,) length residuals at the point
    centroids: np.ndarray  # (G, 3) at the point
    move_sq: np.ndarray    # (nc,) sum over samples of |d p_r / d E_k|^2

    @property
    def e_rows(self) -> np.ndarray:
        """(placements * c, nc) surrogate of the sample rows of the Jacobian."""
        a = self.n_nuis
        return self.R[:, :, a:a + self.columns.size].reshape(-1, self.columns.size)

    @property
    def resid_rows(self) -> np.ndarray:
        """(placements * c,) surrogate of the sample residuals e_r (same basis as e_rows)."""
        if not self.with_resid:
            raise ValueError("accumulated without the residual column")
        return self.R[:, :, -1].reshape(-1)

    def select(self, index) -> JacobianSummary:
        """The summary of a subset of its columns (positions in `columns`)."""
        index = np.asarray(index, dtype=np.int64)
        a = self.n_nuis
        keep = np.concatenate([np.arange(a), a + index,
                               [self.R.shape[2] - 1] if self.with_resid else np.zeros(0, np.int64)])
        return JacobianSummary(columns=self.columns[index], steps=self.steps[index],
                               R=np.ascontiguousarray(self.R[:, :, keep]), n_nuis=a,
                               with_resid=self.with_resid, J_l=self.J_l[:, index], r_l=self.r_l,
                               centroids=self.centroids, move_sq=self.move_sq[index])


class Objective:
    """F(E) = sum_r |p_r - c_gh|^2 + sum_ab w_ab (|c_a - c_b| - D_ab)^2 for error vectors E of
    length 5J (flat, `arm.parameter_names` order)."""

    def __init__(self, arm: ArmModel, readings, hole, placement, board_positions_mm, scales: Scales | None = None):
        """`scales`: the temperatures' length factors (thermal.Scales; None: nothing corrected).
        The certified distances are scaled here, the arm's lengths per sample in the kernels, so
        that the errors are those of the arm at 20 °C."""
        self.arm = arm
        self.scales = Scales.off() if scales is None else scales
        self.design = make_design(hole, placement, self.scales.boards(placement, board_positions_mm))
        self._hole = np.asarray(hole)
        self._placement = np.asarray(placement)
        self._board = board_positions_mm
        readings = np.asarray(readings, dtype=np.float64)
        self.readings = readings
        self.n_samples = int(readings.shape[0])
        # joint-major (J, 2, N) in group order: one joint's values contiguous over samples
        self._trig_t = reading_trig_t(arm, readings, self.design.order)
        self._lscale, self._lon = self.scales.kernel_rows(arm.n_joints, self.design.order)
        self._jtype = joint_types(arm)
        self._nominal = np.ascontiguousarray(arm.nominal.ravel())
        self._tool = np.ascontiguousarray(arm.tool_mm, dtype=np.float64)
        self._scratch: dict[int, tuple[np.ndarray, ...]] = {}
        self.n_params = 5 * arm.n_joints
        self._pieces()
        self._summary_cache: list = []

    def _pieces(self) -> None:
        """The fixed partition of the sorted samples into pieces of one group, <= PIECE each."""
        d = self.design
        n_per = -(-d.group_count // PIECE)                     # ceil, >= 1 (groups have >= 2)
        piece_group = np.repeat(np.arange(d.n_groups), n_per)
        first = np.repeat(np.cumsum(n_per) - n_per, n_per)
        k = np.arange(piece_group.size) - first                # piece index within its group
        start = d.group_start[piece_group] + (k * d.group_count[piece_group]) // n_per[piece_group]
        self._piece_start = np.append(start, d.group_start[-1]).astype(np.int64)
        self._piece_group = piece_group.astype(np.int64)
        self._group_first_piece = (np.cumsum(n_per) - n_per).astype(np.int64)
        _, place = np.unique(d.group_placement, return_inverse=True)
        self._group_place = place.ravel().astype(np.int64)
        self._n_places = int(place.max()) + 1 if place.size else 0
        self._piece_place = self._group_place[piece_group]

    @classmethod
    def from_session(cls, arm: ArmModel, session, thermal: bool = True) -> Objective:
        """The objective of a session; with `thermal`, its temperatures are applied."""
        scales = Scales.of(arm, session) if thermal else None
        return cls(arm, session.readings, session.hole, session.placement, session.design_board, scales)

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
                                      self._lscale, self._lon, d.group_start, d.pair_a, d.pair_b, d.pair_dist_mm,
                                      d.pair_weight, consts, cents, block, out)
        return out.copy()

    def positions(self, errors) -> np.ndarray:
        """(P, 5J) -> (P, N, 3) probe positions in the original sample order."""
        return positions_population(self.arm, self.readings, errors, self.scales)

    def jacobian_summary(self, errors, columns, steps, nuisance: bool = True,
                         resid: bool = True) -> JacobianSummary:
        """Accumulate the Jacobian of the residuals at `errors` (5J,) for `columns`, block by
        block (see JacobianSummary). The derivatives are analytic (`_kernels.piece_jacobian`);
        `steps` are those of the central differences `identify.jacobian` would take, recorded
        with the result.
        The last few results are kept: the rank analysis at the solution and the uncertainty
        ask for the same point."""
        errors = np.ascontiguousarray(np.asarray(errors, dtype=np.float64).ravel())
        cols = np.ascontiguousarray(np.asarray(columns, dtype=np.int64).ravel())
        h = np.ascontiguousarray(np.asarray(steps, dtype=np.float64).ravel())
        key = (errors.tobytes(), cols.tobytes(), h.tobytes(), bool(nuisance), bool(resid))
        for k, v in self._summary_cache:
            if k == key:
                return v
        nc = cols.size
        base = as_population(self.arm, errors)
        J = self.arm.n_joints
        consts = np.empty((1, J, 12))
        _kernels.population_constants(self._nominal, base, consts)
        dconsts = np.empty((nc, 12))
        _kernels.constant_derivatives(self._nominal, base[0], cols, dconsts)
        d = self.design
        block = np.empty(BLOCK)
        NP = self._piece_group.size
        n_nuis = 3 if nuisance else 0
        c = n_nuis + nc + int(resid)
        piece_R = np.empty((NP, 3 + c, 3 + c))
        sums = np.empty((NP, 1 + nc, 3))
        origin = np.empty((NP, 3))
        move = np.empty((NP, nc))
        _kernels.piece_jacobian(self._trig_t, self._jtype, consts, cols // 5, dconsts, self._tool,
                                self._lscale, self._lon, self._piece_start, self._piece_group, d.group_start, n_nuis,
                                int(resid), block, piece_R, sums, origin, move)
        R = np.empty((self._n_places, c, c))
        _kernels.qr_reduce_groups(piece_R, self._piece_group, self._group_place, 3, R)
        # centroid = o + (sum over the group's pieces, in order) / n; its derivatives likewise
        gs = np.add.reduceat(sums, self._group_first_piece, axis=0) / d.group_count[:, None, None]
        cents = origin[self._group_first_piece] + gs[:, 0, :]
        dcents = gs[:, 1:, :]                                          # (G, nc, 3)
        diff = cents[d.pair_a] - cents[d.pair_b]                       # (K, 3)
        dist = np.sqrt(np.sum(diff ** 2, axis=1))
        u = diff / np.where(dist > 0, dist, 1.0)[:, None]
        sw = np.sqrt(d.pair_weight)
        r_l = sw * (dist - d.pair_dist_mm)
        J_l = sw[:, None] * np.einsum("ki,kni->kn", u, dcents[d.pair_a] - dcents[d.pair_b])
        out = JacobianSummary(columns=cols, steps=h, R=R, n_nuis=n_nuis, with_resid=bool(resid),
                              J_l=J_l, r_l=r_l, centroids=cents, move_sq=np.sum(move, axis=0))
        self._summary_cache = (self._summary_cache + [(key, out)])[-2:]
        return out
    def search_objective(self, max_samples: int = SEARCH_SAMPLES) -> Objective:
        """This objective, or for a session of more than `max_samples` samples the objective of a
        stratified subset (every hole keeps the same share of its samples, evenly spread over
        its recording order, at least 3): for the global search, whose only job is the basin;
        the polish then runs on every sample."""
        if self.n_samples <= max_samples:
            return self
        d = self.design
        frac = max_samples / self.n_samples
        keep = []
        for g in range(d.n_groups):
            idx = np.sort(d.order[d.group_start[g]:d.group_start[g + 1]])
            m = min(idx.size, max(3, int(np.ceil(frac * idx.size))))
            keep.append(idx[(np.arange(m) * idx.size) // m])
        keep = np.sort(np.concatenate(keep))
        return self.subset(keep)

    def subset(self, keep) -> Objective:
        """The objective of the samples `keep` (indices, original order), with their temperatures."""
        return Objective(self.arm, self.readings[keep], self._hole[keep], self._placement[keep], self._board,
                         self.scales.subset(keep))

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
        d = self.design
        consts = np.empty((1, self.arm.n_joints, 12))
        _kernels.population_constants(self._nominal, pop, consts)
        pos = np.empty((self.n_samples, 3))
        sums = np.empty((self._piece_group.size, 3))
        order = np.ascontiguousarray(d.order, dtype=np.int64)
        _kernels.positions_pieces(self._trig_t, self._jtype, consts[0], self._tool, self._lscale, self._lon,
                                  self._piece_start, order,
                                  np.empty(BLOCK), pos, sums)
        cents = np.add.reduceat(sums, self._group_first_piece, axis=0) / d.group_count[:, None]
        pos_err = np.empty(self.n_samples)
        _kernels.position_errors(pos, order, self._piece_start, self._piece_group, cents, pos_err)
        ell = np.linalg.norm(cents[d.pair_a] - cents[d.pair_b], axis=1) - d.pair_dist_mm
        # one scratch array for the squares and for the summary's deviations (fresh 8 MB arrays
        # at 10^6 samples cost more in page faults than the arithmetic)
        scratch = np.multiply(pos_err, pos_err)
        F = float(np.add.reduce(scratch) + np.sum(d.pair_weight * ell ** 2))
        return ErrorStats(position=Summary.of_magnitudes(pos_err, scratch), length=Summary.of(ell),
                          position_errors_mm=pos_err, length_errors_mm=ell, positions_mm=pos,
                          centroids_mm=cents, objective=F)
