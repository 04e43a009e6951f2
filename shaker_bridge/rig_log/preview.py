"""Decimated, anti-aliased previews of a channel: what Foxglove's Plot panel draws.

A linear-phase FIR low-pass (cut-off 0.4 x the preview rate, Hamming window,
8 taps per decimation step on each side) runs over the samples block by block
with its history carried across blocks; every ``step``-th output, on DAQ indices
that are multiples of ``step``, is kept (and only those are computed). The filter's delay (an integer number
of samples) is taken off the time stamp, so a preview sample at time t is the
low-passed signal at t. Each preview sample is one ``google.protobuf.DoubleValue``
message whose log time is the sample time.
"""

from __future__ import annotations

import struct

import numpy as np

from granbeam.fmu_model.errors import ParameterError

from .block_kernels import fir_at

TAPS_PER_STEP = 8


def double_value(value: float) -> bytes:
    """A google.protobuf.DoubleValue message (field 1, fixed64)."""
    return b"\x09" + struct.pack("<d", value)


def double_values(values: np.ndarray) -> np.ndarray:
    """DoubleValue messages of ``values``, one a row (uint8, 9 bytes each)."""
    out = np.empty((len(values), 9), dtype=np.uint8)
    out[:, 0] = 0x09
    out[:, 1:] = np.ascontiguousarray(values, dtype="<f8").view(np.uint8).reshape(-1, 8)
    return out


def low_pass_taps(count: int, cutoff: float) -> np.ndarray:
    """Linear-phase FIR low-pass of ``count`` (odd) taps, cut-off ``cutoff`` x the Nyquist
    rate: the ideal filter's sinc under a Hamming window, unit gain at 0 Hz (the design of
    scipy.signal.firwin's defaults, written here because importing scipy.signal costs about
    2 s of every run's start)."""
    offsets = np.arange(count) - 0.5 * (count - 1)
    taps = cutoff * np.sinc(cutoff * offsets) * np.hamming(count)
    return taps / taps.sum()


class Decimator:
    """Previews of one channel sampled at ``sample_rate`` (Hz), about ``rate`` (Hz) out.
    Only the kept outputs are computed (a dot product of the taps with each one's window)."""

    def __init__(self, sample_rate: float, rate: float) -> None:
        if not 0.0 < rate <= sample_rate:
            raise ParameterError("preview_rate", rate, f"0 < rate <= {sample_rate} Hz (the DAQ rate)")
        self.step = max(1, int(round(sample_rate / rate)))
        if self.step == 1:
            self.taps = np.ones(1)
        else:
            self.taps = low_pass_taps(2 * TAPS_PER_STEP * self.step + 1, 0.8 / self.step)
        self.delay = (self.taps.size - 1) // 2  # samples
        self._reversed = self.taps[::-1].copy()
        self._history = np.zeros(self.taps.size - 1)
        self._next_index: int | None = None
        self._windows: dict[tuple[int, int], np.ndarray] = {}  # (first, block size) -> outputs k kept

    def process(self, index: int, samples: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(DAQ indices, values) of the previews finished by this block (which starts at
        DAQ sample ``index``); a block that does not follow the last restarts the filter
        as if the signal had held its first value before."""
        x = np.asarray(samples, dtype=float)
        if self._next_index != index and x.size:
            self._history = np.full(self.taps.size - 1, x[0] if np.isfinite(x[0]) else 0.0)
        self._next_index = index + x.size
        if self.step == 1:
            return index + np.arange(x.size), x
        buffer = np.concatenate((self._history, x))
        self._history = buffer[buffer.size - (self.taps.size - 1):]
        first = (self.delay - index) % self.step  # outputs k whose time index + k - delay is a multiple of step
        k = self._windows.get((first, x.size))
        if k is None:  # blocks of one size repeat a few patterns: made once each
            k = self._windows[(first, x.size)] = np.arange(first, x.size, self.step)
        start = index - self.delay
        if k.size and start + k[0] < 0:
            k = k[k >= -start]
        return start + k, fir_at(buffer, self._reversed, k, np.empty(k.size))  # window k ends at sample k of this block
