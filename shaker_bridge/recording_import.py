"""A lab's own recording (CSV) turned into a rig log of the same profile (docs/import.md).

``import_recording(csv, scene, out)`` reads the file twice, ``CHUNK_BYTES`` at a time, in
blocks of ``BLOCK_ROWS`` rows (memory is bounded by those, never by the file):

1. ``survey``: every row checked (field count, finite numbers, the time base uniform at the
   scene's ``daq.sample_rate``), every unit parsed, and the drive (the generator column, else
   the force) cut into levels: a sine least-squares fit on windows of ``window_samples``
   (amplitude, frequency, phase, residual), a new level where the amplitude moves by more
   than ``level_tolerance`` (or the frequency by more than 1e-5, each floored at 6 standard
   errors of the fit), the change located to the sample by the split that fits the two
   levels' sines best, and each level's frequency refined from the phases of its windows;
2. then the samples through the one log writer (``rig_log.RigLogWriter``) on the
   channels of the scene's layout that the file has, the levels as generator settings on the
   command blocks (so the replay and the level events see the program), the scene and the
   import's provenance in the metadata; into a temporary file renamed at the end, so a
   failure leaves no partial log and nothing is written over an input.

Every problem in the file is a ``RecordingError`` naming the row (the file's line number) and
the column, raised before anything is written.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import math
import os
import re
import stat
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from granbeam.fmu_model.errors import GranbeamError
from granbeam.fmu_model.output_files import same_file

from . import layout
from .chain import Setting, bridge_voltage
from .messages import Block, end_of_stream
from .pacing import Pacing
from .rig_log import RigLogWriter
from .rig_log.channels import codings
from .scene import ProgramKind, Scene

BLOCK_ROWS = 65536  # rows handed on at once (0.5 MB of float64 a column)
CHUNK_BYTES = 4 << 20  # bytes of the file read and parsed at once
TIME_JITTER = 0.05  # of a sample interval: the most a time stamp may sit off the uniform grid
LEVEL_TOLERANCE = 1e-3  # relative amplitude change that starts a new level (as the replay's own finder)
FREQUENCY_TOLERANCE = 1e-5  # relative frequency change that starts a new level
MAX_PENDING = 4  # windows without a clean fit before a level is started without locating its edge
SOURCE = "import"  # the settings' and level events' source

_UNITS = {
    "time": {"s": 1.0, "ms": 1e-3, "us": 1e-6, "µs": 1e-6},
    "force": {"N": 1.0, "mN": 1e-3, "kN": 1e3, "V": 1.0, "mV": 1e-3},
    "generator": {"V": 1.0, "mV": 1e-3},
    "gauge": {"strain": 1.0, "m/m": 1.0, "1": 1.0, "-": 1.0, "ustrain": 1e-6, "µstrain": 1e-6,
              "microstrain": 1e-6, "V": 1.0, "mV": 1e-3},
}
_HEADER = re.compile(r"^\s*([A-Za-z][A-Za-z0-9_/]*)\s*\[\s*([^\]]*?)\s*\]\s*$")
_GAUGE = re.compile(r"^gauge/?(\d+)$")


class RecordingError(GranbeamError):
    """A CSV recording that cannot be imported; the message names the row and column."""


@dataclass(frozen=True)
class CsvColumn:
    """One column: its ``position`` (0-based), ``header`` text, ``quantity`` (time, force,
    generator, gauge), the log ``channel`` it fills, its ``unit`` as written and ``scale``
    to the channel's SI unit (strain columns become bridge volts after scaling)."""

    position: int
    header: str
    quantity: str
    channel: str
    unit: str
    scale: float
    strain: bool = False

    @property
    def label(self) -> str:
        return f"column {self.position + 1} '{self.header}'"


@dataclass(frozen=True)
class CsvLayout:
    """The columns of a recording, from its header row (line ``header_line``)."""

    columns: tuple[CsvColumn, ...]
    header_line: int

    def column(self, quantity: str) -> CsvColumn | None:
        return next((c for c in self.columns if c.quantity == quantity), None)

    @property
    def gauges(self) -> tuple[CsvColumn, ...]:
        return tuple(sorted((c for c in self.columns if c.quantity == "gauge"), key=lambda c: c.channel))


@dataclass(frozen=True)
class Survey:
    """What the first pass found: ``rows`` of data, ``first_time`` (s, as the file gives it),
    the ``levels`` (generator settings, V and Hz), ``drive`` (the column they come from),
    the file's ``sha256``."""

    rows: int
    first_time: float
    levels: tuple[Setting, ...]
    drive: str
    sha256: str


@dataclass(frozen=True)
class ImportResult:
    out: Path
    rows: int
    duration: float
    levels: tuple[Setting, ...]
    channels: tuple[str, ...]
    drive: str
    derived: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        return {"out": str(self.out), "rows": self.rows, "duration_s": self.duration,
                "channels": list(self.channels), "drive": self.drive, "derived": self.derived,
                "levels": [s.as_dict() for s in self.levels]}


# ----------------------------------------------------------------------------- the header


def parse_header(text: str, scene: Scene, line: int = 1) -> CsvLayout:
    """The columns of a header row ``name [unit], ...`` for ``scene`` (docs/import.md)."""
    names = text.strip("\ufeff\r\n").split(",")
    columns: list[CsvColumn] = []
    seen: dict[str, str] = {}
    n_gauges = len(scene.gauges.positions) if scene.gauges is not None else 0
    for position, raw in enumerate(names):
        header = raw.strip()
        if len(header) > 1 and header[0] == header[-1] == '"':  # a spreadsheet's quoted field
            header = header[1:-1].strip()
        where = f"row {line}, column {position + 1} '{header}'"
        match = _HEADER.match(header)
        if match is None:
            raise RecordingError(f"{where}: expected 'name [unit]' (time [s], force [N], generator [V], "
                                 f"gauge0 [strain] ...)")
        name, unit = match.group(1).lower(), match.group(2)
        gauge = _GAUGE.match(name)
        quantity = "gauge" if gauge else name
        if quantity not in _UNITS:
            raise RecordingError(f"{where}: unknown column '{name}'; the columns are time, force, generator "
                                 f"and gauge0 .. gauge{max(0, n_gauges - 1)}")
        units = _UNITS[quantity]
        if unit not in units:
            raise RecordingError(f"{where}: unit '{unit}' does not parse for {quantity}; "
                                 f"accepted: {', '.join(units)}")
        strain = False
        if quantity == "gauge":
            index = int(gauge.group(1))
            if index >= n_gauges:
                raise RecordingError(f"{where}: the scene has {n_gauges} gauge(s) (gauge0 .. "
                                     f"gauge{n_gauges - 1}, [gauges] positions)" if n_gauges else
                                     f"{where}: the scene has no [gauges]")
            channel = f"gauge/{index}"
            strain = unit not in ("V", "mV")
        elif quantity == "force":
            if unit in ("V", "mV"):
                if scene.force_sensor is None:
                    raise RecordingError(f"{where}: a force in volts is the force sensor's output; the scene "
                                         "has no [force_sensor] (give the force in N)")
                channel = "force_sensor/voltage"
            else:
                channel = layout.force_channel(scene)
        elif quantity == "generator":
            channel = "generator/command"
        else:
            channel = ""
        key = channel or quantity
        if key in seen:
            raise RecordingError(f"{where}: {quantity} is also {seen[key]}")
        seen[key] = f"column {position + 1}"
        columns.append(CsvColumn(position, header, quantity, channel, unit, units[unit], strain))
    out = CsvLayout(tuple(columns), line)
    missing = []
    if out.column("time") is None:
        missing.append("time [s]")
    if out.column("force") is None and out.column("generator") is None:
        missing.append("force [N] or generator [V]")
    have = {c.channel for c in out.gauges}
    missing += [f"gauge{i} [strain or V]" for i in range(n_gauges) if f"gauge/{i}" not in have]
    if missing:
        raise RecordingError(f"row {line}: missing column(s) {', '.join(missing)} "
                             f"(header: {text.strip()[:120]!r})")
    force = out.column("force")
    if force is not None and force.channel == "generator/command" and out.column("generator") is not None:
        raise RecordingError(f"row {line}, {force.label}: the scene has no amplifier and no exciter, so its "
                             "force is the generator command; give force or generator, not both")
    return out


# ----------------------------------------------------------------------------- rows


def check_input(path: Path) -> None:
    """``path`` is a regular, non-empty file (a FIFO or a device would not read twice)."""
    try:
        info = os.stat(path)
    except OSError as error:
        raise RecordingError(f"{path}: cannot read it ({error.strerror or error})") from None
    if not stat.S_ISREG(info.st_mode):
        raise RecordingError(f"{path}: not a regular file (a CSV recording is read twice, from disk)")
    if info.st_size == 0:
        raise RecordingError(f"{path}: empty file (expected a header row and data rows)")


def _decode(raw: bytes, number: int, path: Path) -> str:
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as error:
        raise RecordingError(f"{path} row {number}: not UTF-8 text (byte {error.start})") from None


def _lines(stream, path: Path) -> Iterator[tuple[int, str]]:
    """(line number, text) of every line that is neither blank nor a '#' comment."""
    for number, raw in enumerate(stream, 1):
        text = _decode(raw, number, path)
        stripped = text.strip()
        if stripped and not stripped.startswith("#"):
            yield number, text


def _diagnose(lines: list[str], numbers: list[int], columns: CsvLayout, path: Path) -> RecordingError:
    """The first bad field of a block that did not parse, named by row and column."""
    width = len(columns.columns)
    for text, number in zip(lines, numbers):
        fields = text.strip("\r\n").split(",")
        if len(fields) != width:
            return RecordingError(f"{path} row {number}: {len(fields)} field(s), the header has {width}")
        for column, value in zip(columns.columns, fields):
            try:
                x = float(value)
            except ValueError:
                return RecordingError(f"{path} row {number}, {column.label}: not a number ({value.strip()!r})")
            if not math.isfinite(x):
                return RecordingError(f"{path} row {number}, {column.label}: not a finite number "
                                      f"({value.strip()!r})")
    return RecordingError(f"{path}: rows {numbers[0]} .. {numbers[-1]} do not parse as numbers")


def _chunks(path: Path, columns: CsvLayout) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """(values, line numbers) of the data rows, about ``CHUNK_BYTES`` of the file at a time. A
    chunk without comment or blank lines is decoded and parsed whole (numpy's C parser); one
    with them, or the chunk of the header, line by line."""
    with open(path, "rb") as stream:
        line = 0
        while lines := stream.readlines(CHUNK_BYTES):
            first, line = line + 1, line + len(lines)
            if first > columns.header_line:
                fast = _parse_whole(b"".join(lines), len(columns.columns))
                if fast is not None:
                    yield fast, np.arange(first, line + 1)
                    continue
            kept, numbers = [], []
            for number, raw in enumerate(lines, first):
                if number <= columns.header_line:
                    continue
                text = _decode(raw, number, path)
                stripped = text.strip()
                if stripped and not stripped.startswith("#"):
                    kept.append(text)
                    numbers.append(number)
            if kept:
                yield _parse(kept, np.array(numbers), columns, path), np.array(numbers)


def read_blocks(path: Path, columns: CsvLayout, rows: int | None = None) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """(values ``rows`` x columns in the file's units, their line numbers) for each block of
    ``rows`` data rows (default ``BLOCK_ROWS``; the last block may be shorter)."""
    rows = BLOCK_ROWS if rows is None else rows
    values, numbers, have = [], [], 0
    for v, n in _chunks(path, columns):
        values.append(v)
        numbers.append(n)
        have += v.shape[0]
        while have >= rows:
            v, n = (np.concatenate(values), np.concatenate(numbers)) if len(values) > 1 else (values[0], numbers[0])
            yield v[:rows], n[:rows]
            values, numbers, have = [v[rows:]], [n[rows:]], have - rows
    if have:
        yield np.concatenate(values), np.concatenate(numbers)


def _parse_whole(data: bytes, width: int) -> np.ndarray | None:
    """The rows of a chunk parsed whole, or None where the chunk needs the line-by-line path
    (a comment or blank line, text that is not UTF-8, anything that does not parse into
    ``width`` finite columns, one a line)."""
    if b"#" in data or b"\n\n" in data or b"\n\r\n" in data:
        return None
    try:
        text = data.decode("utf-8")
        values = np.loadtxt(io.StringIO(text), delimiter=",", dtype=np.float64, ndmin=2, comments=None)
    except (UnicodeDecodeError, ValueError):
        return None
    if values.shape[1] != width or values.shape[0] != data.count(b"\n") + (not data.endswith(b"\n")) \
            or not np.isfinite(values).all():
        return None
    return values


def _parse(lines: list[str], numbers: np.ndarray, columns: CsvLayout, path: Path) -> np.ndarray:
    """The rows of ``lines`` (one string a row) as numbers, or the error of the first bad field."""
    try:
        values = np.loadtxt(lines, delimiter=",", dtype=np.float64, ndmin=2, comments=None)
    except ValueError:
        values = None
    if values is None or values.shape[1] != len(columns.columns) or values.shape[0] != len(numbers):
        raise _diagnose(lines, numbers, columns, path)
    bad = ~np.isfinite(values)
    if bad.any():
        row, col = np.argwhere(bad)[0]
        raise RecordingError(f"{path} row {numbers[row]}, {columns.columns[col].label}: not a finite number "
                             f"({lines[row].split(',')[col].strip()!r})")
    return values


def read_layout(path: Path, scene: Scene) -> CsvLayout:
    """The header row (the first line that is neither blank nor a comment)."""
    with open(path, "rb") as stream:
        for number, text in _lines(stream, path):
            try:
                return parse_header(text, scene, number)
            except RecordingError as error:
                raise RecordingError(f"{path} {error}") from None
    raise RecordingError(f"{path}: no header row (only blank or '#' comment lines)")


# ----------------------------------------------------------------------------- values


class _Converter:
    """Each block's columns in the log's SI units, checked against the scene's limits."""

    def __init__(self, columns: CsvLayout, scene: Scene, path: Path) -> None:
        self.columns, self.scene, self.path = columns, scene, path
        self.time = columns.column("time")
        self.drive = columns.column("generator") or columns.column("force")

    def channels(self, values: np.ndarray, numbers: list[int]) -> dict[str, np.ndarray]:
        out = {}
        spec = self.scene.gauges
        for column in self.columns.columns:
            if not column.channel:
                continue
            x = values[:, column.position] * column.scale
            if column.quantity == "gauge":
                if column.strain:
                    bad = 1.0 + 0.5 * spec.gauge_factor * x <= 0.0
                    if bad.any():
                        row = int(np.argmax(bad))
                        raise RecordingError(f"{self.path} row {numbers[row]}, {column.label}: strain {x[row]:g} "
                                             "is beyond what a quarter bridge gives (GF eps / 2 <= -1)")
                    x = bridge_voltage(x, spec.gauge_factor, spec.excitation)
                over = np.abs(x) > spec.adc_range * (1.0 + 1e-9)
                if over.any():
                    row = int(np.argmax(over))
                    raise RecordingError(f"{self.path} row {numbers[row]}, {column.label}: {x[row]:.6g} V at the "
                                         f"bridge is beyond the scene's gauges.adc_range +-{spec.adc_range:g} V")
            out[column.channel] = x
        return out

    def drive_volts(self, values: np.ndarray) -> np.ndarray:
        """The drive in generator volts (a force divided by the chain's nominal N/V)."""
        column = self.drive
        x = values[:, column.position] * column.scale
        if column.quantity == "generator":
            return x
        if column.channel == "force_sensor/voltage":
            x = x / self.scene.force_sensor.sensitivity
        return x / self.scene.force_per_volt


class _TimeBase:
    """Checks that the time column increases on the scene's uniform grid, row by row."""

    def __init__(self, column: CsvColumn, sample_rate: float, path: Path) -> None:
        self.column, self.fs, self.path = column, sample_rate, path
        self.first: float | None = None
        self.previous: float | None = None
        self.count = 0

    def check(self, values: np.ndarray, numbers: list[int]) -> None:
        t = values[:, self.column.position] * self.column.scale
        if self.first is None:
            self.first = float(t[0])
        previous = np.concatenate(([self.previous], t[:-1])) if self.previous is not None else None
        if previous is not None or t.size > 1:
            steps = t - previous if previous is not None else np.diff(t)
            offset = 0 if previous is not None else 1
            bad = np.flatnonzero(steps <= 0.0)
            if bad.size:
                k = int(bad[0]) + offset
                raise RecordingError(f"{self.path} row {numbers[k]}, {self.column.label}: time "
                                     f"{t[k] / self.column.scale:.12g} does not increase (the row before "
                                     f"has {float(t[k - 1] if k else self.previous) / self.column.scale:.12g})")
        k = self.count + np.arange(t.size)
        expected = self.first + k / self.fs
        off = np.abs(t - expected) > TIME_JITTER / self.fs
        if off.any():
            j = int(np.argmax(off))
            interval = (t[j] - self.first) / k[j] if k[j] else float("nan")
            if k[j] == 1:
                raise RecordingError(
                    f"{self.path} row {numbers[j]}, {self.column.label}: the file samples every {interval:.6g} s "
                    f"({1.0 / interval:.6g} Hz), the scene's daq.sample_rate is {self.fs:g} Hz; granbeam import "
                    "does not resample: set [daq] sample_rate in the scene to the recording's rate")
            raise RecordingError(
                f"{self.path} row {numbers[j]}, {self.column.label}: time {t[j] / self.column.scale:.12g} is "
                f"{(t[j] - expected[j]) * self.fs:+.3g} sample intervals off the uniform grid of the scene's "
                f"daq.sample_rate = {self.fs:g} Hz (mean interval so far {interval:.6g} s); "
                "granbeam import does not resample: set [daq] sample_rate to the recording's rate, "
                "and write the time with enough digits")
        self.count += t.size
        self.previous = float(t[-1])


# ----------------------------------------------------------------------------- levels


@dataclass(frozen=True)
class WindowFit:
    """x ~ amplitude sin(omega (t - centre) + phase) + offset on one window (indices
    ``start`` .. ``stop``); ``residual`` rms; ``off`` no sine above the noise."""

    start: int
    stop: int
    amplitude: float
    frequency: float
    phase: float
    offset: float
    residual: float
    off: bool

    def model(self, index: np.ndarray, fs: float) -> np.ndarray:
        if self.off:
            return np.full(index.size, self.offset)
        tau = (index - 0.5 * (self.start + self.stop - 1)) / fs
        return self.amplitude * np.sin(2.0 * math.pi * self.frequency * tau + self.phase) + self.offset


def fit_window(x: np.ndarray, start: int, fs: float) -> WindowFit:
    """The least-squares sine of ``x`` (samples ``start`` ..): the periodogram's peak
    (Hann, zero-padded 4x, parabolic interpolation), then Gauss-Newton on (a, b, c, omega)."""
    n = x.size
    stop = start + n
    centred = x - x.mean()
    if not np.any(centred):
        return WindowFit(start, stop, 0.0, math.nan, 0.0, float(x.mean()), 0.0, True)
    spectrum = np.abs(np.fft.rfft(centred * np.hanning(n), 4 * n))
    spectrum[:4] = 0.0  # below one cycle a window
    k = int(np.argmax(spectrum))
    if 0 < k < spectrum.size - 1 and spectrum[k] > 0.0:
        a, b, c = np.log(spectrum[k - 1:k + 2] + 1e-300)
        k = k + 0.5 * (a - c) / (a - 2.0 * b + c) if a - 2.0 * b + c < 0.0 else k
    omega = 2.0 * math.pi * k * fs / (4 * n)
    tau = (np.arange(n) - 0.5 * (n - 1)) / fs

    def linear(omega: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(sin, cos, [p, q, c]): the sine, cosine and offset fitted at ``omega``."""
        s, co = np.sin(omega * tau), np.cos(omega * tau)
        basis = np.stack((s, co, np.ones(n)))
        return s, co, np.linalg.solve(basis @ basis.T, basis @ x)

    for _ in range(8):
        s, co, (p, q, c0) = linear(omega)
        residual = x - (p * s + q * co + c0)
        jac = tau * (p * co - q * s)
        norm = float(jac @ jac)
        if norm <= 0.0:
            break
        step = float(jac @ residual) / norm
        omega += step
        if abs(step) * tau[-1] < 1e-9:  # the phase across the window moves by < 1e-9 rad
            break
    s, co, (p, q, c0) = linear(omega)
    residual = float(np.sqrt(np.mean((x - (p * s + q * co + c0)) ** 2)))
    amplitude = math.hypot(p, q)
    off = amplitude <= 6.0 * residual * math.sqrt(2.0 / n)
    return WindowFit(start, stop, amplitude, omega / (2.0 * math.pi), math.atan2(q, p), float(c0), residual, off)


def split_point(x: np.ndarray, start: int, left: WindowFit, right: WindowFit, fs: float) -> int:
    """The sample where ``x`` (samples ``start`` ..) changes from ``left``'s sine to
    ``right``'s: the split with the least total squared error."""
    index = start + np.arange(x.size)
    e_left = np.concatenate(([0.0], np.cumsum((x - left.model(index, fs)) ** 2)))
    e_right = np.concatenate(([0.0], np.cumsum(((x - right.model(index, fs)) ** 2)[::-1])))[::-1]
    return start + int(np.argmin(e_left + e_right))


class LevelFinder:
    """The levels of a drive signal fed in order, block by block (module docstring)."""

    def __init__(self, fs: float, window: int, tolerance: float = LEVEL_TOLERANCE) -> None:
        self.fs, self.window, self.tolerance = fs, window, tolerance
        self._buffer = np.zeros(0)
        self._buffer_start = 0
        self.levels: list[dict] = []  # {"start", "fits": [clean WindowFit]}
        self._last: tuple[WindowFit, np.ndarray] | None = None  # the last clean window of the level
        self._pending: list[tuple[WindowFit, np.ndarray]] = []

    def add(self, x: np.ndarray) -> None:
        data = np.concatenate((self._buffer, x)) if self._buffer.size else x
        n, start = self.window, self._buffer_start
        whole = data.size // n
        for k in range(whole):
            chunk = data[k * n:(k + 1) * n]
            self._take(fit_window(chunk, start + k * n, self.fs), chunk)
        self._buffer = data[whole * n:].copy()
        self._buffer_start = start + whole * n

    def _matches(self, fit: WindowFit, ref: WindowFit) -> bool:
        if fit.off or ref.off:
            return fit.off and ref.off
        sigma = max(fit.residual, ref.residual)
        n = fit.stop - fit.start
        tol_a = max(self.tolerance * ref.amplitude, 6.0 * sigma * math.sqrt(2.0 / n))
        tol_f = max(FREQUENCY_TOLERANCE * ref.frequency,
                    6.0 * math.sqrt(12.0) * sigma * self.fs / (2.0 * math.pi * ref.amplitude * n**1.5))
        return abs(fit.amplitude - ref.amplitude) <= tol_a and abs(fit.frequency - ref.frequency) <= tol_f

    def _clean(self, fit: WindowFit, ref: WindowFit) -> bool:
        return fit.residual <= 3.0 * ref.residual + 1e-5 * max(fit.amplitude, ref.amplitude)

    def _take(self, fit: WindowFit, chunk: np.ndarray) -> None:
        if not self.levels or not self.levels[-1]["fits"]:  # a level's first window after its edge
            if not self.levels:
                self.levels.append({"start": 0, "fits": []})
            self.levels[-1]["fits"].append(fit)
            self._last = (fit, chunk)
            return
        ref = self.levels[-1]["fits"][0]
        if self._matches(fit, ref) and self._clean(fit, ref):
            self.levels[-1]["fits"].append(fit)
            self._last, self._pending = (fit, chunk), []
            return
        if self._clean(fit, ref) or len(self._pending) >= MAX_PENDING:
            last, last_x = self._last
            region = [last_x] + [c for _, c in self._pending] + [chunk]
            if self._clean(fit, ref):
                edge = split_point(np.concatenate(region), last.start, last, fit, self.fs)
            else:
                edge = self._pending[0][0].start
            edge = max(edge, self.levels[-1]["start"] + 1)
            # a window holding the edge fits neither level: the next one is the new level's reference
            inside = edge > fit.start + 0.01 * (fit.stop - fit.start)
            self.levels.append({"start": edge, "fits": [] if inside else [fit]})
            self._last, self._pending = (fit, chunk), []
            return
        self._pending.append((fit, chunk))

    def settings(self, default_frequency: float) -> tuple[Setting, ...]:
        """One setting per level: amplitude the mean of its windows', frequency from the slope of
        their phases (V, Hz)."""
        out = []
        found = _shared_frequencies([self._level(level) for level in self.levels])
        for i, (start, amplitude, frequency, _) in enumerate(found):
            if frequency is None:  # no drive: the neighbours' frequency, else the program's
                frequency = next((f for _, _, f, _ in found[i + 1:] + found[:i][::-1] if f is not None),
                                 default_frequency)
            out.append(Setting(start, amplitude, frequency, 0.0, SOURCE))
        return tuple(out)

    def _level(self, level: dict) -> tuple[int, float, float | None, tuple[np.ndarray, np.ndarray]]:
        """(start, amplitude, frequency or None without a drive, the windows' centre times and
        unwrapped phases about their means: what a frequency shared with other levels is
        fitted to)."""
        fits = [f for f in level["fits"] if not f.off]
        empty = (np.zeros(0), np.zeros(0))
        if not fits:
            return level["start"], 0.0, None, empty
        amplitude = float(np.mean([f.amplitude for f in fits]))
        omega = 2.0 * math.pi * float(np.mean([f.frequency for f in fits]))
        if len(fits) < 2:
            return level["start"], amplitude, omega / (2.0 * math.pi), empty
        centres = np.array([0.5 * (f.start + f.stop - 1) for f in fits]) / self.fs
        phases = np.array([f.phase for f in fits])
        predicted = omega * (centres - centres[0]) + phases[0]
        unwrapped = predicted + np.remainder(phases - predicted + math.pi, 2.0 * math.pi) - math.pi
        x, y = centres - centres.mean(), unwrapped - unwrapped.mean()
        return level["start"], amplitude, float((x @ y) / (x @ x) / (2.0 * math.pi)), (x, y)


def _shared_frequencies(found: list[tuple]) -> list[tuple]:
    """Consecutive levels whose frequencies agree to ``FREQUENCY_TOLERANCE`` share one, the
    slope of all their windows' phases (each level its own intercept): one generator frequency
    is one number, known better from every level than from one, and the replay warns about
    levels at several frequencies."""
    out, group = [], []

    def close() -> None:
        if group:
            xx = sum(float(x @ x) for *_, (x, _) in group)
            xy = sum(float(x @ y) for *_, (x, y) in group)
            shared = xy / xx / (2.0 * math.pi) if xx > 0.0 else float(np.mean([f for _, _, f, _ in group]))
            out.extend((s, a, shared, p) for s, a, _, p in group)
            group.clear()

    for item in found:
        f = item[2]
        ref = group[0][2] if group else None
        if f is None or ref is None or abs(f - ref) > FREQUENCY_TOLERANCE * ref:
            close()
        (out if f is None else group).append(item)
    close()
    return out


def window_samples(scene: Scene) -> int:
    """Samples of a level-finding window: at least 8 periods of the program's lowest frequency
    and 64 samples, a whole number of log blocks when blocks are shorter."""
    fs = scene.daq.sample_rate
    need = max(64, int(math.ceil(8.0 * fs / scene.program.lowest_frequency)))
    block = scene.daq.block_size
    return need if block >= need else int(math.ceil(need / block)) * block


# ----------------------------------------------------------------------------- the two passes


def survey(path: Path, columns: CsvLayout, scene: Scene, tolerance: float = LEVEL_TOLERANCE) -> Survey:
    """The first pass (module docstring): every row checked, the levels found."""
    fs = scene.daq.sample_rate
    convert = _Converter(columns, scene, path)
    times = _TimeBase(columns.column("time"), fs, path)
    finder = LevelFinder(fs, window_samples(scene), tolerance)
    digest = hashlib.sha256()
    with open(path, "rb") as stream:
        for chunk in iter(lambda: stream.read(1 << 20), b""):
            digest.update(chunk)
    rows = 0
    for values, numbers in read_blocks(path, columns):
        times.check(values, numbers)
        convert.channels(values, numbers)
        finder.add(convert.drive_volts(values))
        rows += values.shape[0]
    if rows == 0:
        raise RecordingError(f"{path}: a header row and no data rows")
    if rows < finder.window:
        raise RecordingError(f"{path}: {rows} data rows, fewer than one level-finding window "
                             f"({finder.window} samples, 8 drive periods)")
    if scene.program.kind is ProgramKind.SWEEP:
        p = scene.program
        amplitude = float(np.median([f.amplitude for lv in finder.levels for f in lv["fits"]]))
        levels = (Setting(0, amplitude, p.frequency, (p.stop_frequency - p.frequency) / p.holds[0], SOURCE),)
    else:
        levels = finder.settings(scene.program.frequency)
    return Survey(rows, times.first, levels, convert.drive.header, digest.hexdigest())


def _identity(path: Path) -> tuple[int, int, int, int]:
    """What changes when a file is written to: device, inode, size, modification time (ns)."""
    info = os.stat(path)
    return info.st_dev, info.st_ino, info.st_size, info.st_mtime_ns


def check_output(out: Path, inputs: tuple[Path, ...], force: bool) -> None:
    """``out`` is none of the inputs (same path, hard link or symbolic link) and, without
    ``force``, does not exist."""
    for source in inputs:
        if same_file(out, source) or out.resolve() == source.resolve():
            raise RecordingError(f"--out {out}: is the input {source} (the same file); write the log elsewhere")
    if os.path.lexists(out) and not force:
        raise RecordingError(f"--out {out}: exists; pass --force to replace it, or choose another name")
    if out.is_dir():
        raise RecordingError(f"--out {out}: is a folder; give a file name")


def _settings_in(levels: tuple[Setting, ...], lo: int, hi: int) -> tuple[dict, ...]:
    """The settings in force in samples lo .. hi (the one at lo and those starting inside)."""
    starts = [s.start for s in levels]
    first = max(0, int(np.searchsorted(starts, lo, side="right")) - 1)
    return tuple(s.as_dict() for s in levels[first:] if s.start < hi and (s is levels[first] or s.start > lo))


def import_recording(path: str | Path, scene: Scene, out: str | Path, *, force: bool = False,
                     scene_path: str | Path | None = None, tolerance: float = LEVEL_TOLERANCE) -> ImportResult:
    """``path`` (CSV, docs/import.md) as a rig log of ``scene`` at ``out`` (module docstring)."""
    path, out = Path(path), Path(out)
    check_input(path)
    inputs = (path,) + ((Path(scene_path),) if scene_path is not None else ())
    check_output(out, inputs, force)
    before = _identity(path)
    columns = read_layout(path, scene)
    found = survey(path, columns, scene, tolerance)
    fs = scene.daq.sample_rate
    dt = 1.0 / fs
    derived = {}
    if columns.column("generator") is None:
        derived["generator/command"] = (f"{found.drive} / {scene.force_per_volt:g} N/V (the scene's amplifier gain "
                                        "x force constant): the recording has no generator column")
    provenance = {"writer": "granbeam.shaker_bridge.recording_import (a recording, not a virtual run)",
                  "import_source": path.name, "import_sha256": found.sha256, "import_rows": found.rows,
                  "import_first_time_s": found.first_time,
                  "import_columns": {c.header: c.channel or "time" for c in columns.columns},
                  "import_levels_from": found.drive, "import_derived": derived}
    convert = _Converter(columns, scene, path)
    coding = codings(scene)
    units = {spec.name: spec.unit for spec in layout.channels(scene)}
    written = ["generator/command"] + [c.channel for c in columns.columns
                                       if c.channel and c.channel != "generator/command"]
    seqs = dict.fromkeys(written, 0)
    block = scene.daq.block_size
    rows_per_read = max(block, BLOCK_ROWS // block * block)  # whole log blocks
    temporary = out.parent / f".{out.name}.import-{os.getpid()}.part"
    try:
        with RigLogWriter(temporary, scene, Pacing.FAST, found.rows * dt, provenance, replace=True,
                          library="granbeam granbeam.shaker_bridge.recording_import") as log:
            position = 0
            for values, numbers in read_blocks(path, columns, rows_per_read):
                channels = convert.channels(values, numbers)
                if "generator/command" not in channels:
                    channels["generator/command"] = convert.drive_volts(values)
                for lo in range(0, values.shape[0], block):
                    hi = min(lo + block, values.shape[0])
                    index = position + lo
                    for name in written:
                        settings = _settings_in(found.levels, index, index + hi - lo) \
                            if name == "generator/command" else ()
                        log.add_block(Block(name, seqs[name], index, dt, units[name], channels[name][lo:hi],
                                            settings=settings, coding=coding[name]).encode())
                        seqs[name] += 1
                position += values.shape[0]
                log.flush()  # the open chunks (and their message indexes) out, as the recorder does each second
            if position != found.rows or _identity(path) != before:
                raise RecordingError(f"{path}: the file changed while it was imported (a recording still being "
                                     "written?); import it once it is complete")
            for name in written:
                log.add_block(end_of_stream(name, seqs[name], position, dt, units[name]).encode())
            log.finish({"messages": sum(seqs.values()) + len(seqs), "gaps": 0, "complete": True,
                        "finished_by": "end of the recording", "samples": position * len(written)})
        if force:
            os.replace(temporary, out)
        else:
            try:
                os.link(temporary, out)  # no clobbering of a file that appeared meanwhile
            except FileExistsError:
                raise RecordingError(f"--out {out}: appeared while importing; pass --force to replace it") from None
            except OSError:
                os.replace(temporary, out)
    finally:
        with contextlib.suppress(OSError):
            temporary.unlink()
    return ImportResult(out, found.rows, found.rows * dt, found.levels, tuple(written), found.drive, derived)
