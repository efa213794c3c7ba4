"""Exact per-mode discretisation of the closed loop for the default engine.

Within one step of length ``h`` the two delayed signals ``U = (a, b)`` are
known from the past (the delay ``Td = m h`` is a whole number of steps): each
is the quintic Hermite interpolant of its stored values, one-sided slopes and
curvatures at the ends of the delayed interval. Writing the quintics' moving Taylor coefficients as
extra states turns each mode into an autonomous linear system

    dz/dt = M z,   z = (x, d_a[0..5], d_b[0..5], 1),

whose exact step map ``exp(M h)`` (``scipy.linalg.expm``) is computed once per
model, backlash reading, step and amplitude ``r0``. Steps that contain a mode
switch use the Taylor series of ``exp(M s)`` at arbitrary ``s <= h`` (degree
chosen per mode for a truncation error below ``TAYLOR_TOL``), both for the state and
for the switching functions, so every switch is located inside its step.

The two contact modes share their matrices (they differ in the constant term
only); the kernel relies on it to advance all contact lanes with one map, and
:func:`discretise` checks it. A mode's unused guard slot has a zero row and
``g0 = -1``, so it never fires.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import scipy.linalg

from .errors import StudyError, ToolError
from .plant import N_STATES, mode_matrices

NC = 6  # quintic: coefficients per delayed signal
MAX_GUARDS = 2
TAYLOR_TOL = 1e-13  # series truncation, relative to exp(M h): far inside the 1e-6 contract (bench/bench_kernel.py)


def hermite_matrix(n: int) -> np.ndarray:
    """Hermite data ``(f0, h f0', ..., h^n f0^(n), f1, h f1', ..., h^n f1^(n))`` -> coefficients of the
    polynomial ``p(s)`` of degree ``2 n + 1``, ``s = tau / h`` (n = 2: the engine's quintic pieces)."""
    N = 2 * n + 2
    V = np.zeros((N, N))  # row i: the i-th derivative at s = 0, row n + 1 + i: at s = 1, of each power s^q
    for i in range(n + 1):
        for q in range(i, N):
            fall = math.factorial(q) // math.factorial(q - i)  # d^i/ds^i s^q = fall s^(q - i)
            V[i, q] = fall if q == i else 0.0
            V[n + 1 + i, q] = fall
    return np.linalg.inv(V)


HERMITE5 = hermite_matrix(2)


@dataclass(frozen=True)
class Discretisation:
    """Arrays of the exact engine, indexed by mode slot ``mode + 1`` (``mode + 4`` under a load step).

    Attributes are numpy arrays consumed by :mod:`study.kernel`; a slot the
    backlash model does not use (``none`` has the contact slot only) holds a
    copy of the contact slot, so every slot is safe to read. ``S`` is 3 slots,
    or 6 with a load step.
    """

    h: float
    m: int  # delay in steps, Td = m h
    r0: float
    Phi: np.ndarray  # (S, 6, 6)
    GamH: np.ndarray  # (S, 6, 12) acting on the Hermite data of a, then of b
    H5: np.ndarray  # (6, 6) Hermite data -> quintic coefficients
    aff: np.ndarray  # (S, 6)
    A: np.ndarray  # (S, 6, 6)
    B: np.ndarray  # (S, 6, 2)
    c: np.ndarray  # (S, 6)  e r0 + f0
    K: np.ndarray  # (S,) Taylor degree
    ng: np.ndarray  # (S,) number of guards
    G: np.ndarray  # (S, 2, 6)
    g0: np.ndarray  # (S, 2)
    target: np.ndarray  # (S, 2) slot of the mode entered
    reset: np.ndarray  # (S, 2) theta_b on entry, NaN for none
    Ts_row: np.ndarray  # (S, 6)
    Ts0: np.ndarray  # (S,)


def delay_steps(Td: float, h: float) -> int:
    """Number of steps in the delay; ``h`` must divide ``Td`` (to 1e-9 relative)."""
    if not (h > 0 and math.isfinite(h)):
        raise StudyError(f"step h must be positive and finite, got {h}")
    m = round(Td / h)
    if m < 1 or abs(m * h - Td) > 1e-9 * Td:
        raise StudyError(
            f"step h = {h} s does not divide the delay Td = {Td} s; choose h = Td / n, e.g. {Td / max(1, round(Td / h))}"
        )
    return m


def _taylor_degree(Mh: np.ndarray, E: np.ndarray, h: float) -> int:
    """Degree after which every term of the series of exp(M h) is below ``TAYLOR_TOL`` of exp(M h).

    Measured on the actual terms: a norm bound would be very pessimistic here
    (the stiffness entries k/Jm dwarf the loop's eigenvalues).
    """
    scale = float(np.abs(E).max())
    term = np.eye(Mh.shape[0])
    with np.errstate(over="ignore", invalid="ignore"):  # a plant far too stiff for h: the error below says so
        for k in range(1, 120):
            term = term @ Mh / k
            top = float(np.abs(term).max())
            if not np.isfinite(top):
                break
            if top < TAYLOR_TOL * scale:
                return k + 2
    raise StudyError(f"the engine's step h = {h:g} s is too large for the Taylor series of this plant's mode maps; "
                     "reduce the model file's [numerics] h (h_pi for the pi variant)")


def _share_contact(out, K, ng, target, rows) -> None:
    """Give the ``-alpha`` contact the maps of the ``+alpha`` contact; fill unused slots with them.

    The two contacts have the same ``A`` and ``B`` (they differ in the constant
    term), so their ``Phi`` and ``GamH`` agree up to rounding in ``expm``;
    sharing one copy lets the kernel advance every contact lane with one map.
    """
    if 0 in rows:
        for name in ("Phi", "GamH", "A", "B"):
            if not np.allclose(out[name][0], out[name][2], rtol=1e-12, atol=1e-14 * np.abs(out[name][2]).max()):
                raise ToolError(f"internal: the two contact modes differ in {name}; the kernel assumes they share it")
            out[name][0] = out[name][2]
    for s in (0, 1):
        if s not in rows:
            for name in ("Phi", "GamH", "aff", "A", "B", "c", "Ts_row"):
                out[name][s] = out[name][2]
            out["Ts0"][s] = out["Ts0"][2]
            K[s] = K[2]
            ng[s] = 0
            target[s] = 2
            rows[s] = rows[2]


def augmented_generator(A, B, c, h: float, nc: int) -> np.ndarray:
    """The generator of one step's exact map: ``x' = A x + B (a, b) + c`` with each delayed signal a polynomial
    of ``nc`` coefficients in ``s = tau / h`` that moves with the step, and the constant; ``expm(M h)`` of the
    result is the map of the state ``(x, a's coefficients, b's, 1)``."""
    n = A.shape[0]
    ia, ib, ic = n, n + nc, n + 2 * nc
    M = np.zeros((ic + 1, ic + 1))
    M[:n, :n] = A
    M[:n, ia] = B[:, 0]
    M[:n, ib] = B[:, 1]
    shift = np.diag(np.arange(1.0, nc), 1) / h  # d/dtau of the moving polynomial coefficients
    M[ia:ib, ia:ib] = shift
    M[ib:ic, ib:ic] = shift
    M[:n, ic] = c
    return M


def _mode_block(mats, n, h, r0, load_nm, Jl):
    """Maps of the three mode slots, with a load torque ``load_nm`` (N m) on the load."""
    out = {
        name: np.zeros(shape)
        for name, shape in {
            "Phi": (3, n, n), "GamH": (3, n, 2 * NC), "aff": (3, n), "A": (3, n, n), "B": (3, n, 2),
            "c": (3, n), "G": (3, MAX_GUARDS, n), "g0": (3, MAX_GUARDS),
            "reset": (3, MAX_GUARDS), "Ts_row": (3, n), "Ts0": (3,),
        }.items()
    }
    out["g0"][:] = -1.0  # unused guard slots never fire
    K = np.zeros(3, np.int64)
    ng = np.zeros(3, np.int64)
    target = np.zeros((3, MAX_GUARDS), np.int64)
    load = np.zeros(n)
    load[1] = -load_nm / Jl  # opposes the motion of the load when positive (SPEC section 9)
    ia, ib, ic = n, n + NC, n + 2 * NC
    rows = {}
    for mode, mm in mats.items():
        s = mode + 1
        c = mm.e * r0 + mm.f0 + load
        M = augmented_generator(mm.A, mm.B, c, h, NC)
        E = scipy.linalg.expm(M * h)
        # a state held constant in this mode (theta_b in contact) stays bit-exact
        for i in np.flatnonzero(~M.any(axis=1)):
            E[i] = 0.0
            E[i, i] = 1.0
        out["Phi"][s] = E[:n, :n]
        out["GamH"][s, :, 0:NC] = E[:n, ia:ib] @ HERMITE5
        out["GamH"][s, :, NC:2 * NC] = E[:n, ib:ic] @ HERMITE5
        out["aff"][s] = E[:n, ic]
        out["A"][s], out["B"][s], out["c"][s] = mm.A, mm.B, c
        K[s] = _taylor_degree(M * h, E, h)
        out["Ts_row"][s], out["Ts0"][s] = mm.Ts_row, mm.Ts0
        ng[s] = len(mm.targets)
        for i, tg in enumerate(mm.targets):
            out["G"][s, i], out["g0"][s, i] = mm.G[i], mm.g0[i]
            target[s, i] = tg + 1
            out["reset"][s, i] = mm.resets[i]
        rows[s] = M * h
    _share_contact(out, K, ng, target, rows)
    return out, K, ng, target


@lru_cache(maxsize=64)
def _discretise(params_key: tuple, backlash_model: str, h: float, r0: float, load_nm: float) -> Discretisation:
    p = np.array(params_key, dtype=float)
    m = delay_steps(p[6], h)
    mats = mode_matrices(backlash_model, "pi", p)
    blocks = [_mode_block(mats, N_STATES, h, r0, 0.0, p[1])]
    if load_nm != 0.0:
        # slots 3-5: the same modes under the load, entered at the load step; their switches stay among them
        loaded = _mode_block(mats, N_STATES, h, r0, load_nm, p[1])
        loaded[3][:] += 3
        blocks.append(loaded)
    out = {name: np.concatenate([b[0][name] for b in blocks]) for name in blocks[0][0]}
    K, ng, target = (np.concatenate([b[i] for b in blocks]) for i in (1, 2, 3))
    return Discretisation(h=h, m=m, r0=r0, K=K, ng=ng, target=target, H5=HERMITE5, **out)


def discretise(params: np.ndarray, backlash_model: str, h: float, r0: float, load_nm: float = 0.0) -> Discretisation:
    """Exact per-mode maps for a parameter vector (``plant.PARAM_NAMES`` order).

    With a load torque ``load_nm`` (N m), slots 3-5 hold the same modes under
    that load. Cached on its arguments: a population of gain sets shares one result.
    """
    return _discretise(tuple(float(v) for v in params), backlash_model, float(h), float(r0), float(load_nm))
