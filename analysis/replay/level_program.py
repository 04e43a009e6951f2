"""The amplitude levels of a run: from the generator settings on the command channel, or
recovered from the command waveform of a log without settings."""

from __future__ import annotations

import math

import numpy as np

from granbeam.fmu_model.errors import ParameterError
from granbeam.shaker_bridge.chain import Setting

from ..spectra import welch_spectrum
from .log import ChannelData, RunLog
from .results import Level

COMMAND = "generator/command"


def find_levels(log: RunLog) -> tuple[Level, ...]:
    """The amplitude levels of the run from the generator settings (or, for a log
    without settings, from the command samples themselves)."""
    command = log.channels.get(log.command_channel or COMMAND)
    if command is None:
        raise ParameterError("channel", COMMAND, "a command channel in the log",
                             "levels are read from the generator's command channel")
    end = command.stop_index
    settings = [s for s in log.settings if s.start < end]
    if not settings:
        settings = list(_settings_from_samples(command, log))
    levels = []
    for i, s in enumerate(settings):
        stop = settings[i + 1].start if i + 1 < len(settings) else end
        if stop > s.start:
            levels.append(Level(len(levels), s.start, stop, s.amplitude, s.frequency, s.sweep_rate, s.source))
    return tuple(levels)


def _settings_from_samples(command: ChannelData, log: RunLog) -> tuple[Setting, ...]:
    """Settings recovered from the command waveform: amplitude of each drive period
    (least-squares sine), a new level wherever it moves by more than 1e-3."""
    x = command.samples
    fs = command.sample_rate
    if log.scene is not None:
        f = log.scene.program.frequency
    else:
        spec = welch_spectrum(np.nan_to_num(x), fs)
        f = float(spec.frequency[np.argmax(spec.power)])
    n = max(4, int(round(fs / f)))
    periods = x.size // n
    t = (command.first_index + np.arange(periods * n)) / fs
    w = 2.0 * math.pi * f
    xs = x[: periods * n].reshape(periods, n)
    s, c = np.sin(w * t).reshape(periods, n), np.cos(w * t).reshape(periods, n)
    amplitude = 2.0 / n * np.hypot(np.nansum(xs * s, axis=1), np.nansum(xs * c, axis=1))
    out: list[Setting] = []
    for k, a in enumerate(amplitude):
        if not np.isfinite(a):
            continue
        if not out or abs(a - out[-1].amplitude) > 1e-3 * max(abs(a), abs(out[-1].amplitude), 1e-12):
            out.append(Setting(command.first_index + k * n, float(a), f, 0.0, "samples"))
    return tuple(out)
