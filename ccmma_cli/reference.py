"""Plain-numpy twins of the kernels: slow, obviously correct, used by tests and as a baseline.

Every transform is the full 4x4 homogeneous matrix of the paper's Eq. 1, multiplied in order
(Eq. 2); nothing here shares code with `_kernels.py`.
"""

from __future__ import annotations

import numpy as np


def rot_x(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1.0]])


def rot_y(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s, 0], [0, 1, 0, 0], [-s, 0, c, 0], [0, 0, 0, 1.0]])


def rot_z(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])


def trans(x=0.0, y=0.0, z=0.0):
    T = np.eye(4)
    T[:3, 3] = (x, y, z)
    return T


def mdh_elementary(l, d, alpha, beta, theta):
    """Rz(theta) Tz(d) Tx(l) Rx(alpha) Ry(beta) as the product of five elementary transforms."""
    return rot_z(theta) @ trans(z=d) @ trans(x=l) @ rot_x(alpha) @ rot_y(beta)


def mdh_closed_form(l, d, alpha, beta, theta):
    """The paper's Eq. 1, entry by entry."""
    ct, st = np.cos(theta), np.sin(theta)
    ca, sa = np.cos(alpha), np.sin(alpha)
    cb, sb = np.cos(beta), np.sin(beta)
    return np.array([
        [ct * cb - st * sa * sb, -st * ca, ct * sb + st * sa * cb, l * ct],
        [st * cb + ct * sa * sb, ct * ca, st * sb - ct * sa * cb, l * st],
        [-ca * sb, sa, ca * cb, d],
        [0.0, 0.0, 0.0, 1.0],
    ])


def positions(readings, revolute, nominal, errors, tool_mm):
    """(N, J) readings, (J,) bool, (J, 5) nominal, (J, 5) errors, (3,) tool -> (N, 3) mm."""
    readings = np.asarray(readings, dtype=float)
    actual = np.asarray(nominal, dtype=float) + np.asarray(errors, dtype=float)
    tip = np.append(np.asarray(tool_mm, dtype=float), 1.0)
    out = np.empty((readings.shape[0], 3))
    for n, q in enumerate(readings):
        T = np.eye(4)
        for j, (l, d, a, b, th) in enumerate(actual):
            if revolute[j]:
                th = th + q[j]
            else:
                d = d + q[j]
            T = T @ mdh_elementary(l, d, a, b, th)
        out[n] = (T @ tip)[:3]
    return out


def group_labels(hole, placement):
    """(N,) labels of the (placement, hole) groups, and the unique (placement, hole) rows."""
    keys = np.stack([np.asarray(placement), np.asarray(hole)], axis=1)
    uniq, labels = np.unique(keys, axis=0, return_inverse=True)
    return labels.ravel(), uniq


def _length_term(uniq, cents, counts, board_positions_mm):
    """sum over hole pairs of one placement of w_ab (|c_a - c_b| - D_ab)^2."""
    F = 0.0
    for a in range(len(uniq)):
        for b in range(a + 1, len(uniq)):
            if uniq[a, 0] != uniq[b, 0]:
                continue
            D = np.linalg.norm(board_positions_mm[uniq[a, 1]] - board_positions_mm[uniq[b, 1]])
            ell = np.linalg.norm(cents[a] - cents[b]) - D
            F += counts[a] * counts[b] / (counts[a] + counts[b]) * ell ** 2
    return F


def objective(pos, hole, placement, board_positions_mm):
    """MODEL.md §4 in the centroid form, straight from the definitions. pos (N, 3)."""
    labels, uniq = group_labels(hole, placement)
    F = 0.0
    cents, counts = [], []
    for g in range(len(uniq)):
        p = pos[labels == g]
        c = p.mean(axis=0)
        F += float(np.sum((p - c) ** 2))
        cents.append(c)
        counts.append(len(p))
    return F + _length_term(uniq, cents, counts, board_positions_mm)


def objective_pairwise(pos, hole, placement, board_positions_mm):
    """The paper's Eq. 4 over individual samples: sum over pairs i<j of one hole of
    |p_i - p_j|^2 / n (which equals sum |p_i - c|^2), plus the same length term."""
    labels, uniq = group_labels(hole, placement)
    F = 0.0
    cents, counts = [], []
    for g in range(len(uniq)):
        p = pos[labels == g]
        n = len(p)
        diff = p[:, None, :] - p[None, :, :]
        F += float(np.sum(np.triu(np.sum(diff ** 2, axis=2), 1))) / n
        cents.append(p.mean(axis=0))
        counts.append(n)
    return F + _length_term(uniq, cents, counts, board_positions_mm)
