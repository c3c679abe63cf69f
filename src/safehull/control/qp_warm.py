"""The safety QP's warm path: the last periods' active sets re-solved first, certified.

From one control period to the next a follower's QP (62) changes little, and in most
periods its active set (the rows its projection lies on) is the last period's: none, or
one or two rows. Re-solving that set is a q x q Gram system (q <= 3) and one pass over
the rows for the certificate, a few dozen flops against the dual method's iterations.

Both paths end in the same arithmetic, so that the warm path changes nothing in what is
returned: the dual method's answer, once certified, is replaced by
:func:`project_on_set` of its own active set (the rows with a positive multiplier, in
row order) when that projection passes :func:`certified_on_set`, and the warm path
returns :func:`project_on_set` of the remembered set under the same certificate. Where
the remembered set is the dual method's set, the command is the same to the last bit;
where the certificate refuses it (a row newly violated, a multiplier turned negative,
a neighbour that came or went), the cold path answers as before. The certificate is the
KKT test of :func:`safehull.control.qp_dual.certified`, on the rows as given (not scaled
to unit normals): every safety row met within ``tol * ||g_c||``, every active row tight
within the same, its multiplier positive, and y0 - y the multipliers' combination of the
normals within ``tol``.

Rows are named by codes that survive a change of the row count m: a safety row by its
index c >= 0, the box's rows by ``-1 - j`` (j = 2k: y_k <= hi_k, j = 2k + 1: -y_k <= -lo_k;
the layout of :func:`safehull.control.qp_dual.load_box`). A follower's memory is a
(ACTIVE_SET_WIDTH,) int64 array holding two sets, the last period's and the one before
(a chattering nominal command makes the set alternate between two), each as
``[q, code_0, code_1, code_2]`` (q = NO_SET: nothing to try), and which to try first.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from safehull.control.qp_exact import cholesky_solve, clip_to_box

#: A follower's memory: [alternating, q, codes x 3 (the last set), q, codes x 3 (the one
#: before)]; at most three rows are active in R^3.
ACTIVE_SET_WIDTH = 9
ALTERNATING, LAST, OTHER = 0, 1, 5
#: q of a slot with no set to try.
NO_SET = -1


def make_active_sets(n: int) -> np.ndarray:
    """(n, ACTIVE_SET_WIDTH) int64 memories of n followers, none holding a set yet."""
    memory = np.full((n, ACTIVE_SET_WIDTH), NO_SET, dtype=np.int64)
    memory[:, ALTERNATING] = 0
    return memory


@nb.njit(cache=True, inline="always")
def row_of(G, h, lo, hi, code, normal):
    """Normal (into ``normal``, (3,)) and right-hand side of the row named ``code``."""
    if code >= 0:
        for k in range(3):
            normal[k] = G[code, k]
        return h[code]
    j = -1 - code
    k = j // 2
    for e in range(3):
        normal[e] = 0.0
    if j % 2 == 0:
        normal[k] = 1.0
        return hi[k]
    normal[k] = -1.0
    return -lo[k]


@nb.njit(cache=True, inline="always")
def project_on_set(G, h, lo, hi, y0, codes, q, ws):
    """The projection of y0 onto the affine set where the q rows named in ``codes`` are
    tight: multipliers ``lam = (N N^T)^-1 (N y0 - b)`` into ``ws.mult``, ``y = y0 - N^T lam``
    into ``ws.y``, the rows' normals into ``ws.points[3:6, :3]`` and their right-hand sides b
    into ``ws.vec[1]`` (for the certificate). False where the rows are numerically
    dependent (their Gram matrix not positive definite)."""
    normals, gram, rhs, lam = ws.points, ws.gram, ws.vec[2], ws.mult
    for a in range(q):
        b = row_of(G, h, lo, hi, codes[a], normals[3 + a])
        ws.vec[1, a] = b
        na = normals[3 + a]
        rhs[a] = na[0] * y0[0] + na[1] * y0[1] + na[2] * y0[2] - b
        for c in range(a + 1):
            nc = normals[3 + c]
            gram[a, c] = na[0] * nc[0] + na[1] * nc[1] + na[2] * nc[2]
    if q > 0 and not cholesky_solve(gram, q, rhs, lam, 1e-300):
        return False
    for k in range(3):
        s = y0[k]
        for a in range(q):
            s -= normals[3 + a, k] * lam[a]
        ws.y[k] = s
    return True


@nb.njit(cache=True, inline="always")
def certified_on_set(G, h, m, lo, hi, y0, q, ws, tol, out):
    """Clip :func:`project_on_set`'s ``ws.y`` to the box into ``out`` and check that it is
    a KKT point of (62) with the set's multipliers (the tests in the module's docstring).
    Refuses a row or a command that is not finite."""
    clip_to_box(ws.y, lo, hi, out)
    tol2 = tol * tol
    for c in range(m):
        res = G[c, 0] * out[0] + G[c, 1] * out[1] + G[c, 2] * out[2] - h[c]
        if not np.isfinite(res):
            return False
        if res > 0.0 and res * res > tol2 * (G[c, 0] ** 2 + G[c, 1] ** 2 + G[c, 2] ** 2):
            return False
    r0, r1, r2 = y0[0] - out[0], y0[1] - out[1], y0[2] - out[2]
    normals, lam = ws.points, ws.mult
    for a in range(q):
        if not lam[a] > 0.0:
            return False
        na = normals[3 + a]
        res = na[0] * out[0] + na[1] * out[1] + na[2] * out[2] - ws.vec[1, a]
        if res * res > tol2 * (na[0] ** 2 + na[1] ** 2 + na[2] ** 2):
            return False
        r0 -= lam[a] * na[0]
        r1 -= lam[a] * na[1]
        r2 -= lam[a] * na[2]
    return abs(r0) <= tol and abs(r1) <= tol and abs(r2) <= tol


@nb.njit(cache=True, inline="always")
def try_set(G, h, m, lo, hi, y0, out, ws, memory, slot, tol):
    """The set in ``memory[slot:slot + 4]`` ([q, codes]) projected (:func:`project_on_set`)
    and certified (:func:`certified_on_set`) into ``out``; False where the slot is empty,
    a code names no row of this period or the certificate refuses it."""
    q = memory[slot]
    if q < 0 or q > 3:
        return False
    for a in range(q):
        code = memory[slot + 1 + a]
        if code >= m or code < -6:  # a safety row this period does not have, or no row
            return False
    codes = memory[slot + 1 : slot + 4]
    if not project_on_set(G, h, lo, hi, y0, codes, q, ws):
        return False
    return certified_on_set(G, h, m, lo, hi, y0, q, ws, tol, out)


@nb.njit(cache=True, inline="always")
def remembers_a_set(memory):
    return memory[LAST] >= 0 or memory[OTHER] >= 0


@nb.njit(cache=True, inline="always")
def slot_to_try(memory, attempt):
    """The slot of the warm path's ``attempt``-th try (0 or 1): the set predicted for this
    period first (the last one, or the other one while the two alternate)."""
    if memory[ALTERNATING]:
        return OTHER if attempt == 0 else LAST
    return LAST if attempt == 0 else OTHER


@nb.njit(cache=True, inline="always")
def remember(memory, slot):
    """This period's set was the one in ``slot``: the last set (LAST) again means a steady
    set, the one before (OTHER) a set that alternates with the last (a chattering
    nominal command: the paper's sgn in the FTO flips the active set every period): the
    two swap and the next period tries the other one first."""
    if slot == LAST:
        memory[ALTERNATING] = 0
        return
    for a in range(4):
        memory[LAST + a], memory[OTHER + a] = memory[OTHER + a], memory[LAST + a]
    memory[ALTERNATING] = 1


@nb.njit(cache=True, inline="always")
def open_new_set(memory, ws, m):
    """After the dual method's certified answer (its multipliers in ``ws.all_mult`` over
    the m safety rows and the box): its active set as the last set, the last one kept as
    the other (tried first next period: a new set often starts an alternation). False
    (nothing remembered) where more than three rows carry a multiplier."""
    for a in range(4):
        memory[OTHER + a] = memory[LAST + a]
    memory[LAST] = NO_SET
    memory[ALTERNATING] = 1
    q = 0
    for c in range(m + 6):
        if ws.all_mult[c] > 0.0:
            if q == 3:
                return False
            memory[LAST + 1 + q] = c if c < m else m - 1 - c
            q += 1
    memory[LAST] = q
    return True
