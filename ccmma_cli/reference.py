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
    T = np.eye(4, dtype=np.result_type(x, y, z, 1.0))    # complex for `objective_gradient`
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


def positions(readings, revolute, nominal, errors, tool_mm, link_scale=None, tool_scale=None):
    """(N, J) readings, (J,) bool, (J, 5) nominal, (J, 5) errors, (3,) tool -> (N, 3) mm.
    link_scale (N, J): sample n's factor of joint j's lengths l and d (nominal plus error; a
    prismatic reading is not scaled); tool_scale (N,): its factor of the tool offset."""
    readings = np.asarray(readings, dtype=float)
    # complex errors give complex positions (`objective_gradient`); real ones float64 as always
    errors = np.asarray(errors)
    actual = np.asarray(nominal, dtype=float) + errors.astype(np.result_type(errors, 1.0))
    out = np.empty((readings.shape[0], 3), dtype=actual.dtype)
    for n, q in enumerate(readings):
        T = np.eye(4, dtype=actual.dtype)
        ft = 1.0 if tool_scale is None else tool_scale[n]
        tip = np.append(np.asarray(tool_mm, dtype=float) * ft, 1.0)
        for j, (l, d, a, b, th) in enumerate(actual):
            if link_scale is not None:
                l, d = l * link_scale[n, j], d * link_scale[n, j]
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
    """sum over hole pairs of one placement of w_ab (|c_a - c_b| - D_ab)^2. `board_positions_mm`:
    one board, or a mapping placement -> its board. |c_a - c_b| as sqrt(d . d), not a norm (abs),
    so that complex centroids carry the complex step (`objective_gradient`)."""
    F = 0.0
    for a in range(len(uniq)):
        for b in range(a + 1, len(uniq)):
            if uniq[a, 0] != uniq[b, 0]:
                continue
            board = board_positions_mm
            if isinstance(board, dict):
                board = board[int(uniq[a, 0])]
            board = np.asarray(board, dtype=float)
            D = np.linalg.norm(board[uniq[a, 1]] - board[uniq[b, 1]])
            d = cents[a] - cents[b]
            ell = np.sqrt(np.sum(d * d)) - D
            F += counts[a] * counts[b] / (counts[a] + counts[b]) * ell ** 2
    return F


def objective(pos, hole, placement, board_positions_mm):
    """MODEL.md §4 in the centroid form, straight from the definitions. pos (N, 3), real or
    complex (then F is complex: `objective_gradient`)."""
    labels, uniq = group_labels(hole, placement)
    F = 0.0
    cents, counts = [], []
    for g in range(len(uniq)):
        p = pos[labels == g]
        c = p.mean(axis=0)
        F += np.sum((p - c) ** 2)
        cents.append(c)
        counts.append(len(p))
    return F + _length_term(uniq, cents, counts, board_positions_mm)


def objective_gradient(readings, hole, placement, board_positions_mm, revolute, nominal, tool_mm, errors, columns,
                       link_scale=None, tool_scale=None, h=1e-30):
    """dF/dE_k of MODEL.md §4 for the error columns k, by the complex step (Squire and Trapp
    1998): F at E + i h e_k, Im F / h. No difference is taken, so the value is exact to rounding
    whatever h: an independent check of the analytic Jacobian and of where the polish stops (the
    stationary point, J^T r = 0). F is `objective`, which takes no abs or norm of anything complex.
    `board_positions_mm`: one board, or a mapping placement -> its board (pooled
    sessions), with any thermal factor already applied (`Scales.boards`): the length factors
    here scale the arm only."""
    errors = np.asarray(errors, dtype=float).ravel()
    out = np.empty(len(columns))
    for i, k in enumerate(columns):
        e = errors.astype(complex)
        e[k] += 1j * h
        pos = positions(readings, revolute, nominal, e.reshape(len(revolute), 5), tool_mm, link_scale, tool_scale)
        out[i] = objective(pos, hole, placement, board_positions_mm).imag / h
    return out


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


# ------------------------------------------------------------------- twins of the scale kernels


def jacobian_summary(readings, hole, placement, board_positions_mm, revolute, nominal, tool_mm,
                     errors, columns, steps, nuisance=True, resid=True, link_scale=None, tool_scale=None):
    """The twin of `Objective.jacobian_summary` (kernels piece_sums, piece_qr, qr_reduce), from
    the definitions: every residual vector r(E +- h_k e_k) in full, the central-difference
    Jacobian, and per placement the Gram matrix of the columns [omega x e_r | J_e | e_r].

    Returns (gram per placement id (dict of (c, c)), J_l (K, nc), r_l (K,), centroids (G, 3),
    move_sq (nc,)); groups and pairs in the (placement, hole) order of `group_labels`."""
    errors = np.asarray(errors, dtype=float).ravel()
    J = len(revolute)
    labels, uniq = group_labels(hole, placement)
    G = len(uniq)
    pairs = [(a, b) for a in range(G) for b in range(a + 1, G) if uniq[a, 0] == uniq[b, 0]]
    board = np.asarray(board_positions_mm, dtype=float)

    def parts(e):
        pos = positions(readings, revolute, nominal, e.reshape(J, 5), tool_mm, link_scale, tool_scale)
        cents = np.array([pos[labels == g].mean(axis=0) for g in range(G)])
        res = pos - cents[labels]
        rl = []
        for a, b in pairs:
            na, nb = np.sum(labels == a), np.sum(labels == b)
            D = np.linalg.norm(board[uniq[a, 1]] - board[uniq[b, 1]])
            rl.append(np.sqrt(na * nb / (na + nb)) * (np.linalg.norm(cents[a] - cents[b]) - D))
        return pos, cents, res, np.array(rl)

    pos0, cents0, e0, rl0 = parts(errors)
    Je, Jl, move = [], [], []
    for k, h in zip(columns, steps, strict=True):
        ep, em = errors.copy(), errors.copy()
        ep[k] += h
        em[k] -= h
        pp, _, rp, lp = parts(ep)
        pm, _, rm, lm = parts(em)
        Je.append((rp - rm) / (2 * h))                      # (N, 3)
        Jl.append((lp - lm) / (2 * h))
        move.append(np.sum(((pp - pm) / (2 * h)) ** 2))
    grams = {}
    for q in np.unique(uniq[:, 0]):
        rows = np.isin(labels, np.flatnonzero(uniq[:, 0] == q))
        cols = []
        if nuisance:
            for axis in np.eye(3):
                cols.append(np.cross(axis, e0[rows]).ravel())
        cols += [j[rows].ravel() for j in Je]
        if resid:
            cols.append(e0[rows].ravel())
        A = np.column_stack(cols)
        grams[int(q)] = A.T @ A
    return grams, np.column_stack(Jl) if Jl else np.zeros((len(pairs), 0)), rl0, cents0, np.array(move)


def ik_first_solution(targets, q0, revolute, nominal, errors, tool_mm, scale, step, lo, hi, wrap,
                      max_du, tol, max_iter):
    """The twin of `_kernels.ik_first_solution`: per target, Levenberg-Marquardt from each start
    in turn (damped minimum-norm steps in the scaled readings u = scale q, forward-difference
    Jacobian), the first start that converges inside [lo, hi] wins. -> (q (M, J), found (M,))."""
    targets = np.asarray(targets, dtype=float)
    M, n, J = q0.shape

    def fk(q):
        return positions(q[None, :], revolute, nominal, errors, tool_mm)[0]

    def fk_jac(q):
        f = fk(q)
        jac = np.empty((3, J))
        for j in range(J):
            qq = q.copy()
            qq[j] += step[j]
            jac[:, j] = (fk(qq) - f) / step[j]
        return f, jac

    out = np.full((M, J), np.nan)
    found = np.zeros(M, dtype=bool)
    for m in range(M):
        t = targets[m]
        for s in range(n):
            q = q0[m, s].astype(float).copy()
            f, jac = fk_jac(q)
            err = np.linalg.norm(t - f)
            mu = 1e-3
            for _ in range(max_iter if err >= tol else 0):
                Ju = jac / scale
                if J >= 3:
                    du = Ju.T @ np.linalg.solve(Ju @ Ju.T + mu * np.eye(3), t - f)
                else:
                    du = np.linalg.solve(Ju.T @ Ju + mu * np.eye(J), Ju.T @ (t - f))
                du = du * min(1.0, max_du / max(np.linalg.norm(du), 1e-300))
                qn = q + du / scale
                qn = np.where(wrap, lo + np.mod(qn - lo, 2 * np.pi), qn)
                fn, jn = fk_jac(qn)
                en = np.linalg.norm(t - fn)
                if en < err:
                    q, f, jac, err = qn, fn, jn, en
                    mu = max(mu * 0.2, 1e-12)
                else:
                    mu *= 10.0
                if err < tol or mu >= 1e8:
                    break
            if err < tol and np.all((q >= lo) & (q <= hi)):
                out[m], found[m] = q, True
                break
    return out, found


def reading_trig_t(readings, revolute, order):
    """The twin of `_kernels.trig_joint_major`: (J, 2, N) of the samples in `order`."""
    q = np.asarray(readings, dtype=float)[order]
    out = np.zeros((q.shape[1], 2, q.shape[0]))
    for j in range(q.shape[1]):
        if revolute[j]:
            out[j, 0], out[j, 1] = np.cos(q[:, j]), np.sin(q[:, j])
        else:
            out[j, 0] = q[:, j]
    return out


def position_errors(pos, hole, placement):
    """The twin of `_kernels.positions_pieces` + `position_errors`: centroids (G, 3) of the
    (placement, hole) groups and |p_r - c_g| (N,), from the definitions."""
    labels, uniq = group_labels(hole, placement)
    cents = np.array([pos[labels == g].mean(axis=0) for g in range(len(uniq))])
    return cents, np.linalg.norm(pos - cents[labels], axis=1)


def _splitmix(z):
    z = z + np.uint64(0x9E3779B97F4A7C15)
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


def sample_keys(readings, group, scale):
    """The twin of `_kernels.sample_keys`, column by column over uint64 arrays (which wrap)."""
    q = np.rint(np.asarray(readings, dtype=np.float64) * np.asarray(scale, dtype=np.float64)[None, :]) \
        .astype(np.int64).astype(np.uint64)
    h = _splitmix(np.asarray(group, dtype=np.int64).astype(np.uint64))
    for j in range(q.shape[1]):
        h = _splitmix(h ^ q[:, j])
    return h
