"""Fixed-order arithmetic of the per-sample path: the native runtime (``native/c/ihmpc_arith.h``,
``native/c/ihmpc_qp.c``) repeats it bit for bit."""

from __future__ import annotations

import math

import numpy as np

__all__ = ["rowsum", "active_set_gain"]


def rowsum(M: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``M @ v`` as ``(M * v).sum(axis=1)``: products rounded one by one, each row summed by numpy's
    pairwise summation (8 accumulators).  Unlike BLAS (blocking, FMA, CPU-dependent kernels) this order
    is fixed, and the native runtime (``native/c/ihmpc_runtime.c``, ``rowsum``) repeats it bit for bit:
    the controller without its plant is unstable, so a replay amplifies any round-off difference."""
    return np.add.reduce(M * v, axis=1)


def active_set_gain(PG: np.ndarray, GPG: np.ndarray, idx: np.ndarray) -> np.ndarray | None:
    """W = P^-1 G_A' (G_A P^-1 G_A')^-1 for the active rows ``idx`` (range-space method): the optimum on
    the active set is ``d0 + W (b_A - G_A d0)`` from the unconstrained optimum ``d0``.  Cholesky of
    S = G_A P^-1 G_A' and its inverse in scalar, sequential arithmetic (the order ``ihmpc_runtime.c``
    repeats); None when the rows are (numerically) dependent."""
    k = idx.size
    S = [[float(GPG[i, j]) for j in idx] for i in idx]
    L = [[0.0] * k for _ in range(k)]
    for j in range(k):
        d = S[j][j]
        for p in range(j):
            d -= L[j][p] * L[j][p]
        if not d > 1e-12 * S[j][j]:
            return None
        L[j][j] = math.sqrt(d)
        for i in range(j + 1, k):
            v = S[i][j]
            for p in range(j):
                v -= L[i][p] * L[j][p]
            L[i][j] = v / L[j][j]
    Sinv = [[0.0] * k for _ in range(k)]
    for c in range(k):  # column c of S^-1: L y = e_c, L' x = y
        y = [0.0] * k
        for i in range(k):
            v = 1.0 if i == c else 0.0
            for p in range(i):
                v -= L[i][p] * y[p]
            y[i] = v / L[i][i]
        for i in reversed(range(k)):
            v = y[i]
            for p in range(i + 1, k):
                v -= L[p][i] * Sinv[p][c]
            Sinv[i][c] = v / L[i][i]
    W = np.empty((PG.shape[0], k))
    for r in range(PG.shape[0]):
        row = [float(PG[r, i]) for i in idx]
        for c in range(k):
            acc = 0.0
            for p in range(k):
                acc += row[p] * Sinv[p][c]
            W[r, c] = acc
    return W
