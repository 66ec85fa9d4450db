"""Levenshtein Distance on Trajectories (LDT), the trajectory similarity of Hahn et al. Sec. 3.2 (ref. [6]).

Definition used here (see docs/ldt.md): two trajectory points *match* when
their Euclidean distance is below a threshold ``eps``; the LDT is the edit
distance with unit cost for inserting a point, deleting a point, or
substituting a point by one it does not match (a matching pair costs 0):

    D(i, 0) = i,  D(0, j) = j
    D(i, j) = min( D(i-1, j-1) + [|a_i - b_j| >= eps],
                   D(i-1, j) + 1,
                   D(i, j-1) + 1 )
    LDT(A, B) = D(m, n)

:func:`ldt_similarity` maps it to ``1 - LDT / max(m, n)`` in [0, 1].

:func:`ldt_distance` is the plain dynamic programme; :func:`ldt_from_match_bits`
evaluates many pairs at once with Myers' bit-parallel edit-distance algorithm
in Hyyrö's global form (Myers, J. ACM 46(3), 1999; Hyyrö 2001), which holds
for any per-cell match relation, so it applies to the eps-match unchanged.
"""

from __future__ import annotations

import numpy as np


def match_matrix(A: np.ndarray, B: np.ndarray, eps: float) -> np.ndarray:
    """(m, n) booleans: point a_i matches b_j when |a_i - b_j| < eps."""
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    return np.linalg.norm(A[:, None, :] - B[None, :, :], axis=2) < eps


def ldt_distance(A: np.ndarray, B: np.ndarray, eps: float) -> int:
    """LDT of two trajectories (m, 3) and (n, 3) by the dynamic programme above."""
    if not eps > 0:
        raise ValueError(f"LDT threshold eps must be positive, got {eps!r}")
    match = match_matrix(A, B, eps)
    m, n = match.shape
    D = np.zeros((m + 1, n + 1), dtype=np.int64)
    D[:, 0] = np.arange(m + 1)
    D[0, :] = np.arange(n + 1)
    for i in range(1, m + 1):
        for j in range(1, n + 1):
            D[i, j] = min(D[i - 1, j - 1] + (0 if match[i - 1, j - 1] else 1), D[i - 1, j] + 1, D[i, j - 1] + 1)
    return int(D[m, n])


def ldt_similarity(A: np.ndarray, B: np.ndarray, eps: float) -> float:
    """``1 - LDT(A, B) / max(m, n)``: 1 for matching trajectories, 0 for nothing in common."""
    m, n = len(A), len(B)
    if max(m, n) == 0:
        return 1.0
    return 1.0 - ldt_distance(A, B, eps) / max(m, n)


def pack_match_bits(match: np.ndarray) -> np.ndarray:
    """(K, m, n) booleans -> (K, n) uint64 bit masks: bit i of column j set when a_i matches b_j."""
    m = match.shape[-2]
    if m > 63:
        raise ValueError(f"bit-parallel LDT handles trajectories of at most 63 points, got {m}")
    weights = (np.uint64(1) << np.arange(m, dtype=np.uint64)).astype(np.uint64)
    # sum over i of match * 2^i, exact in uint64
    return np.einsum("kij,i->kj", match.astype(np.uint64), weights)


def ldt_from_match_bits(eq: np.ndarray, m: int) -> np.ndarray:
    """LDT of K pairs from their packed match masks (K, n) with pattern length m: (K,) int.

    Myers/Hyyrö bit-parallel global edit distance: the vertical delta vectors
    ``Pv``/``Mv`` of one DP column are updated per text point in O(1) word
    operations, vectorised over the K pairs.
    """
    eq = np.asarray(eq, dtype=np.uint64)
    K, n = eq.shape
    if m == 0:
        return np.full(K, n, dtype=np.int64)
    mask = np.uint64((1 << m) - 1)
    high = np.uint64(1 << (m - 1))
    one = np.uint64(1)
    Pv = np.full(K, mask, dtype=np.uint64)
    Mv = np.zeros(K, dtype=np.uint64)
    score = np.full(K, m, dtype=np.int64)
    for j in range(n):
        Eq = eq[:, j]
        Xv = Eq | Mv
        Xh = ((((Eq & Pv) + Pv) & mask) ^ Pv) | Eq
        Ph = Mv | (~(Xh | Pv) & mask)
        Mh = Pv & Xh
        score += ((Ph & high) != 0).astype(np.int64) - ((Mh & high) != 0).astype(np.int64)
        Ph = ((Ph << one) | one) & mask  # top row D(0, j) = j: horizontal delta +1 enters
        Mh = (Mh << one) & mask
        Pv = Mh | (~(Xv | Ph) & mask)
        Mv = Ph & Xv
    return score


def ldt_batch(A: np.ndarray, B: np.ndarray, eps: float) -> np.ndarray:
    """LDT of K trajectory pairs A (K, m, 3) and B (K, n, 3) (or a single A (m, 3) against all B)."""
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    if A.ndim == 2:
        A = np.broadcast_to(A, (B.shape[0],) + A.shape)
    d2 = np.sum((A[:, :, None, :] - B[:, None, :, :]) ** 2, axis=3)
    return ldt_from_match_bits(pack_match_bits(d2 < eps * eps), A.shape[1])


# ---------------------------------------------------------------------------
# Table-driven form of the same algorithm for short trajectories (m <= 8).
#
# Myers' column state is the vertical delta vector (Pv, Mv) of one DP column,
# i.e. one of 3^m vectors over {-1, 0, +1}; its successor and the change of
# D(m, j) depend only on that state and the column's match mask.  For m <= 8
# the whole transition function fits a 3^m x 2^m table, so one column costs
# two table look-ups instead of ~16 word operations.
# ---------------------------------------------------------------------------

_TABLES: dict[int, tuple[np.ndarray, int]] = {}
MAX_TABLE_LENGTH = 8


def _base3_of_bits(m: int) -> np.ndarray:
    """For every m-bit mask x: sum over set bits i of 3^i (the state code contribution of a bit vector)."""
    x = np.arange(1 << m)
    return sum(((x >> i) & 1) * 3**i for i in range(m)).astype(np.int64)


def myers_tables(m: int) -> tuple[np.ndarray, int]:
    """Myers' column transition for pattern length m <= 8 as one packed int32 table.

    Entry ``[state * 2^m + eq]`` holds ``(next_state * 2^m) << 2 | (score_delta + 1)``,
    so one look-up gives both the next row offset and the change of D(m, j);
    returns (table, initial_state * 2^m).  Built once per m by running the bit-parallel
    step of :func:`ldt_from_match_bits` on every (state, eq) pair.
    """
    if m in _TABLES:
        return _TABLES[m]
    if not 1 <= m <= MAX_TABLE_LENGTH:
        raise ValueError(f"table-driven LDT covers pattern lengths 1..{MAX_TABLE_LENGTH}, got {m}")
    # state code = sum_i digit_i 3^i with digit 1 where Pv has bit i, 2 where Mv has it
    n_states = 3**m
    codes = np.arange(n_states)
    Pv0 = np.zeros(n_states, dtype=np.uint16)
    Mv0 = np.zeros(n_states, dtype=np.uint16)
    c = codes.copy()
    for i in range(m):
        digit = c % 3
        c //= 3
        Pv0 |= (digit == 1).astype(np.uint16) << np.uint16(i)
        Mv0 |= (digit == 2).astype(np.uint16) << np.uint16(i)
    Pv = np.repeat(Pv0, 1 << m)
    Mv = np.repeat(Mv0, 1 << m)
    Eq = np.tile(np.arange(1 << m, dtype=np.uint16), n_states)
    mask = np.uint16((1 << m) - 1)
    high = np.uint16(1 << (m - 1))
    one = np.uint16(1)
    Xv = Eq | Mv
    Xh = ((((Eq & Pv) + Pv) & mask) ^ Pv) | Eq
    Ph = Mv | (~(Xh | Pv) & mask)
    Mh = Pv & Xh
    delta = ((Ph & high) != 0).astype(np.int8) - ((Mh & high) != 0).astype(np.int8)
    Ph = ((Ph << one) | one) & mask
    Mh = (Mh << one) & mask
    nPv = Mh | (~(Xv | Ph) & mask)
    nMv = Ph & Xv
    base3 = _base3_of_bits(m)
    nxt = base3[nPv] + 2 * base3[nMv]
    init = int(base3[(1 << m) - 1])  # Pv all ones, Mv zero: D(i, 0) = i
    packed = ((nxt.astype(np.int64) << m) << 2) | (delta.astype(np.int64) + 1)
    _TABLES[m] = (packed.astype(np.int32), init << m)
    return _TABLES[m]


def ldt_from_match_bits_table(eq: np.ndarray, m: int) -> np.ndarray:
    """Same result as :func:`ldt_from_match_bits` for m <= 8, two table look-ups per text point."""
    table, init = myers_tables(m)
    eq = np.ascontiguousarray(np.asarray(eq, dtype=np.int32).T)  # (n, K): one contiguous row per text point
    n, K = eq.shape
    row = np.full(K, init, dtype=np.int32)
    score = np.full(K, m - n, dtype=np.int32)  # each step adds delta + 1, corrected here
    for j in range(n):
        entry = table.take(row + eq[j])
        score += entry & 3
        row = entry >> 2
    return score.astype(np.int64)
