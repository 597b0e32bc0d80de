"""Equivalent error tables: the same arm written another way, and the in-box one among them.

Several MDH tables give the same probe positions for every reading. An unbounded least-squares
fit can land on any of them (seen from large encoder offsets: l4 -> -l4 with theta4 + pi, or alpha
and beta both turned by pi); the objective cannot tell them apart, but a person or a later program
reading the table will take l4 = -150 mm at its word. `fold` finds, among the equivalents, the
table nearest to the centre of the search box, and keeps it only when the objective confirms that
it is the same arm.

The identities used (T_j = Rz(theta) Tz(d) Tx(l) Rx(alpha) Ry(beta), angles of the actual arm):

- angles are periodic: any angle plus 2 pi;
- flip: (theta, l, alpha, beta) -> (theta + pi, -l, -alpha, -beta) equals T_j followed by Rz(pi),
  which the next joint absorbs as its theta + pi (Rz(pi) commutes with Tz);
- turn: (alpha, beta) -> (alpha - pi, pi - beta), since Rx(a + pi) Ry(b + pi) = Rx(a) Ry(-b) Rz(pi):
  again an Rz(pi) for the next joint.
After the last joint an Rz(pi) acts on the probe offset, which it leaves alone only when the
offset lies on the last z axis; flip and turn together carry 2 pi, nothing. These are exact for
prismatic joints too (the reading adds to d, which commutes with Rz).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ccmma_cli.arm import ArmModel

L, D, ALPHA, BETA, THETA = range(5)
PI = np.pi


def wrap(angle):
    """Into (-pi, pi]."""
    a = np.mod(np.asarray(angle, dtype=np.float64) + PI, 2 * PI) - PI
    return np.where(a == -PI, PI, a)


def _apply(nominal: np.ndarray, err: np.ndarray, carry_in: bool, flip: bool, turn: bool) -> tuple[np.ndarray, bool]:
    """One joint's errors after the incoming Rz(pi) and the chosen moves (done on the errors, so
    that no move leaves a table bit for bit as it was); and whether an Rz(pi) goes on to the next
    joint. A negated actual value a = n + e becomes the error -2n - e."""
    e = err.copy()
    if carry_in:
        e[THETA] += PI
    carry = False
    if turn:        # (alpha, beta) -> (alpha - pi, pi - beta)
        e[ALPHA], e[BETA] = e[ALPHA] - PI, PI - 2 * nominal[BETA] - e[BETA]
        carry = not carry
    if flip:        # (theta, l, alpha, beta) -> (theta + pi, -l, -alpha, -beta)
        e[THETA] += PI
        for k in (L, ALPHA, BETA):
            e[k] = -2 * nominal[k] - e[k]
        carry = not carry
    for k in (ALPHA, BETA, THETA):
        if not -PI < e[k] <= PI:
            e[k] = float(wrap(e[k]))
    return e, carry


@dataclass(frozen=True)
class Folding:
    """The chosen equivalent: the error vector and what was done to reach it."""

    x: np.ndarray                 # (5J,) error vector
    moves: tuple[str, ...]        # e.g. ("flip joint 4", "wrap theta2")
    changed: bool


def equivalent(arm: ArmModel, x: np.ndarray, half: np.ndarray) -> Folding:
    """The equivalent table nearest to the box centre (smallest sum of (error / half width)^2),
    by dynamic programming over the joints with the Rz(pi) carried from joint to joint. `half` is
    the (5J,) box half widths (positive everywhere). Not checked against the objective: `fold` does."""
    J = arm.n_joints
    nominal = np.asarray(arm.nominal, dtype=np.float64)
    errors = np.asarray(x, dtype=np.float64).reshape(J, 5)
    half = np.asarray(half, dtype=np.float64).reshape(J, 5)
    tool_on_axis = bool(np.hypot(arm.tool_mm[0], arm.tool_mm[1]) == 0.0)
    choices = [(False, False), (True, False), (False, True), (True, True)]

    # best[carry] = (cost, rows, labels) over the joints done so far, ending with that carry
    best: dict[bool, tuple[float, list, list]] = {False: (0.0, [], [])}
    for j in range(J):
        nxt: dict[bool, tuple[float, list, list]] = {}
        for carry_in, (cost, rows, labels) in best.items():
            for flip, turn in choices:
                e, carry = _apply(nominal[j], errors[j], carry_in, flip, turn)
                if j == J - 1 and carry and not tool_on_axis:
                    continue
                c = cost + float(np.sum((e / half[j]) ** 2))
                moves = [f"{name} joint {j + 1}" for name, on in (("flip", flip), ("turn", turn)) if on]
                key = carry if j < J - 1 else False
                if key not in nxt or c < nxt[key][0]:
                    nxt[key] = (c, [*rows, e], [*labels, *moves])
        best = nxt
    _, rows, labels = best[False]
    folded = np.concatenate(rows)
    changed = not np.array_equal(folded, np.asarray(x, dtype=np.float64))
    return Folding(x=folded, moves=tuple(labels) or (("wrap angles into (-pi, pi]",) if changed else ()),
                   changed=changed)


def fold(arm: ArmModel, x: np.ndarray, half: np.ndarray, evaluate, rtol: float = 1e-9) -> Folding:
    """`equivalent`, kept only when `evaluate` (error vector -> objective F) gives the same F to
    `rtol` (plus a round-off floor): the fold must never change the arm the data see."""
    x = np.asarray(x, dtype=np.float64)
    cand = equivalent(arm, x, half)
    if not cand.changed:
        return cand
    f0, f1 = float(evaluate(x)), float(evaluate(cand.x))
    if abs(f1 - f0) <= rtol * max(abs(f0), 1e-300) + 1e-12:
        return cand
    return Folding(x=x, moves=(), changed=False)
