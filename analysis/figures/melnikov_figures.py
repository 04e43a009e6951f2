"""Figures of the Melnikov criterion (docs/melnikov.md, docs/model.md section 5): the unperturbed
phase portrait with its heteroclinic orbit (the study's figure 2) and the threshold maps over a
granular-load parameter and the drive frequency (figure 9)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.colors import LogNorm

from granbeam.fmu_model.errors import ParameterError
from granbeam.fmu_model.presets import Preset

from ..melnikov import ThresholdMap, heteroclinic_orbit
from .base import engineering_scale, finish, plain_ticks, plt


def portrait_units(preset: Preset) -> tuple[float, str, float, str]:
    """(displacement scale, label, velocity scale, label) of the phase portrait."""
    if preset.physical:
        return 1e6, "U (um)", 1e3, "dU/dt (mm/s)"
    return 1.0, "u (per unit mass)", 1.0, "du/dt (per unit mass)"


def plot_phase_portrait(preset: Preset, path: Path | None, title: str = "") -> Path:
    """Figure 2: level curves of the energy u'^2/2 + omega_0^2 u^2/2 - gamma u^4/4 of the
    unperturbed oscillator, the centre, the two saddles at +-omega_0/sqrt(gamma) and the
    heteroclinic orbits joining them (``granbeam.analysis.melnikov.heteroclinic_orbit``)."""
    oscillator = preset.oscillator
    w0, gamma = oscillator.natural_frequency, oscillator.gamma
    if not gamma > 0.0:
        raise ParameterError("gamma", gamma, "> 0, a softening cubic (no saddles otherwise)")
    a = w0 / math.sqrt(gamma)
    peak = a * w0 / math.sqrt(2.0)  # omega_0^2 / sqrt(2 gamma)
    x_scale, x_label, v_scale, v_label = portrait_units(preset)
    u = np.linspace(-1.6 * a, 1.6 * a, 601)
    v = np.linspace(-1.8 * peak, 1.8 * peak, 601)
    uu, vv = np.meshgrid(u, v)
    energy = 0.5 * vv**2 + 0.5 * w0**2 * uu**2 - 0.25 * gamma * uu**4
    saddle = w0**4 / (4.0 * gamma)
    fig, ax = plt.subplots(figsize=(7.0, 5.2))
    levels = saddle * np.array([-1.5, -0.8, -0.3, 0.1, 0.3, 0.55, 0.8, 0.95, 1.1, 1.4, 2.0])
    ax.contour(uu * x_scale, vv * v_scale, energy, levels=np.sort(levels), colors="0.55", linewidths=0.7,
               negative_linestyles="solid")
    t = np.linspace(-12.0, 12.0, 2001) * math.sqrt(2.0) / w0
    orbit_u, orbit_v = heteroclinic_orbit(t, w0, gamma)
    for sign in (1.0, -1.0):
        ax.plot(sign * orbit_u * x_scale, sign * orbit_v * v_scale, color="C3", lw=1.8,
                label="heteroclinic orbits" if sign > 0 else None)
    ax.plot([-a * x_scale, a * x_scale], [0.0, 0.0], "o", color="k", ms=6,
            label=f"saddles at +-omega_0/sqrt(gamma) = +-{a * x_scale:.4g}{' um' if preset.physical else ''}")
    ax.plot([0.0], [0.0], "+", color="k", ms=10, mew=1.5, label="centre")
    ax.axhline(peak * v_scale, color="C3", ls=":", lw=0.8)
    ax.annotate(f"peak velocity omega_0^2/sqrt(2 gamma) = {peak * v_scale:.4g}"
                f"{' mm/s' if preset.physical else ''}", xy=(0.0, peak * v_scale),
                xytext=(0.0, 1.12 * peak * v_scale), ha="center", fontsize=8, color="C3")
    ax.set_xlim(u[0] * x_scale, u[-1] * x_scale)
    ax.set_ylim(v[0] * v_scale, v[-1] * v_scale)
    ax.set_xlabel(x_label)
    ax.set_ylabel(v_label)
    units = (" rad/s", " 1/(m^2 s^2)") if preset.physical else ("", "")
    ax.set_title(title or f"unperturbed phase portrait (figure 2), {preset.name}\n"
                 f"omega_0 = {w0:.5g}{units[0]}, gamma = {gamma:.4g}{units[1]}, "
                 "no damping, no drive", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower left")
    plain_ticks(ax)
    return finish(fig, path)


def _parameter_axis(result: ThresholdMap) -> tuple[float, str]:
    """The factor that scales the map's parameter values to plain ticks, and the axis label
    naming that scale and the unit (e.g. 'k_N (1e15 N/m^4)')."""
    plane = result.plane
    if plane.unit == "1":
        return 1.0, plane.symbol
    factor, unit = engineering_scale(result.parameter_values, plane.unit)
    return factor, f"{plane.symbol} ({unit})"


def _draw_map(ax, result: ThresholdMap, norm, mark_label: str | None):
    factor, label = _parameter_axis(result)
    values = result.parameter_values * factor
    f0 = result.drive_force
    mesh = ax.pcolormesh(result.frequencies, values, f0, shading="auto", cmap="viridis", norm=norm)
    low, high = float(np.min(f0)), float(np.max(f0))
    decades = np.arange(math.floor(math.log10(low)), math.ceil(math.log10(high)) + 1)
    levels = np.array([m * 10.0**d for d in decades for m in (1.0, 2.0, 5.0)])
    levels = levels[(levels > low) & (levels < high)]
    if levels.size >= 2:
        contours = ax.contour(result.frequencies, values, f0, levels=levels, colors="white", linewidths=0.6)
        ax.clabel(contours, fmt="%g N", fontsize=7)
    if result.base_frequency is not None:
        ax.plot([result.base_frequency], [result.base_value * factor], "r*", ms=11, label=mark_label)
        if mark_label:
            ax.legend(loc="upper left", fontsize=8)
    ax.set_xlabel("drive frequency f (Hz)")
    ax.set_ylabel(label)
    plain_ticks(ax)
    return mesh


def plot_threshold_map(result: ThresholdMap, path: Path | None, title: str) -> Path:
    """One plane: heat map of the Melnikov F0 (N, log colour scale) over frequency and the
    parameter, contours in N, the preset's point marked."""
    f0 = result.drive_force
    fig, ax = plt.subplots(figsize=(7.2, 5.0))
    mesh = _draw_map(ax, result, LogNorm(vmin=float(np.min(f0)), vmax=float(np.max(f0))), "experiment preset")
    fig.colorbar(mesh, ax=ax, label="Melnikov threshold F0 (N)")
    ax.set_title(title, fontsize=10)
    return finish(fig, path)


def plot_threshold_maps(results: Sequence[ThresholdMap], path: Path | None, title: str) -> Path:
    """Figure 9 as one figure: the planes in a 2 x 2 grid (in the order given), one shared
    logarithmic colour scale of F0 (N), parameter axes in scaled units named in their labels."""
    if not 1 <= len(results) <= 4:
        raise ParameterError("planes", len(results), "1 .. 4 threshold maps")
    low = min(float(np.min(r.drive_force)) for r in results)
    high = max(float(np.max(r.drive_force)) for r in results)
    norm = LogNorm(vmin=low, vmax=high)
    fig, axes = plt.subplots(2, 2, figsize=(12.0, 9.0), squeeze=False)
    mesh = None
    for i, ax in enumerate(axes.flat):
        if i >= len(results):
            ax.set_visible(False)
            continue
        r = results[i]
        mesh = _draw_map(ax, r, norm, "experiment preset" if i == 0 else None)
        ax.set_title(f"({'abcd'[i]}) {r.plane.symbol}-f plane", fontsize=10)
    fig.suptitle(title, fontsize=11)
    fig.tight_layout(rect=(0.0, 0.0, 0.9, 0.96))
    cax = fig.add_axes((0.915, 0.12, 0.018, 0.76))
    fig.colorbar(mesh, cax=cax, label="Melnikov threshold F0 (N)")
    return finish(fig, path, tight=False)
