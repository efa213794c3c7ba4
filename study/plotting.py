"""Figures of a step response: speeds and torques, the periods in the play shaded."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np


def play_intervals(t: np.ndarray, mode: np.ndarray) -> list[tuple[float, float]]:
    """Time intervals (s) during which the gear is in the play (``mode == 0``)."""
    inside = mode == 0
    out, start = [], None
    for ti, flag in zip(t, inside):
        if flag and start is None:
            start = ti
        elif not flag and start is not None:
            out.append((start, ti))
            start = None
    if start is not None:
        out.append((start, t[-1]))
    return out


def plot_response(resp, path, fmt: str = "png"):
    """Load and motor speed (with the reference) over motor and transmitted torque."""
    P = resp.params
    fig, (ax1, ax2) = plt.subplots(2, 1, sharex=True, figsize=(8, 6), constrained_layout=True)
    for a, b in play_intervals(resp.t, resp.mode):
        for ax in (ax1, ax2):
            ax.axvspan(a, b, color="0.85", lw=0)
    ax1.axhline(P["r0"], color="0.4", lw=0.8, ls="--", label="reference $r_0$")
    ax1.plot(resp.t, resp.wl, label=r"load speed $\omega_l$")
    ax1.plot(resp.t, resp.wm, lw=0.8, label=r"motor speed $\omega_m$")
    ax1.set_ylabel("speed (rad/s)")
    ax1.legend(loc="lower right")
    m = resp.metrics
    if m.get("itae") is not None:
        ax1.set_title(f"{P['variant']}, {P['backlash_model']} backlash {P['backlash_deg']} deg: "
                      f"ITAE {m['itae']:.4f}, overshoot {m['overshoot_pct']:.2f} %")
    else:
        ax1.set_title(f"{P['variant']}, {P['backlash_model']} backlash: diverged")
    ax2.plot(resp.t, resp.Tm, label="motor torque $T_m$")
    ax2.plot(resp.t, resp.Ts, lw=0.8, label="transmitted torque $T_s$")
    ax2.set_ylabel("torque (N m)")
    ax2.set_xlabel("time (s)")
    ax2.legend(loc="upper right")
    if any(True for _ in play_intervals(resp.t, resp.mode)):
        ax2.text(0.01, 0.03, "shaded: gear in the play", transform=ax2.transAxes, fontsize=8, color="0.3")
    fig.savefig(path, format=fmt, dpi=120)
    plt.close(fig)
