"""The identification figure (docs/identify.md): measured against fitted frequency response of every
used level (amplitude and phase per gauge), the backbone that k_N bends, and the residuals."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .base import finish, plain_ticks, plt


def backbone(k: float, m: float, beta_1: float, q: float, gamma_1: float, amplitudes: np.ndarray) -> np.ndarray:
    """Backbone frequency (Hz) at modal amplitude A (m): the omega where the real part of the
    dynamic stiffness vanishes, m omega^2 = k + beta_1 cos(q pi/2) omega^q + (3/4) gamma_1 A^2
    (docs/identify.md, eq. HB), by bisection on omega in (0, 10 sqrt(k/m))."""
    out = np.full(amplitudes.shape, np.nan)
    for i, a in enumerate(amplitudes):
        def real(w):
            return k + beta_1 * math.cos(q * math.pi / 2) * w**q + 0.75 * gamma_1 * a * a - m * w * w
        lo, hi = 1e-6, 10.0 * math.sqrt(k / m)
        if real(lo) <= 0.0 or real(hi) >= 0.0:
            continue
        for _ in range(80):
            mid = 0.5 * (lo + hi)
            if real(mid) > 0.0:
                lo = mid
            else:
                hi = mid
        out[i] = 0.5 * (lo + hi) / (2.0 * math.pi)
    return out


def plot_identification(result, path: str | Path | None = None):
    """Four panels: |strain / F0| and phase against frequency per gauge (measured dots, fitted
    crosses), the backbone with each level's (f, |U|), the residual of every gauge against time."""
    fig, axes = plt.subplots(2, 2, figsize=(11, 7.5))
    amp_ax, phase_ax, bone_ax, res_ax = axes.ravel()
    fits = result.level_fits
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    if fits:
        gauges = fits[0].measured.size
        for g in range(gauges):
            f = np.array([lf.use.frequency for lf in fits])
            order = np.argsort(f, kind="stable")
            meas = np.array([lf.measured[g] / lf.force for lf in fits])
            fit = np.array([lf.fitted[g] / lf.force for lf in fits])
            c = colours[g % len(colours)]
            amp_ax.plot(f[order], 1e6 * np.abs(meas[order]), "o", color=c, ms=4, label=f"gauge {g} measured")
            amp_ax.plot(f[order], 1e6 * np.abs(fit[order]), "x", color=c, ms=6, label=f"gauge {g} fitted")
            phase_ax.plot(f[order], np.degrees(np.angle(meas[order])), "o", color=c, ms=4)
            phase_ax.plot(f[order], np.degrees(np.angle(fit[order])), "x", color=c, ms=6)
    amp_ax.set(xlabel="frequency (Hz)", ylabel="|strain / F1| (microstrain/N)",
               title="frequency response: measured (o) and fitted (x)")
    amp_ax.legend(fontsize=7, ncol=2)
    phase_ax.set(xlabel="frequency (Hz)", ylabel="phase of strain / F1 (degrees)", title="phase")
    s1 = result.stage1
    modal = s1.modal
    if fits:
        m = s1.levels[0].modal_mass
        est = result.estimates
        length = 2.0 * modal["beta_1"] / s1.estimates["load.viscous_coefficient"].value \
            if s1.estimates["load.viscous_coefficient"].value else 0.22
        k = modal["k"] + (est["load.linear_stiffness"].value - s1.estimates["load.linear_stiffness"].value) * length / 2
        beta_1 = est["load.viscous_coefficient"].value * length / 2
        gamma_1 = 3.0 * length * est["load.cubic_stiffness"].value / 8.0
        q = est["load.order"].value
        u = np.array([abs(lf.amplitude) for lf in fits])
        grid = np.linspace(0.0, 1.2 * max(u.max(), 1e-12), 60)
        bone_ax.plot(backbone(k, m, beta_1, q, gamma_1, grid), 1e6 * grid, "-", color="k",
                     label="backbone of the fit (Re Z = 0)")
        bone_ax.plot(backbone(k, m, beta_1, q, 0.0, grid), 1e6 * grid, ":", color="0.5", label="the same with k_N = 0")
        bone_ax.plot([lf.use.frequency for lf in fits], 1e6 * u, "o", ms=4, label="levels (f, |U|)")
        bone_ax.legend(fontsize=7)
    bone_ax.set(xlabel="frequency (Hz)", ylabel="modal amplitude |U| (um)", title="backbone: the softening of k_N")
    residuals = iter(result.residuals)  # log by log, gauge by gauge, as identify lists them
    for key, measured in result.measured.items():
        for g in range(measured.shape[0]):
            r = next(residuals)
            res_ax.plot(1e6 * (result.fitted[key][g] - measured[g]), lw=0.4, color=colours[g % len(colours)],
                        label=f"{r.name}: rms {1e6 * r.rms:.3g}, noise {1e6 * r.noise:.3g}")
    res_ax.set(xlabel="fitted sample", ylabel="fitted - measured strain (microstrain)", title="residuals")
    res_ax.legend(fontsize=7)
    plain_ticks(amp_ax, phase_ax, bone_ax, res_ax)
    return finish(fig, path)
