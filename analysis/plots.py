"""Figures with labelled axes and units; matplotlib without a display."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from fmu_model.parameters import HarmonicDrive  # noqa: E402
from fmu_model.presets import Preset  # noqa: E402
from fmu_model.solver import Trajectory  # noqa: E402


def response_units(preset: Preset) -> tuple[str, float, str, float, str]:
    """(time label, displacement scale, displacement label, velocity scale, velocity label)."""
    if preset.physical:
        return "t (s)", 1e6, "U (um)", 1e3, "dU/dt (mm/s)"
    return "t (units of the study)", 1.0, "u", 1.0, "du/dt"


def plot_response(trajectory: Trajectory, preset: Preset, drive: HarmonicDrive, path: Path) -> Path:
    """Time history and phase portrait (last fifth of the run) of one simulation."""
    t_label, u_scale, u_label, v_scale, v_label = response_units(preset)
    fig, (ax_t, ax_p) = plt.subplots(1, 2, figsize=(11, 4.2))
    t, u, v = trajectory.time, trajectory.displacement * u_scale, trajectory.velocity * v_scale
    ax_t.plot(t, u, lw=0.6)
    ax_t.set_xlabel(t_label)
    ax_t.set_ylabel(u_label)
    ax_t.set_title(f"{preset.name}: q = {preset.oscillator.order:g}, F1 = {drive.amplitude:.4g}")
    tail = slice(int(0.8 * t.size), None)
    ax_p.plot(u[tail], v[tail], lw=0.5)
    ax_p.set_xlabel(u_label)
    ax_p.set_ylabel(v_label)
    ax_p.set_title("phase portrait, last 20 % of the run")
    if trajectory.escaped:
        ax_t.axvline(trajectory.t_escape, color="r", ls="--", label="escape")
        ax_t.legend()
    for ax in (ax_t, ax_p):
        ax.grid(alpha=0.3)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path

