"""The Routh-Hurwitz test of many small state matrices at once, compiled: the GA's pole check.

SPEC's linear test asks whether every pole of the contact loop (delay by
Pade) lies in the open left half-plane. Only that verdict is needed before a
simulation, not the poles: the characteristic polynomial of the loop matrix
(balanced, reduced to Hessenberg form by Householder reflections, then La
Budde's recurrence) and the Routh table of its coefficients give it in about
a quarter of the time of LAPACK's eigenvalues (``dgeev``; the figures are in
docs/speed-history.md).

Rounding can move a verdict only where the largest real part is within the
rounding of zero. The test is therefore made with a margin: ``A + sigma I``
Hurwitz means every pole has a real part below ``-sigma`` (stable for sure),
``A - sigma I`` not Hurwitz means a pole at or right of ``+sigma`` (unstable
for sure), with ``sigma = SIGMA_REL * ||A||_F`` of the balanced matrix. A
matrix between the two is left undecided, and :func:`study.linear.stable_mask`
gives it to the eigenvalues, so that the verdicts are those of ``max real
part < 0``.
"""

from __future__ import annotations

import numpy as np

from .jitcache import njit

SIGMA_REL = 1e-10  # the margin, relative to the balanced matrix's Frobenius norm (about 1.2e-6 rad/s, the paper's loop)
STABLE, UNDECIDED, UNSTABLE = -1, 0, 1

jit = njit(nogil=True)


@jit
def balance(A):
    """Scale ``A`` in place by a diagonal similarity of powers of 2 until its rows and columns are of comparable
    norms (Parlett and Reinsch's balancing, as LAPACK's ``dgebal`` does before ``dgeev``): the same eigenvalues,
    exactly, and a norm near the spectrum's scale. The loop's Pade realisation has entries up to ``1 / Td^5``,
    which set its norm (1.7e7 for the paper's loop, 1e13 at order 9) and, unbalanced, its rounding."""
    n = A.shape[0]
    for _ in range(100):
        done = True
        for i in range(n):
            c = 0.0
            r = 0.0
            for j in range(n):
                if j != i:
                    c += abs(A[j, i])
                    r += abs(A[i, j])
            if c == 0.0 or r == 0.0:
                continue
            s = c + r
            f = 1.0
            while c < 0.5 * r:
                f *= 2.0
                c *= 4.0
            while c > 2.0 * r:
                f *= 0.5
                c *= 0.25
            if (c + r) / f < 0.95 * s:
                done = False
                for j in range(n):
                    A[i, j] /= f
                    A[j, i] *= f
        if done:
            return


@jit
def hessenberg(H, v):
    """``H`` reduced in place to an upper Hessenberg matrix similar to it (Householder reflections); ``v``: work
    (n,)."""
    n = H.shape[0]
    for k in range(n - 2):
        norm2 = 0.0
        for i in range(k + 1, n):
            norm2 += H[i, k] * H[i, k]
        if norm2 == 0.0:
            continue
        alpha = -np.sqrt(norm2) if H[k + 1, k] > 0.0 else np.sqrt(norm2)
        for i in range(k + 1, n):
            v[i] = H[i, k]
        v[k + 1] -= alpha
        beta = 2.0 / (norm2 - 2.0 * alpha * H[k + 1, k] + alpha * alpha)  # 2 / |v|^2
        for j in range(k, n):  # H <- (I - beta v v^T) H
            s = 0.0
            for i in range(k + 1, n):
                s += v[i] * H[i, j]
            s *= beta
            for i in range(k + 1, n):
                H[i, j] -= s * v[i]
        for i in range(n):  # H <- H (I - beta v v^T)
            s = 0.0
            for j in range(k + 1, n):
                s += H[i, j] * v[j]
            s *= beta
            for j in range(k + 1, n):
                H[i, j] -= s * v[j]
        for i in range(k + 2, n):
            H[i, k] = 0.0


@jit
def charpoly(H, shift, P):
    """The coefficients (ascending powers) of ``det(z I - H - shift I)`` for an upper Hessenberg ``H``, by
    La Budde's recurrence over its leading principal submatrices; ``P`` (n + 1, n + 1): work, row i the
    polynomial of the leading i x i block."""
    n = H.shape[0]
    P[:, :] = 0.0
    P[0, 0] = 1.0
    for i in range(1, n + 1):
        d = H[i - 1, i - 1] + shift
        for k in range(i):
            P[i, k + 1] += P[i - 1, k]
            P[i, k] -= d * P[i - 1, k]
        sub = 1.0  # the product of the subdiagonal entries below the column
        for m in range(1, i):
            sub *= H[i - m, i - m - 1]
            c = H[i - m - 1, i - 1] * sub
            for k in range(i - m):
                P[i, k] -= c * P[i - m - 1, k]
    return P[n]


@jit
def hurwitz(a, r0, r1):
    """Are all roots of the monic polynomial ``a`` (ascending powers, ``a[n] = 1``) in the open left
    half-plane? Routh's table: its first column must be positive. ``r0``, ``r1``: work (n // 2 + 2,)."""
    n = len(a) - 1
    r0[:] = 0.0
    r1[:] = 0.0
    for j in range(n // 2 + 1):
        r0[j] = a[n - 2 * j]
    for j in range((n + 1) // 2):
        r1[j] = a[n - 1 - 2 * j]
    for _ in range(n):
        if not r1[0] > 0.0:  # a zero, negative or NaN pivot
            return False
        q = r0[0] / r1[0]
        for j in range(len(r0) - 1):  # the next row, into r0, then the two rows swap
            r0[j] = r0[j + 1] - q * r1[j + 1]
        r0[len(r0) - 1] = 0.0
        r0, r1 = r1, r0
    return True


@jit
def verdicts(A, scale, sigma_rel):
    """:data:`STABLE`, :data:`UNSTABLE` or :data:`UNDECIDED` for each matrix of the stack ``A`` (m, n, n).

    ``scale`` (n,): powers of 2 that balance the matrices' common part (``diag(scale)^-1 A diag(scale)``, exact),
    from which :func:`balance` starts; ones where there is none."""
    m, n = A.shape[0], A.shape[1]
    out = np.zeros(m, np.int64)
    H, v, P = np.empty((n, n)), np.empty(n), np.empty((n + 1, n + 1))
    r0, r1 = np.empty(n // 2 + 2), np.empty(n // 2 + 2)
    for q in range(m):
        if not np.all(np.isfinite(A[q])):
            continue  # undecided: the eigenvalues say what they say
        for i in range(n):
            for j in range(n):
                H[i, j] = A[q, i, j] * scale[j] / scale[i]
        balance(H)
        hessenberg(H, v)
        norm2 = 0.0  # of the balanced matrix, which the reduction keeps (summed here without a temporary)
        for i in range(n):
            for j in range(n):
                norm2 += H[i, j] * H[i, j]
        sigma = sigma_rel * np.sqrt(norm2)
        if hurwitz(charpoly(H, sigma, P), r0, r1):
            out[q] = STABLE
        elif not hurwitz(charpoly(H, -sigma, P), r0, r1):
            out[q] = UNSTABLE
    return out
