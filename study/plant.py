"""The closed loop as a CasADi symbolic hybrid model: the single source of truth.

Everything numeric downstream (the per-mode matrices of the exact engine, the
switching surfaces, the CasADi-integrator cross-check, the python-control
linearisation) is derived here by CasADi's differentiation of one set of
symbolic expressions, never copied by hand.

State ``x`` (SPEC sections 2-5), in this order:

====  =========  ===============================================  =======
 idx  name       meaning                                          unit
====  =========  ===============================================  =======
 0    wm         motor speed                                      rad/s
 1    wl         load speed                                       rad/s
 2    theta_d    theta_m - theta_l, through gear and shaft        rad
 3    theta_b    gear-play position (physical model; else 0)      rad
 4    xi         integral of the speed error e = r - wm           rad
 5    q          actuator lag state (see below)                   N m
====  =========  ===============================================  =======

The actuator ``G(s) = exp(-Td s)/(1 + Tc s)`` acts on a controller output
``u = y + kd * dw/dt`` where ``y`` and ``w`` are linear in the state (SPEC
section 5). The loop therefore needs two delayed signals ``U = (a, b)``,

    a = y - (kd/Tc) w,        b = (kd/Tc) w,
    Tc dq/dt = -q + a(t - Td),  Tm = q + b(t - Td),

which realises ``Tm = G(s) u`` without differentiating anything: a step in
``w`` makes ``Tm`` jump at ``t = Td``. The plant and actuator matrices do not
depend on the gains; the gains enter only through the rows that map ``x`` to
``(a, b)``, so one discretisation serves every candidate gain set.

Modes are ``-1`` (gear in contact at ``-alpha``), ``0`` (in the play) and
``+1`` (contact at ``+alpha``). ``none`` has the single mode ``+1`` with no
play. Each mode leaves through guards ``g(x) = 0``, crossed from ``g < 0``.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from functools import cache, lru_cache

import casadi as ca
import numpy as np

from .model_spec import BACKLASH_MODELS, PlantParams
from .scenario import VARIANTS, check_choice

STATE_NAMES = ("wm", "wl", "theta_d", "theta_b", "xi", "q")
N_STATES = len(STATE_NAMES)
PARAM_NAMES = ("Jm", "Jl", "bm", "bl", "k", "b", "Td", "Tc", "alpha")
GAIN_NAMES = ("kp", "ki", "kp1", "kd1")
MODES = (-1, 0, 1)


@dataclass(frozen=True)
class Guard:
    """Leave ``mode`` for ``target`` when ``g(x)`` crosses zero upwards.

    ``reset_theta_b`` is the value the gear-play position takes on entry
    (physical model: exactly ``+-alpha``), or ``None``.
    """

    g: ca.SX
    target: int
    reset_theta_b: ca.SX | None


@dataclass(frozen=True)
class SymbolicLoop:
    """Symbolic closed loop for one backlash model and one variant."""

    backlash_model: str
    variant: str
    x: ca.SX
    U: ca.SX
    r: ca.SX
    p: ca.SX
    gains: ca.SX
    modes: tuple[int, ...]
    f: dict  # mode -> dx/dt (SX, affine in x, U, r)
    Ts: dict  # mode -> transmitted torque
    guards: dict  # mode -> list[Guard]
    a: ca.SX  # delayed signal a(x, r; gains)
    b: ca.SX  # delayed signal b(x, r; gains)
    kd: ca.SX  # derivative gain of the variant's w signal


def _controller(variant, x, r, gains):
    """Return ``(y, w, kd)`` with ``u = y + kd * dw/dt`` (SPEC section 5)."""
    kp, ki, kp1, kd1 = (gains[i] for i in range(4))
    wm, xi = x[0], x[4]
    e = r - wm
    c_out = kp * e + ki * xi  # C(s) e
    if variant == "pi":
        return c_out, ca.SX(0), ca.SX(0)
    if variant == "parallel":  # C e + P e
        return c_out + kp1 * e, e, kd1
    if variant == "feedback":  # C e - P wm
        return c_out - kp1 * wm, wm, -kd1
    # series: P(s) C(s) e = kp1 (kp e + ki xi) + kd1 (kp de/dt + ki e)
    return kp1 * c_out + kd1 * ki * e, kp * e, kd1


@cache
def symbolic_loop(backlash_model: str, variant: str) -> SymbolicLoop:
    """Build the symbolic hybrid closed loop (cached; parameters stay symbolic)."""
    check_choice("backlash model", backlash_model, BACKLASH_MODELS)
    check_choice("variant", variant, VARIANTS)
    x = ca.SX.sym("x", N_STATES)
    U = ca.SX.sym("U", 2)
    r = ca.SX.sym("r")
    p = ca.SX.sym("p", len(PARAM_NAMES))
    gains = ca.SX.sym("gains", 4)
    Jm, Jl, bm, bl, k, c, Td, Tc, alpha = (p[i] for i in range(len(PARAM_NAMES)))
    wm, wl, theta_d, theta_b, _xi, q = (x[i] for i in range(N_STATES))
    rel = wm - wl

    y, w, kd = _controller(variant, x, r, gains)
    a = y - (kd / Tc) * w
    b = (kd / Tc) * w
    Tm = q + U[1]

    def dynamics(Ts, dtheta_b):
        return ca.vertcat(
            (Tm - bm * wm - Ts) / Jm,
            (Ts - bl * wl) / Jl,
            rel,
            dtheta_b,
            r - wm,
            (-q + U[0]) / Tc,
        )

    f, Ts, guards = {}, {}, {}
    zero = ca.SX(0)
    if backlash_model == "none":
        modes = (1,)
        Ts[1] = k * theta_d + c * rel
        f[1] = dynamics(Ts[1], zero)
        guards[1] = []
    elif backlash_model == "deadzone":
        modes = MODES
        Ts[-1] = k * (theta_d + alpha) + c * rel
        Ts[0] = zero
        Ts[1] = k * (theta_d - alpha) + c * rel
        for m in modes:
            f[m] = dynamics(Ts[m], zero)
        guards[0] = [Guard(theta_d - alpha, 1, None), Guard(-alpha - theta_d, -1, None)]
        guards[1] = [Guard(alpha - theta_d, 0, None)]
        guards[-1] = [Guard(theta_d + alpha, 0, None)]
    else:  # physical: play in series with the damped shaft (Nordin et al. 1997)
        modes = MODES
        theta_s = theta_d - theta_b
        Ts_contact = k * theta_s + c * rel
        Ts[-1] = Ts_contact
        Ts[0] = zero
        Ts[1] = Ts_contact
        f[0] = dynamics(zero, rel + (k / c) * theta_s)
        f[1] = dynamics(Ts_contact, zero)
        f[-1] = dynamics(Ts_contact, zero)
        guards[0] = [Guard(theta_b - alpha, 1, alpha), Guard(-alpha - theta_b, -1, -alpha)]
        # separation: the contact torque would change sign
        guards[1] = [Guard(-Ts_contact, 0, None)]
        guards[-1] = [Guard(Ts_contact, 0, None)]
    return SymbolicLoop(backlash_model, variant, x, U, r, p, gains, modes, f, Ts, guards, a, b, kd)


def param_vector(plant: PlantParams, alpha: float) -> np.ndarray:
    """Numeric parameter vector in ``PARAM_NAMES`` order."""
    return np.array(_param_tuple(plant, float(alpha)))


@lru_cache(maxsize=256)
def _param_tuple(plant: PlantParams, alpha: float) -> tuple[float, ...]:
    d = plant.as_dict()  # a dict of the dataclass's fields: 18 us, twice a simulation without the cache
    return tuple(float(d[n]) for n in PARAM_NAMES[:-1]) + (alpha,)


@dataclass(frozen=True)
class ModeMatrices:
    """One mode's affine dynamics ``dx/dt = A x + B U + e r + f0``, SI units.

    ``Ts_row``/``Ts0``: transmitted torque ``Ts = Ts_row @ x + Ts0``.
    ``G``/``g0``: guard rows, ``g = G @ x + g0`` (one row per guard);
    ``targets``, ``resets`` (NaN: no reset of ``theta_b``).
    """

    mode: int
    A: np.ndarray
    B: np.ndarray
    e: np.ndarray
    f0: np.ndarray
    Ts_row: np.ndarray
    Ts0: float
    G: np.ndarray
    g0: np.ndarray
    targets: tuple[int, ...]
    resets: np.ndarray


@cache
def _matrix_functions(backlash_model: str, variant: str):
    """CasADi functions p -> per-mode matrices, and (p, gains) -> controller rows."""
    L = symbolic_loop(backlash_model, variant)
    zx, zU, zr = ca.DM.zeros(N_STATES), ca.DM.zeros(2), ca.DM(0)
    funcs = {}
    for m in L.modes:
        fm = L.f[m]
        outs = [ca.jacobian(fm, L.x), ca.jacobian(fm, L.U), ca.jacobian(fm, L.r)]
        f0 = ca.substitute(fm, ca.vertcat(L.x, L.U, L.r), ca.vertcat(zx, zU, zr))
        Tsr = ca.jacobian(L.Ts[m], L.x)
        Ts0 = ca.substitute(L.Ts[m], L.x, zx)
        gl = L.guards[m]
        if gl:
            gv = ca.vertcat(*[gd.g for gd in gl])
            G = ca.jacobian(gv, L.x)
            g0 = ca.substitute(gv, L.x, zx)
            rs = ca.vertcat(*[gd.reset_theta_b if gd.reset_theta_b is not None else ca.SX(np.nan) for gd in gl])
        else:
            G, g0, rs = ca.SX.zeros(0, N_STATES), ca.SX.zeros(0, 1), ca.SX.zeros(0, 1)
        funcs[m] = ca.Function(f"mode_{m + 1}", [L.p], outs + [f0, Tsr, Ts0, G, g0, rs])
    # dense outputs: the numeric buffers of controller_rows hold every entry, structural zeros included
    ctrl = ca.Function(
        "ctrl_rows",
        [L.p, L.gains],
        [ca.densify(ca.jacobian(sig, v)) for sig in (L.a, L.b) for v in (L.x, L.r)],
    )
    return funcs, ctrl


def mode_matrices(backlash_model: str, variant: str, p: np.ndarray) -> dict[int, ModeMatrices]:
    """Numeric matrices of every mode, by CasADi differentiation of the model (cached)."""
    return _mode_matrices(backlash_model, variant, tuple(float(v) for v in p))


@lru_cache(maxsize=256)
def _mode_matrices(backlash_model: str, variant: str, p: tuple) -> dict[int, ModeMatrices]:
    p = np.array(p)
    funcs, _ = _matrix_functions(backlash_model, variant)
    L = symbolic_loop(backlash_model, variant)
    out = {}
    for m, fn in funcs.items():
        A, B, e, f0, Tsr, Ts0, G, g0, rs = (np.array(v, dtype=float) for v in fn(p))
        out[m] = ModeMatrices(
            mode=m, A=A, B=B, e=e.ravel(), f0=f0.ravel(), Ts_row=Tsr.ravel(), Ts0=float(Ts0.ravel()[0]),
            G=G.reshape(-1, N_STATES), g0=g0.ravel(),
            targets=tuple(gd.target for gd in L.guards[m]), resets=rs.ravel(),
        )
    return out


@lru_cache(maxsize=256)
def _ctrl_map(backlash_model: str, variant: str, n: int):
    """The controller rows of n gain sets, ``p`` shared (not repeated n times)."""
    return _matrix_functions(backlash_model, variant)[1].map(n, [True, False], [False] * 4, {})


_buffers = threading.local()  # per thread: a CasADi buffer holds pointers to its arrays, and Dask runs threads


def _rows_buffer(backlash_model: str, variant: str, n: int):
    """This thread's CasADi buffer of the controller rows of n gain sets, with the arrays it reads and writes:
    the rows of ``a`` and of ``b`` into one (2n, 6) array and their direct terms into one (2n,) array, so that a
    caller that takes both signals' rows at once (the engine, the pole test) neither stacks nor copies them
    apart."""
    cache = getattr(_buffers, "by_key", None)
    if cache is None:
        cache = _buffers.by_key = {}
    key = (backlash_model, variant, n)
    if key not in cache:
        if len(cache) > 128:  # a GA's populations come in some 20 sizes, each for the kernel and the pole test:
            cache.clear()  # 16 entries were thrashed, a new buffer in most calls (about 30 us each)
        p, gains = np.zeros(len(PARAM_NAMES)), np.zeros((n, 4))
        C, D = np.zeros((2 * n, N_STATES)), np.zeros(2 * n)
        buf, evaluate = _ctrl_map(backlash_model, variant, n).buffer()
        buf.set_arg(0, memoryview(p))
        buf.set_arg(1, memoryview(gains))  # (n, 4) row-major is CasADi's (4, n) column-major
        for i, a in enumerate((C[:n], D[:n], C[n:], D[n:])):  # Ca, Da, Cb, Db
            buf.set_res(i, memoryview(a))
        cache[key] = (p, gains, C, D, buf, evaluate)
    return cache[key]


def stacked_controller_rows(backlash_model: str, variant: str, p: np.ndarray, gains: np.ndarray):
    """:func:`controller_rows` with both signals stacked: ``C`` (2n, 6), the rows of ``a`` then those of ``b``,
    and ``D`` (2n,), their direct terms, for gain sets ``gains`` (n, 4)."""
    gains = np.asarray(gains, dtype=float)
    gains = gains if gains.ndim == 2 else np.atleast_2d(gains)
    p_in, g_in, C, D, _buf, evaluate = _rows_buffer(backlash_model, variant, gains.shape[0])
    p_in[:] = p
    g_in[:] = gains
    evaluate()
    return C.copy(), D.copy()


def controller_rows(backlash_model: str, variant: str, p: np.ndarray, gains: np.ndarray):
    """Rows of the delayed signals for gain sets ``gains`` (shape (n, 4)).

    Returns ``Ca, Da, Cb, Db`` with ``a = Ca @ x + Da * r`` and
    ``b = Cb @ x + Db * r``; shapes (n, 6), (n,), (n, 6), (n,).

    Evaluated through CasADi's numeric buffers (``Function.buffer``), straight
    from and into numpy arrays, one buffer per thread and size kept between
    calls: converting to and from ``DM`` cost 29 us a call, a new buffer 11 us,
    a kept one 3 us (measured, one gain set).
    """
    C, D = stacked_controller_rows(backlash_model, variant, p, gains)
    n = D.shape[0] // 2
    return C[:n], D[:n], C[n:], D[n:]
