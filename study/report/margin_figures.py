"""The loop gain at the motor-speed cut, delay exact beside Pade: a Bode plot with the margins marked.

For ``backlash-study margins --plot``; returns the ``matplotlib`` figure, saving is the caller's.
"""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np

from .. import frequency, linear
from .figures import STYLE

BODE_OMEGA = (1.0, 3000.0, 2000)  # rad/s: from the integral action to well past the shaft's resonance


def fig_loop_bode(plant, variant: str, gains, title: str | None = None):
    """|L(jw)| and its phase, the delay exact (:mod:`study.frequency`) and by Pade (:mod:`study.linear`).

    The gain and phase crossovers of the exact loop are marked, with the gain
    margin, phase margin and sensitivity peak of :func:`study.frequency.margins`
    in the title.
    """
    w = np.logspace(np.log10(BODE_OMEGA[0]), np.log10(BODE_OMEGA[1]), BODE_OMEGA[2])
    exact = frequency.open_loop_response(plant, variant, gains, w)
    pade = linear.open_loop(plant, variant, gains).frequency_response(w).complex.ravel()
    m = frequency.margins(plant, variant, gains)
    with plt.rc_context(STYLE):
        fig, (ax_mag, ax_ph) = plt.subplots(2, 1, sharex=True, figsize=(6.4, 5.0))
        for L, label, style in ((exact, "delay exact", "-"), (pade, f"Pade({linear.PADE_ORDER})", "--")):
            ax_mag.semilogx(w, 20 * np.log10(np.abs(L)), style, label=label)
            ax_ph.semilogx(w, np.degrees(np.unwrap(np.angle(L))), style, label=label)
        ax_mag.axhline(0.0, color="0.5", lw=0.8)
        ax_ph.axhline(-180.0, color="0.5", lw=0.8)
        for key in ("gain_crossover_rad_s", "phase_crossover_rad_s"):
            if np.isfinite(m[key]):
                for ax in (ax_mag, ax_ph):
                    ax.axvline(m[key], color="tab:red", lw=0.8, ls=":")
        ax_mag.set_ylabel("|L| (dB)")
        ax_ph.set_ylabel("phase of L (deg)")
        ax_ph.set_xlabel("frequency (rad/s)")
        ax_mag.legend(loc="lower left")
        fig.suptitle(title or f"{variant}: GM {m['gain_margin_db']:.3g} dB, PM {m['phase_margin_deg']:.3g} deg, "
                     f"delay margin {1e3 * m['delay_margin_s']:.3g} ms, Ms {m['sensitivity_peak']:.3g}")
        fig.tight_layout()
    return fig
