"""One simulation (``granbeam simulate --plot``) and the convergence of a Lyapunov exponent
(``granbeam lyapunov --plot``)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from granbeam.fmu_model.errors import ParameterError
from granbeam.fmu_model.parameters import HarmonicDrive
from granbeam.fmu_model.presets import Preset
from granbeam.fmu_model.solver import RunStatus, Solver, SolverState, Trajectory

from ..lyapunov import lyapunov_exponents
from .base import finish, plain_ticks, plt


def response_units(preset: Preset) -> tuple[str, float, str, float, str]:
    """(time label, displacement scale, displacement label, velocity scale, velocity label)."""
    if preset.physical:
        return "t (s)", 1e6, "U (um)", 1e3, "dU/dt (mm/s)"
    return "t (units of the study)", 1.0, "u (per unit mass)", 1.0, "du/dt (per unit mass)"


def force_label(preset: Preset, drive: HarmonicDrive) -> str:
    """'F1 = 2 N, f = 350 Hz' or 'F1 = 0.35, omega = 0.8' (per unit mass)."""
    if preset.physical:
        return f"F1 = {drive.amplitude:.4g} N, f = {drive.frequency:.4g} Hz"
    return f"F1 = {drive.amplitude:.4g}, omega = {drive.angular_frequency:.4g} (per unit mass)"


def plot_response(trajectory: Trajectory, preset: Preset, drive: HarmonicDrive, path: Path | None) -> Path:
    """Time history and phase portrait (last fifth of the run) of one simulation."""
    t_label, u_scale, u_label, v_scale, v_label = response_units(preset)
    fig, (ax_t, ax_p) = plt.subplots(1, 2, figsize=(11, 4.2))
    t, u, v = trajectory.time, trajectory.displacement * u_scale, trajectory.velocity * v_scale
    ax_t.plot(t, u, lw=0.6)
    ax_t.set_xlabel(t_label)
    ax_t.set_ylabel(u_label)
    ax_t.set_title(f"{preset.name}: q = {preset.oscillator.order:g}, {force_label(preset, drive)}")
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
    plain_ticks(ax_t, ax_p)
    return finish(fig, path)


@dataclass(frozen=True, eq=False)
class Convergence:
    """Running Lyapunov estimates: ``time`` (preset time unit) at the end of each chunk and
    ``exponents`` (chunks, count) the mean over all chunks so far (1/time unit); ``status``
    of the last chunk."""

    time: np.ndarray
    exponents: np.ndarray
    status: RunStatus

    @property
    def final(self) -> np.ndarray:
        return self.exponents[-1]


def lyapunov_convergence(solver: Solver, state: SolverState, duration: float, drive: HarmonicDrive,
                         count: int = 1, chunks: int = 32, renorm_every: int = 64) -> Convergence:
    """``lyapunov_exponents`` over ``duration`` in ``chunks`` consecutive windows, each continuing
    from the state the previous one ended in, and the running mean of the chunks' exponents
    (weighted by the time each covered): the estimate at each time, as Benettin's sum grows."""
    if not isinstance(chunks, int) or chunks < 2:
        raise ParameterError("chunks", chunks, "an integer >= 2")
    times, growth, rows = [], np.zeros(count), []
    elapsed = 0.0
    status = RunStatus.COMPLETED
    for _ in range(chunks):
        estimate = lyapunov_exponents(solver, state, duration / chunks, drive=drive, count=count,
                                      renorm_every=renorm_every)
        status = estimate.status
        if status is not RunStatus.COMPLETED or not estimate.duration > 0.0:
            break
        growth = growth + np.asarray(estimate.exponents) * estimate.duration
        elapsed += estimate.duration
        times.append(elapsed)
        rows.append(growth / elapsed)
        state = estimate.state
    return Convergence(time=np.array(times), exponents=np.array(rows).reshape(-1, count), status=status)


def plot_lyapunov_convergence(convergence: Convergence, path: Path | None, title: str, time_unit: str,
                              natural_frequency: float | None = None) -> Path:
    """The running exponent estimates against the measured time; 0 and, if given, the chaos
    mark 0.01 omega_0 of ``granbeam.analysis.classify`` drawn as references."""
    fig, ax = plt.subplots(figsize=(7.2, 4.4))
    if convergence.time.size:
        for j in range(convergence.exponents.shape[1]):
            ax.plot(convergence.time, convergence.exponents[:, j], ".-", ms=3, lw=0.8,
                    label=f"lambda_{j + 1} = {convergence.exponents[-1, j]:+.4g} 1/{time_unit}")
    ax.axhline(0.0, color="k", lw=0.6)
    if natural_frequency is not None:
        ax.axhline(0.01 * natural_frequency, color="C3", ls=":", lw=0.8,
                   label=f"0.01 omega_0 = {0.01 * natural_frequency:.3g} 1/{time_unit} (chaos above)")
    if convergence.status is not RunStatus.COMPLETED:
        ax.text(0.02, 0.04, f"stopped: {convergence.status.value}", transform=ax.transAxes, color="C3")
    ax.set_xlabel(f"measured time ({time_unit})")
    ax.set_ylabel(f"running Lyapunov exponent (1/{time_unit})")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    plain_ticks(ax)
    return finish(fig, path)
