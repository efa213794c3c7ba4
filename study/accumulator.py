"""The metric accumulator of SPEC section 7, shared by every engine.

An engine hands the load speed ``wl`` over as a piecewise Hermite curve:
values, one-sided slopes and one-sided curvatures at each node (the grid and
every switch), a quintic piece between two nodes (:func:`accumulate`; the
exact engine); or values and slopes alone, a cubic piece (:func:`accumulate_cubic`;
sampled data, the CasADi engine's fine grid). A quintic piece is the cubic
Hermite piece plus a bump ``s^2 (1-s)^2 ((1-s) p0 + s p1)`` that leaves the
ends' values and slopes alone and sets the curvatures (:func:`bump`), so
a cubic is the bump-free case and both go through the same code. The
interpolation error of ``wl`` falls from h^4 (cubic) to h^6 (quintic).

Each piece is added to an accumulator ``acc`` exactly for that curve: the
integrals by 4-point Gauss-Legendre quadrature (exact for ITAE and IAE of a
quintic; ISE and ITSE to the quadrature's h^8 term) on pieces split at every
zero of the error, the first crossings of 10 % and 90 % of ``r0``, the last
exit from the 2 % band and the peak from the curve's roots and critical
points (the cubic's, refined on the quintic by Newton steps). A piece with
nothing to locate is integrated whole: a quiet one (monotone, no level
between its ends: :func:`is_quiet`) or a calm one (it may turn, but a bound
on its values holds no level and no new extreme: :func:`is_calm`).
:mod:`study.metrics` turns an accumulator into the SPEC metrics.

The thresholds of SPEC section 7 are written here once: :data:`BAND` (2 %
settling band), :data:`RISE_LO` and :data:`RISE_HI` (10 % and 90 %).
"""

from __future__ import annotations

import math

import numpy as np

from .jitcache import njit

BAND, RISE_LO, RISE_HI = 0.02, 0.1, 0.9  # SPEC section 7, fractions of r0

# accumulator slots; the last three are set at a load step (SPEC section 9): the lowest wl after it and when,
# and the IAE up to it (the minimum stays NaN, and is then never updated, without a load step)
I_ITAE, I_IAE, I_ISE, I_ITSE, I_WMAX, I_TPEAK, I_T10, I_T90, I_TLAST, I_EEND, I_TDIV, I_WMIN, I_TMIN, I_IAE_LOAD = range(14)
N_ACC = 14
# engine flags
DIVERGED, CHATTER, TRUNCATED = 1, 2, 4

GL_X = np.array([-0.8611363115940526, -0.3399810435848563, 0.3399810435848563, 0.8611363115940526])
GL_W = np.array([0.3478548451374538, 0.6521451548625461, 0.6521451548625461, 0.3478548451374538])
GL_S = 0.5 + 0.5 * GL_X  # nodes on [0, 1]


def _basis(sv):
    s2, s3, u = sv * sv, sv * sv * sv, 1.0 - sv
    return np.array([2 * s3 - 3 * s2 + 1, s3 - 2 * s2 + sv, -2 * s3 + 3 * s2, s3 - s2, s2 * u ** 3, s3 * u * u])


GL_B = np.stack([_basis(sv) for sv in GL_S])  # (4 nodes, 6 basis values: y0, m0, y1, m1, then the bump's p0, p1)
# the largest magnitudes of the basis on [0, 1]: the slopes' s (1-s)^2 and s^2 (1-s), 4/27 (at s = 1/3, 2/3);
# the bump's s^2 (1-s)^3 and s^3 (1-s)^2, 108/3125 (at s = 2/5, 3/5); the values' two sum to 1 (piece_range)
SLOPE_BOUND, BUMP_BOUND = 4.0 / 27.0, 108.0 / 3125.0
# a level's crossing in a piece, in the piece's unit (its step): 1.5e-15 s at 1.5 ms, far inside SPEC's 1e-5 s
ROOT_TOL = 1e-12

# reassociation lets LLVM overlap the short dot products and vectorise lane loops (deterministic for
# one build); no finite-math flags, so NaN tests stay valid. error_model "numpy": a division by zero
# gives inf/NaN (caught as divergence), never an exception.
jit = njit(fastmath={"reassoc", "contract"}, nogil=True, error_model="numpy", _nrt=False)
# small pieces that the step loops of the engines call: inlined in numba's IR, because a function loaded
# from numba's cache is object code that LLVM can neither inline nor vectorise through
jit_inline = njit(fastmath={"reassoc", "contract"}, nogil=True, error_model="numpy", inline="always",
                  _nrt=False)


@jit_inline
def herm(s, y0, y1, m0, m1):
    """Cubic Hermite curve on [0, 1] with end values ``y0, y1`` and scaled slopes ``m0, m1``."""
    s2 = s * s
    s3 = s2 * s
    return (2 * s3 - 3 * s2 + 1) * y0 + (s3 - 2 * s2 + s) * m0 + (-2 * s3 + 3 * s2) * y1 + (s3 - s2) * m1


@jit_inline
def cubic_slope(y0, y1, m0, m1):
    """The cubic's slope ``p'(s) = qa s^2 + qb s + m0``: ``(qa, qb)``; ``qb`` is also its curvature at 0."""
    return 6 * y0 + 3 * m0 - 6 * y1 + 3 * m1, -6 * y0 - 4 * m0 + 6 * y1 - 2 * m1


@jit_inline
def bump(y0, y1, m0, m1, k0, k1):
    """The bump ``(p0, p1)`` that turns the cubic Hermite piece into the quintic with scaled curvatures ``k0, k1``.

    ``m`` are slopes times the piece's length H, ``k`` curvatures times H^2; the
    cubic's own curvatures at the ends are ``p''(0)`` and ``p''(1)`` below, the
    bump's ``2 p0`` and ``2 p1``.
    """
    qb = cubic_slope(y0, y1, m0, m1)[1]
    return 0.5 * (k0 - qb), 0.5 * (k1 - (6 * y0 + 2 * m0 - 6 * y1 + 4 * m1))


@jit_inline
def herm5(s, y0, y1, m0, m1, p0, p1):
    """The quintic: cubic Hermite curve plus the bump ``s^2 (1-s)^2 ((1-s) p0 + s p1)``."""
    u = 1.0 - s
    return herm(s, y0, y1, m0, m1) + s * s * u * u * (u * p0 + s * p1)


@jit
def _herm5_d(s, y0, y1, m0, m1, p0, p1):
    s2 = s * s
    u = 1.0 - s
    return ((6 * s2 - 6 * s) * y0 + (3 * s2 - 4 * s + 1) * m0 + (-6 * s2 + 6 * s) * y1 + (3 * s2 - 2 * s) * m1
            + p0 * s * u * u * (2 * u - 3 * s) + p1 * s2 * u * (3 * u - 2 * s))


@jit
def _herm_root(lo, hi, flo, fhi, thr, y0, y1, m0, m1, p0, p1):
    """Root of the quintic minus ``thr`` on a monotone bracket [lo, hi], where it takes ``flo`` and ``fhi`` (of
    opposite signs, or ``fhi`` zero): safeguarded Newton from the secant's point.

    It stops at a step of at most :data:`ROOT_TOL`. Near the root the quintic's value is known to its rounding
    only (a few 1e-16 of ``thr``), and a step of that noise over the slope is what Newton then makes; with a
    tolerance of 1e-16, a fifth of the roots took 10 to 19 steps, the bracket closing by halves, against 2 from
    the secant's point with :data:`ROOT_TOL` (3000 pieces around a crossing).
    """
    x = lo - flo * (hi - lo) / (fhi - flo)
    for _ in range(80):
        f = herm5(x, y0, y1, m0, m1, p0, p1) - thr
        if f == 0.0:
            return x
        if (f < 0) == (flo < 0):
            lo, flo = x, f
        else:
            hi = x
        d = _herm5_d(x, y0, y1, m0, m1, p0, p1)
        xn = x - f / d if d != 0.0 else 0.5 * (lo + hi)
        if not (lo < xn < hi):
            xn = 0.5 * (lo + hi)
        if abs(xn - x) <= ROOT_TOL:
            return xn
        x = xn
        if hi - lo <= ROOT_TOL:
            break
    return x


@jit_inline
def _node_terms(w, t, e):
    """One quadrature node's terms (weight ``w``, time ``t``, error ``e``) of ITAE, IAE, ISE and ITSE."""
    ae = abs(e)
    return w * t * ae, w * ae, w * e * e, w * t * e * e


@jit_inline
def _add_terms(acc, terms):
    """Terms ``(itae, iae, ise, itse)`` into the four integrals of ``acc``."""
    itae, iae, ise, itse = terms
    acc[I_ITAE] += itae
    acc[I_IAE] += iae
    acc[I_ISE] += ise
    acc[I_ITSE] += itse


@jit_inline
def _add_node(acc, w, t, e):
    """One quadrature node into the four integrals of ``acc``."""
    _add_terms(acc, _node_terms(w, t, e))


@jit
def _integrate(acc, t0, H, u, v, y0, y1, m0, m1, p0, p1, r0):
    """Gauss-Legendre on the sub-interval [u, v] of a piece where the error keeps its sign."""
    half = 0.5 * (v - u)
    mid = 0.5 * (u + v)
    for i in range(4):
        s = mid + half * GL_X[i]
        w = GL_W[i] * half * H
        t = t0 + s * H
        _add_node(acc, w, t, r0 - herm5(s, y0, y1, m0, m1, p0, p1))


@jit_inline
def is_quiet(y0, y1, m0, m1, r0):
    """A monotone piece with no level of SPEC section 7 between its ends: nothing to locate.

    ``m0, m1`` are the slopes times the piece's length; the test is on the
    cubic (the bump moves a value by the interpolation error only). Such a piece (the common
    case) only adds its four quadrature terms and may move the peak and the last
    exit from the band, both at its end. Written without branches (``&``, not
    ``and``), so that the kernel's lanes test it as SIMD vectors.
    """
    qa, qb = cubic_slope(y0, y1, m0, m1)
    sv = -qb / (2 * qa)  # inf or NaN where qa = 0: every comparison below is then False
    turns = (qa != 0.0) & (0.0 < sv) & (sv < 1.0) & ((qa * sv * sv + qb * sv + m0) * m0 <= 0.0)
    e0 = r0 - y0
    e1 = r0 - y1
    band = BAND * r0
    lo = RISE_LO * r0
    hi = RISE_HI * r0
    return ((m0 * m1 > 0.0) & (not turns) & (e0 * e1 > 0.0) & ((abs(e0) > band) == (abs(e1) > band))
            & (not ((y0 < lo) & (lo <= y1))) & (not ((y0 < hi) & (hi <= y1))))


@jit_inline
def piece_range(y0, y1, m0, m1, p0, p1):
    """Bounds ``(lo, hi)`` on the values of a quintic piece (scaled slopes ``m0, m1``, bump ``p0, p1``): its
    ends' range, widened by the most that the slopes and the bump add inside (:data:`SLOPE_BOUND`,
    :data:`BUMP_BOUND`) and by the rounding of a value there."""
    slack = SLOPE_BOUND * (abs(m0) + abs(m1)) + BUMP_BOUND * (abs(p0) + abs(p1)) + 1e-15 * (abs(y0) + abs(y1))
    return min(y0, y1) - slack, max(y0, y1) + slack


@jit_inline
def is_calm(lo, hi, r0, wmax, wmin):
    """A piece that may turn, but whose range ``[lo, hi]`` (:func:`piece_range`) holds no level of SPEC
    section 7 and no new extreme: below the peak so far ``wmax``, above the minimum after the load step
    ``wmin`` (NaN: not tracked). Nothing to locate, like a quiet piece (:func:`is_quiet`): its integrals are
    its quadrature (the error keeps its sign), and its turns cannot be extremes.

    The response's ripple: with the physical backlash (``pi``, 40 gain sets
    within +-30 % of Table 3) 57 % of the pieces that are not quiet, without
    backlash 40 %. Written without branches.
    """
    band = BAND * r0
    calm = (hi < wmax) & (not (lo <= wmin))
    for level in (r0, r0 - band, r0 + band, RISE_LO * r0, RISE_HI * r0):
        calm = calm & ((hi < level) | (lo > level))
    return calm


@jit_inline
def accumulate(acc, t0, t1, y0, y1, dy0, dy1, ddy0, ddy1, r0):
    """Add one quintic Hermite piece of ``wl`` on [t0, t1] to ``acc``: slopes ``dy0, dy1`` (rad/s^2) and
    curvatures ``ddy0, ddy1`` (rad/s^3) at its ends.

    Inlined into the engines' step loops for the common quiet piece; the rest
    goes to :func:`add_split`.
    """
    H = t1 - t0
    if H <= 0.0:
        return
    m0 = H * dy0
    m1 = H * dy1
    p0, p1 = bump(y0, y1, m0, m1, H * H * ddy0, H * H * ddy1)
    _add_piece(acc, t0, t1, H, y0, y1, m0, m1, p0, p1, r0)


@jit
def accumulate_cubic(acc, t0, t1, y0, y1, dy0, dy1, r0):
    """:func:`accumulate` for a cubic Hermite piece: values and slopes alone (sampled data)."""
    H = t1 - t0
    if H <= 0.0:
        return
    _add_piece(acc, t0, t1, H, y0, y1, H * dy0, H * dy1, 0.0, 0.0, r0)


@jit_inline
def _add_piece(acc, t0, t1, H, y0, y1, m0, m1, p0, p1, r0):
    """A piece (``H > 0``, scaled slopes ``m0, m1``, bump ``p0, p1``): quiet or calm, or split."""
    if not is_quiet(y0, y1, m0, m1, r0):
        lo, hi = piece_range(y0, y1, m0, m1, p0, p1)
        if not is_calm(lo, hi, r0, acc[I_WMAX], acc[I_WMIN]):
            add_split(acc, t0, H, y0, y1, m0, m1, p0, p1, r0)
            return
    add_quiet(acc, t0, t1, H, y0, y1, m0, m1, p0, p1, r0)


@jit_inline
def quiet_terms(t0, H, y0, y1, m0, m1, p0, p1, r0):
    """ITAE, IAE, ISE and ITSE over a quiet piece (:func:`is_quiet`; start ``t0``, length ``H``, scaled slopes
    ``m0, m1``, bump ``p0, p1``): 4-point Gauss-Legendre. Call-free, for the kernel's lanes."""
    itae = 0.0
    iae = 0.0
    ise = 0.0
    itse = 0.0
    for i in range(4):
        w = GL_W[i] * 0.5 * H
        t = t0 + GL_S[i] * H
        y = (GL_B[i, 0] * y0 + GL_B[i, 1] * m0 + GL_B[i, 2] * y1 + GL_B[i, 3] * m1 + GL_B[i, 4] * p0
             + GL_B[i, 5] * p1)
        a, b, c, d = _node_terms(w, t, r0 - y)
        itae += a
        iae += b
        ise += c
        itse += d
    return itae, iae, ise, itse


@jit_inline
def _extremes(acc, y, t):
    """``wl = y`` at time ``t`` into the running peak and the minimum after the load step."""
    if y > acc[I_WMAX]:
        acc[I_WMAX] = y
        acc[I_TPEAK] = t
    if y < acc[I_WMIN]:
        acc[I_WMIN] = y
        acc[I_TMIN] = t


@jit_inline
def add_quiet(acc, t0, t1, H, y0, y1, m0, m1, p0, p1, r0):
    """A quiet or calm piece (:func:`is_quiet`, :func:`is_calm`; ``H = t1 - t0 > 0``, scaled slopes ``m0, m1``,
    bump ``p0, p1``) into ``acc``."""
    _extremes(acc, y1, t1)
    if abs(r0 - y1) > BAND * r0:
        acc[I_TLAST] = t1
    _add_terms(acc, quiet_terms(t0, H, y0, y1, m0, m1, p0, p1, r0))


@jit
def add_split(acc, t0, H, y0, y1, m0, m1, p0, p1, r0):
    """A piece that is neither quiet nor calm (``H > 0``, scaled slopes ``m0, m1``, bump ``p0, p1``): split it
    into monotone parts."""
    r1, r2 = _critical_points(y0, y1, m0, m1)
    r1 = _refine_critical(r1, y0, y1, m0, m1, p0, p1)
    r2 = _refine_critical(r2, y0, y1, m0, m1, p0, p1)
    if r2 <= r1:
        r2 = 2.0
    if r1 < 1.0 and _add_turns(acc, t0, H, r1, r2, y0, y1, m0, m1, p0, p1, r0):
        return
    if r1 >= 1.0:
        _piece(acc, t0, H, 0.0, 1.0, y0, y1, m0, m1, p0, p1, r0)
    elif r2 >= 1.0:
        _piece(acc, t0, H, 0.0, r1, y0, y1, m0, m1, p0, p1, r0)
        _piece(acc, t0, H, r1, 1.0, y0, y1, m0, m1, p0, p1, r0)
    else:
        _piece(acc, t0, H, 0.0, r1, y0, y1, m0, m1, p0, p1, r0)
        _piece(acc, t0, H, r1, r2, y0, y1, m0, m1, p0, p1, r0)
        _piece(acc, t0, H, r2, 1.0, y0, y1, m0, m1, p0, p1, r0)


@jit
def _add_turns(acc, t0, H, r1, r2, y0, y1, m0, m1, p0, p1, r0):
    """A piece that turns at ``r1`` (and ``r2``; 2.0: none) and crosses no level: the extremes at its turns,
    as :func:`_piece` on its monotone parts would give them, and its integrals over the whole piece, as a quiet
    piece's (the error keeps its sign: the integrand is smooth). Returns False, adding nothing, where a level
    lies within the piece.

    Nothing to locate, so one quadrature instead of one a monotone part (the
    response's turns on its way up, about 180 pieces of 3333 without backlash).
    """
    band = BAND * r0
    lo = RISE_LO * r0
    hi = RISE_HI * r0
    ya = herm5(0.0, y0, y1, m0, m1, p0, p1)
    y_1 = herm5(r1, y0, y1, m0, m1, p0, p1)
    y_2 = herm5(r2, y0, y1, m0, m1, p0, p1) if r2 < 1.0 else ya
    yb = herm5(1.0, y0, y1, m0, m1, p0, p1)
    # the tests of _piece at every part's ends, the same on each: no root to find
    for y in (y_1, y_2, yb):
        if ((r0 - y > 0.0) != (r0 - ya > 0.0) or (r0 - y < 0.0) != (r0 - ya < 0.0)
                or (abs(r0 - y) > band) != (abs(r0 - ya) > band) or (y < lo) != (ya < lo) or (y < hi) != (ya < hi)):
            return False
    _extremes(acc, y_1, t0 + r1 * H)
    if r2 < 1.0:
        _extremes(acc, y_2, t0 + r2 * H)
    _extremes(acc, yb, t0 + H)
    if abs(r0 - yb) > band:
        acc[I_TLAST] = t0 + H
    _add_terms(acc, quiet_terms(t0, H, y0, y1, m0, m1, p0, p1, r0))
    return True


@jit
def _refine_critical(r, y0, y1, m0, m1, p0, p1):
    """A critical point ``r`` of the cubic (2.0: none) moved onto the quintic's: Newton steps on its slope,
    with the cubic's curvature (the bump's is of the order of the interpolation error, so each step gains that
    factor); kept where a step would leave (0, 1)."""
    if r >= 1.0 or (p0 == 0.0 and p1 == 0.0):
        return r
    qa, qb = cubic_slope(y0, y1, m0, m1)
    for _ in range(3):
        d2 = 2 * qa * r + qb
        if d2 == 0.0:
            break
        rn = r - _herm5_d(r, y0, y1, m0, m1, p0, p1) / d2
        if not (0.0 < rn < 1.0):
            break
        r = rn
    return r


@jit
def _critical_points(y0, y1, m0, m1):
    """The cubic's critical points in (0, 1), ascending; 2.0 stands for none."""
    qa, qb = cubic_slope(y0, y1, m0, m1)
    qc = m0
    r1 = 2.0
    r2 = 2.0
    if qa != 0.0:
        disc = qb * qb - 4 * qa * qc
        if disc > 0:
            sq = math.sqrt(disc)
            r1 = (-qb - sq) / (2 * qa)
            r2 = (-qb + sq) / (2 * qa)
            if r1 > r2:
                r1, r2 = r2, r1
    elif qb != 0.0:
        r1 = -qc / qb
    if not (0.0 < r1 < 1.0):
        r1, r2 = r2, 2.0
    if not (0.0 < r1 < 1.0):
        r1 = 2.0
    if not (0.0 < r2 < 1.0):
        r2 = 2.0
    return r1, r2


@jit
def _piece(acc, t0, H, sa, sb, y0, y1, m0, m1, p0, p1, r0):
    """One monotone piece [sa, sb] of the quintic: extrema, crossings, integrals."""
    band = BAND * r0
    ya = herm5(sa, y0, y1, m0, m1, p0, p1)
    yb = herm5(sb, y0, y1, m0, m1, p0, p1)
    _extremes(acc, yb, t0 + sb * H)
    thr = RISE_LO * r0
    if math.isnan(acc[I_T10]) and ya < thr <= yb:
        acc[I_T10] = t0 + H * _herm_root(sa, sb, ya - thr, yb - thr, thr, y0, y1, m0, m1, p0, p1)
    thr = RISE_HI * r0
    if math.isnan(acc[I_T90]) and ya < thr <= yb:
        acc[I_T90] = t0 + H * _herm_root(sa, sb, ya - thr, yb - thr, thr, y0, y1, m0, m1, p0, p1)
    if abs(r0 - yb) > band:
        acc[I_TLAST] = t0 + sb * H
    elif abs(r0 - ya) > band:
        edge = r0 - band if ya < r0 else r0 + band
        acc[I_TLAST] = t0 + H * _herm_root(sa, sb, ya - edge, yb - edge, edge, y0, y1, m0, m1, p0, p1)
    if (r0 - ya) * (r0 - yb) < 0.0:
        sr = _herm_root(sa, sb, ya - r0, yb - r0, r0, y0, y1, m0, m1, p0, p1)
        _integrate(acc, t0, H, sa, sr, y0, y1, m0, m1, p0, p1, r0)
        _integrate(acc, t0, H, sr, sb, y0, y1, m0, m1, p0, p1, r0)
    else:
        _integrate(acc, t0, H, sa, sb, y0, y1, m0, m1, p0, p1, r0)


@jit_inline
def mark_load_step(acc, t, wl):
    """The load torque steps at ``t`` (``wl`` then): from now on the minimum of ``wl`` is tracked."""
    acc[I_WMIN] = wl
    acc[I_TMIN] = t
    acc[I_IAE_LOAD] = acc[I_IAE]


@jit
def acc_init(acc):
    """An empty accumulator: integrals 0, crossings and the load step's minimum unset (NaN), peak 0 at t = 0."""
    acc[:] = 0.0
    acc[I_T10] = np.nan
    acc[I_T90] = np.nan
    acc[I_TLAST] = np.nan
    acc[I_WMIN] = np.nan
    acc[I_TMIN] = np.nan
    acc[I_TDIV] = np.nan
