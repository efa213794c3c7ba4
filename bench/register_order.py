"""How long a step a higher-order register of the delayed signals allows: a design measurement, not in ``make bench``.

The exact engine reads the delayed signals ``a``, ``b`` from a register of
quintic Hermite pieces (values, slopes and curvatures at the grid points): its
error, of order ``(omega h)^6``, is what bounds the step (``bench_step.py``:
``Td/2`` leaves the contract). A register of degree ``2 n + 1`` (``n`` = 3: the
septic, with the third derivatives) errs as ``(omega h)^8``. This script
measures what that buys, on the loop without backlash (one mode, linear: the
case whose ringing carries the register's error furthest, README "Accuracy"):

- the state is advanced exactly over each step, by the matrix exponential of
  the plant with the step's input polynomial (the engine's augmented map);
- the register's entries at a grid point are the signals' one-sided
  derivatives up to order ``n``, from the state and the delayed data (the
  right limits where the delayed signals jump or kink, as in the engine);
- the integrals are taken on the exact solution in each step (8-point
  Gauss-Legendre, the step split at the error's zeros), so that the register
  is the only approximation.

It prints, for each register order and step, the worst relative error of ITAE,
IAE, ISE and ITSE over a few gain sets against the solve_ivp oracle (the
metrics' own quadrature of the engine, a quintic curve of ``wl``, would need
the same order: not modelled here).

Example::

    .venv/bin/python bench/register_order.py
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np
import scipy.linalg
from scipy.optimize import brentq

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))

from oracle import simulate_oracle  # noqa: E402

import study  # noqa: E402
from study.discretise import augmented_generator, hermite_matrix  # noqa: E402
from study.plant import controller_rows, mode_matrices, param_vector  # noqa: E402

GL_X, GL_W = np.polynomial.legendre.leggauss(8)
GL_S = 0.5 + 0.5 * GL_X  # nodes on [0, 1]
INTEGRALS = ("itae", "iae", "ise", "itse")


class Loop:
    """The loop without backlash: ``x' = A x + B U(t - Td) + c``, ``U = C x + D``, on steps of ``h``."""

    def __init__(self, model, variant: str, gains, h: float, n: int):
        p = param_vector(model.plant, 0.0)
        mm = mode_matrices("none", variant, p)[1]
        Ca, Da, Cb, Db = controller_rows("none", variant, p, np.array([gains], float))
        self.A, self.B, self.c = mm.A, mm.B, mm.e + mm.f0  # r0 = 1
        self.C, self.D = np.vstack([Ca, Cb]), np.array([Da[0], Db[0]])
        self.h, self.n, self.m = h, n, round(model.plant.Td / h)
        self.H = hermite_matrix(n)
        N = 2 * n + 2  # coefficients of each delayed signal's polynomial in the step fraction
        nx = self.A.shape[0]
        M = augmented_generator(self.A, self.B, self.c, h, N)  # the engine's, with N coefficients a signal
        self.M, self.nx, self.N = M, nx, N
        self.E = scipy.linalg.expm(M * h)
        self.E_nodes = np.array([scipy.linalg.expm(M * h * s)[1] for s in GL_S])  # wl at the nodes

    def derivatives(self, x, delayed):
        """The signals' derivatives 0..n (rows) at a point of state ``x`` whose delayed signals have the
        derivatives ``delayed`` (n + 1, 2)."""
        out = np.zeros((self.n + 1, 2))
        out[0] = self.C @ x + self.D
        xd = self.A @ x + self.B @ delayed[0] + self.c
        for i in range(1, self.n + 1):
            out[i] = self.C @ xd
            xd = self.A @ xd + self.B @ delayed[i]
        return out

    def run(self, horizon: float):
        """The four integrals of ``r0 - wl`` (r0 = 1) over ``horizon`` (a whole number of steps)."""
        n_steps = round(horizon / self.h)
        nx, n, h = self.nx, self.n, self.h
        # register entries at grid points j >= 0: (left, right) limits of the derivatives 0..n of a and b
        left = np.zeros((n_steps + 1, n + 1, 2))
        right = np.zeros((n_steps + 1, n + 1, 2))
        zero = np.zeros((n + 1, 2))
        x = np.zeros(nx)
        right[0] = self.derivatives(x, zero)  # U(0-) = 0 (left stays 0): the step of r at t = 0
        scale = h ** np.arange(n + 1)[:, None]  # d/ds = h d/dt
        acc = dict.fromkeys(INTEGRALS, 0.0)
        for k in range(n_steps):
            j = k - self.m
            a0 = right[j] if j >= 0 else zero
            a1 = left[j + 1] if j + 1 >= 0 else zero
            data = np.concatenate([a0 * scale, a1 * scale])  # (N, 2)
            coef = self.H @ data  # (N, 2): each signal's polynomial in s over the step
            z = np.concatenate([x, coef[:, 0], coef[:, 1], [1.0]])
            zn = self.E @ z
            self._integrate(acc, k * h, z, zn[1])
            x = zn[:nx]
            dl = a1  # the delayed signals' derivatives at the step's end, left of it
            dr = right[j + 1] if j + 1 >= 0 else zero  # right of it (a jump or kink one delay back)
            left[k + 1] = self.derivatives(x, dl)
            right[k + 1] = self.derivatives(x, dr)
        return acc

    def _wl(self, z, s):
        return (scipy.linalg.expm(self.M * self.h * s) @ z)[1]

    def _integrate(self, acc, t0, z, wl_end):
        """The step's integrals, from its start ``z`` and end ``wl_end``, split where ``1 - wl`` changes sign."""
        e0, e1 = 1.0 - z[1], 1.0 - wl_end
        e_nodes = 1.0 - self.E_nodes @ z
        if np.all(np.sign(np.r_[e0, e_nodes, e1]) == np.sign(e0)):
            self._add(acc, t0, GL_S, 0.5 * GL_W, e_nodes)
            return
        # the error's zeros in the step: between samples of a sign change (at most one each, this smooth)
        s = np.r_[0.0, GL_S, 1.0]
        e = np.r_[e0, e_nodes, e1]
        roots = [brentq(lambda u: 1.0 - self._wl(z, u), s[i], s[i + 1], xtol=1e-15)
                 for i in range(len(s) - 1) if e[i] * e[i + 1] < 0.0]
        cuts = [0.0, *roots, 1.0]
        for u, v in zip(cuts[:-1], cuts[1:]):
            nodes = u + (v - u) * GL_S
            self._add(acc, t0, nodes, 0.5 * (v - u) * GL_W, np.array([1.0 - self._wl(z, sg) for sg in nodes]))

    def _add(self, acc, t0, nodes, weights, err):
        """Quadrature nodes (fractions of the step), their weights (on [0, 1]) and errors into the integrals."""
        t = t0 + nodes * self.h
        w = weights * self.h
        acc["itae"] += float(np.sum(w * t * np.abs(err)))
        acc["iae"] += float(np.sum(w * np.abs(err)))
        acc["ise"] += float(np.sum(w * err * err))
        acc["itse"] += float(np.sum(w * t * err * err))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--variant", default="pi", choices=("pi", "parallel", "feedback", "series"))
    parser.add_argument("--gain-sets", type=int, default=8, help="Table 3's and n - 1 drawn within +-30 %% (8)")
    parser.add_argument("--seed", type=int, default=7)
    args = parser.parse_args(argv)
    model = study.load_model()
    Td = model.plant.Td
    horizon = math.floor(5.0 / Td + 1e-9) * Td  # a whole number of every step tried (4.998 s for Td = 6 ms)
    g = np.array(model.published_gains)
    gain_sets = [g, *(g * np.random.default_rng(args.seed).uniform(0.7, 1.3, (args.gain_sets - 1, 4)))]
    params = model.plant.as_dict()
    refs = [simulate_oracle(params, args.variant, tuple(gs), "none", 0.0, horizon).metrics for gs in gain_sets]
    kept = [i for i, ref in enumerate(refs) if ref["itae"] is not None]  # a gain set that diverges has no integrals
    n_drawn = len(gain_sets) - 1
    gain_sets, refs = [gain_sets[i] for i in kept], [refs[i] for i in kept]
    if not gain_sets:
        print(f"{args.variant}: every gain set diverges without backlash (Table 3's and {n_drawn} drawn within "
              "+-30 %): nothing to measure")
        return 0
    divisors = (6, 4, 3, 2, 1)
    print(f"loop without backlash, {args.variant}, {horizon:g} s, {len(gain_sets)} gain sets (Table 3's and those "
          f"of {n_drawn} drawn within +-30 % that do not diverge, seed {args.seed}): the worst relative error of ITAE, "
          "IAE, ISE and ITSE against the oracle\n")
    print("| register | " + " | ".join(f"h = Td/{d}" for d in divisors) + " |")
    print("|---|" + "---|" * len(divisors))
    for n, name in ((2, "quintic (the engine's)"), (3, "septic")):
        row = []
        for d in divisors:
            worst = 0.0
            for gs, ref in zip(gain_sets, refs):
                acc = Loop(model, args.variant, gs, Td / d, n).run(horizon)
                worst = max(worst, *(abs(acc[k] / ref[k] - 1.0) for k in INTEGRALS))
            row.append(f"{worst:.1e}")
        print(f"| {name} | " + " | ".join(row) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
