"""Scenes: what a virtual experiment models, parsed from TOML into frozen dataclasses.

A scene names the plant (native solver or FMU), the generator program, the DAQ
and which parts of the drive chain exist (docs/model.md section 1). A part that is
absent is ideal and costs nothing: no amplifier = 1 A/V without lag or clipping,
no exciter = 1 N/A without limit, no force sensor / no gauges = no channel.
Every key is checked where it enters: an unknown key or a value out of range
raises ``ParameterError`` naming ``section.key`` and the allowed range.
"""

from __future__ import annotations

import dataclasses
import enum
import math
import tomllib
from dataclasses import dataclass, field, fields
from importlib import resources
from pathlib import Path
from typing import Any

from granbeam.fmu_model.errors import ParameterError, check_finite
from granbeam.fmu_model.parameter_file import LoadParameters

MAX_MODES = 5  # Galerkin modes a plant may carry (as the FMU's ``modes``)
BEAM_LENGTH = 0.220  # m, span of the experiment-h45 beam (the only preset a scene takes)
NYQUIST_MARGIN = 0.45  # drive frequencies must stay below this fraction of the sample rate


class PlantKind(enum.Enum):
    """Who plays the beam."""

    NATIVE = "native"  # granbeam.fmu_model.solver.Solver in this process
    FMU = "fmu"  # the granbeam FMU through fmpy


class ProgramKind(enum.Enum):
    """What the signal generator plays."""

    LEVELS = "levels"  # sine at one frequency, amplitude levels held in turn
    SWEEP = "sweep"  # slow linear frequency sweep at one amplitude


def _number(name: str, value: Any, low: float, high: float, *, low_open: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ParameterError(name, value, f"a number {low} .. {high} (a TOML float or integer, "
                             f"not a {type(value).__name__})")
    number = check_finite(name, value)
    bad_low = number <= low if low_open else number < low
    if bad_low or number > high:
        raise ParameterError(name, value, f"{low} {'<' if low_open else '<='} {name} <= {high}")
    return number


def _integer(name: str, value: Any, low: int, high: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ParameterError(name, value, f"an integer {low} .. {high} (a TOML integer, "
                             f"not a {type(value).__name__})")
    if not low <= value <= high:
        raise ParameterError(name, value, f"an integer {low} .. {high}")
    return value


def _string(name: str, value: Any, allowed: str) -> str:
    if not isinstance(value, str):
        raise ParameterError(name, value, f"{allowed} (a TOML string, not a {type(value).__name__})")
    return value


MAX_SCENE_BYTES = 1_000_000  # a scene is a few kB; it is stored in every log, so it stays small
MAX_NAME_CHARACTERS = 100  # scene.name: it names the log file
MAX_DESCRIPTION_CHARACTERS = 4000  # scene.description: a paragraph, written into the log's metadata


NAME_CHARACTERS = frozenset("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789-_.")
KEY_CHARACTERS = NAME_CHARACTERS | {"/"}


@dataclass(frozen=True)
class PlantSpec:
    """The beam model and how it is integrated.

    ``preset``: fmu_model preset the oscillator comes from (a physical one: SI).
    ``order``: Caputo order q replacing the preset's (None = keep).
    ``damping_ratio`` / ``fractional``: scaled zeta and b (docs/model.md section 4)
    replacing the preset's, keeping its mass, stiffness and saddle (None = keep).
    ``tolerance``: relative error of the fast memory kernel.
    ``step``: largest solver step (s); the step used divides the DAQ interval.
    ``fmu``: path of a built FMU for kind = fmu (None = build one into the run's directory).
    ``modes``: number N of Galerkin modes, 1 .. 5 (docs/model.md section 3, "Several modes"):
    1 = the single mode of the preset, N > 1 = modes 1 .. N coupled by the cubic load.
    ``drive_position``: xi (m from the left support) replacing the preset's (None = keep).
    ``parameters``: the bead load and modal damping in SI (``[plant.load]``: linear_stiffness,
    cubic_stiffness, order, viscous_coefficient; ``[plant.damping]``: modal; each key optional,
    the preset's value otherwise), applied to the preset's beam first. The scaled keys then act on
    that beam: ``damping_ratio`` zeta and ``fractional`` b are taken relative to its modal mass and
    omega_0 (so with another k_L the same zeta is another c). A scene may not set a load key and
    its scaled counterpart (``order`` and ``load.order``, ``damping_ratio`` and ``damping.modal``,
    ``fractional`` and ``load.viscous_coefficient``): it is refused naming both.
    """

    kind: PlantKind = PlantKind.NATIVE
    preset: str = "experiment-h45"
    order: float | None = None
    damping_ratio: float | None = None
    fractional: float | None = None
    tolerance: float = 1e-10
    step: float = 2.5e-6
    fmu: str | None = None
    modes: int = 1
    drive_position: float | None = None
    parameters: LoadParameters = field(default_factory=LoadParameters)

    def __post_init__(self) -> None:
        _integer("plant.modes", self.modes, 1, MAX_MODES)
        if isinstance(self.parameters, dict):  # Scene.to_dict() form, from a log's metadata
            try:
                object.__setattr__(self, "parameters", LoadParameters(**self.parameters))
            except TypeError:
                raise ParameterError("plant.parameters", self.parameters,
                                     "the fields of LoadParameters") from None
        if not isinstance(self.parameters, LoadParameters):
            raise ParameterError("plant.load", self.parameters, "tables [plant.load] and [plant.damping]")
        for scaled, key in (("order", "order"), ("damping_ratio", "modal_damping"),
                            ("fractional", "viscous_coefficient")):
            if getattr(self, scaled) is not None and getattr(self.parameters, key) is not None:
                raise ParameterError(f"plant.{scaled}", getattr(self, scaled),
                                     f"absent when plant.{LoadParameters.variable(key)} is set "
                                     "(the same quantity twice: keep one)")
        if self.drive_position is not None:
            _number("plant.drive_position", self.drive_position, 0.0, BEAM_LENGTH, low_open=True)
            if self.drive_position >= BEAM_LENGTH:
                raise ParameterError("plant.drive_position", self.drive_position,
                                     f"0 < plant.drive_position < {BEAM_LENGTH} m (inside the span)")
        if not isinstance(self.kind, PlantKind):
            try:
                object.__setattr__(self, "kind", PlantKind(self.kind))
            except ValueError:
                raise ParameterError("plant.kind", self.kind, "native or fmu") from None
        _string("plant.preset", self.preset, "experiment-h45")
        if self.preset != "experiment-h45":
            raise ParameterError("plant.preset", self.preset,
                                 "experiment-h45 (the rig needs a physical, SI preset)")
        if self.order is not None:
            _number("plant.order", self.order, 1.0, 2.0, low_open=True)
            if self.order >= 2.0:
                raise ParameterError("plant.order", self.order, "1 < plant.order < 2")
        if self.damping_ratio is not None:
            _number("plant.damping_ratio", self.damping_ratio, 0.0, 10.0)
        if self.fractional is not None:
            _number("plant.fractional", self.fractional, 0.0, 100.0)
        _number("plant.tolerance", self.tolerance, 1e-15, 1e-2)
        _number("plant.step", self.step, 1e-9, 1e-3)
        if self.fmu is not None and (not isinstance(self.fmu, str) or not self.fmu.endswith(".fmu")):
            raise ParameterError("plant.fmu", self.fmu, "a path to a .fmu file (a string ending in .fmu)")


@dataclass(frozen=True)
class ProgramSpec:
    """The signal generator program (output in V at the generator's terminals).

    levels: sine at ``frequency`` (Hz); ``amplitudes`` (V peak) held for ``holds`` (s) in turn;
    ``frequencies`` (Hz, one a level) when given replaces ``frequency`` level by level (a
    stepped sine; the generator's phase stays continuous across the steps).
    sweep: ``amplitudes[0]`` (V) with the frequency going linearly from
    ``frequency`` to ``stop_frequency`` (Hz) over ``holds[0]`` (s).
    """

    kind: ProgramKind = ProgramKind.LEVELS
    frequency: float = 260.4
    amplitudes: tuple[float, ...] = (0.5,)
    holds: tuple[float, ...] = (0.5,)
    stop_frequency: float | None = None
    frequencies: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.kind, ProgramKind):
            try:
                object.__setattr__(self, "kind", ProgramKind(self.kind))
            except ValueError:
                raise ParameterError("program.kind", self.kind, "levels or sweep") from None
        _number("program.frequency", self.frequency, 0.0, 1e5, low_open=True)
        for name in ("amplitudes", "holds"):
            value = getattr(self, name)
            if isinstance(value, (int, float)):
                value = (value,)
            if not isinstance(value, (list, tuple)) or not value or len(value) > 1000:
                raise ParameterError(f"program.{name}", value, "a list of 1 .. 1000 numbers")
            object.__setattr__(self, name, tuple(value))
        object.__setattr__(self, "amplitudes", tuple(
            _number(f"program.amplitudes[{i}]", a, 0.0, 10.0) for i, a in enumerate(self.amplitudes)))
        object.__setattr__(self, "holds", tuple(
            _number(f"program.holds[{i}]", h, 0.0, 3600.0, low_open=True) for i, h in enumerate(self.holds)))
        if self.kind is ProgramKind.LEVELS:
            if len(self.holds) != len(self.amplitudes):
                raise ParameterError("program.holds", list(self.holds),
                                     f"one hold time per amplitude ({len(self.amplitudes)} values)")
            if self.stop_frequency is not None:
                raise ParameterError("program.stop_frequency", self.stop_frequency,
                                     "only with program.kind = sweep")
            if self.frequencies is not None:
                value = self.frequencies
                if not isinstance(value, (list, tuple)) or len(value) != len(self.amplitudes):
                    raise ParameterError("program.frequencies", value,
                                         f"one frequency (Hz) per amplitude ({len(self.amplitudes)} values)")
                object.__setattr__(self, "frequencies", tuple(
                    _number(f"program.frequencies[{i}]", f, 0.0, 1e5, low_open=True)
                    for i, f in enumerate(value)))
        else:
            if self.frequencies is not None:
                raise ParameterError("program.frequencies", self.frequencies, "only with program.kind = levels")
            if len(self.amplitudes) != 1 or len(self.holds) != 1:
                raise ParameterError("program.amplitudes", list(self.amplitudes),
                                     "one amplitude and one hold (the sweep time) for a sweep")
            if self.stop_frequency is None:
                raise ParameterError("program.stop_frequency", None, "a frequency in Hz for a sweep")
            _number("program.stop_frequency", self.stop_frequency, 0.0, 1e5, low_open=True)

    @property
    def duration(self) -> float:
        """Length of the program (s)."""
        return float(sum(self.holds))

    @property
    def highest_frequency(self) -> float:
        return max(self.frequency, self.stop_frequency or 0.0, *(self.frequencies or ()))

    @property
    def lowest_frequency(self) -> float:
        """The lowest frequency the program drives at (Hz)."""
        return min(*self.level_frequencies(), self.stop_frequency or math.inf)

    def level_frequencies(self) -> tuple[float, ...]:
        """The frequency (Hz) of each level (a sweep: its start frequency)."""
        return self.frequencies if self.frequencies is not None else (self.frequency,) * len(self.amplitudes)


@dataclass(frozen=True)
class DaqSpec:
    """The sampling clock shared by every channel: ``sample_rate`` (Hz) and
    ``block_size`` (samples per published message)."""

    sample_rate: float = 20000.0
    block_size: int = 1000

    def __post_init__(self) -> None:
        _number("daq.sample_rate", self.sample_rate, 100.0, 1e6)
        _integer("daq.block_size", self.block_size, 1, 100_000)

    @property
    def sample_interval(self) -> float:
        return 1.0 / self.sample_rate


@dataclass(frozen=True)
class AmplifierSpec:
    """Power amplifier in current mode: ``gain`` (A/V), first-order ``bandwidth``
    (Hz, -3 dB; None = unlimited), output ``clip`` (A peak; None = none)."""

    gain: float = 1.0
    bandwidth: float | None = 20000.0
    clip: float | None = 5.0

    def __post_init__(self) -> None:
        _number("amplifier.gain", self.gain, 0.0, 1000.0, low_open=True)
        if self.bandwidth is not None:
            _number("amplifier.bandwidth", self.bandwidth, 1.0, 1e8)
        if self.clip is not None:
            _number("amplifier.clip", self.clip, 0.0, 1000.0, low_open=True)


@dataclass(frozen=True)
class ExciterSpec:
    """Electrodynamic exciter: ``force_constant`` (N/A), ``force_limit`` (N peak; None = none),
    ``watchdog_timeout``: in real time, the force ramps to zero when no command came for
    this long (s; None = no watchdog; ``nodes.ExciterNode``)."""

    force_constant: float = 10.0
    force_limit: float | None = 45.0
    watchdog_timeout: float | None = 1.0

    def __post_init__(self) -> None:
        _number("exciter.force_constant", self.force_constant, 0.0, 1e4, low_open=True)
        if self.force_limit is not None:
            _number("exciter.force_limit", self.force_limit, 0.0, 1e5, low_open=True)
        if self.watchdog_timeout is not None:
            _number("exciter.watchdog_timeout", self.watchdog_timeout, 0.01, 60.0)


@dataclass(frozen=True)
class ForceSensorSpec:
    """Force sensor between rod and beam: ``sensitivity`` (V/N), white ``noise`` (V rms)."""

    sensitivity: float = 0.0225
    noise: float = 1e-4

    def __post_init__(self) -> None:
        _number("force_sensor.sensitivity", self.sensitivity, 0.0, 100.0, low_open=True)
        _number("force_sensor.noise", self.noise, 0.0, 10.0)


@dataclass(frozen=True)
class GaugeSpec:
    """Strain gauges in quarter bridges on the beam's bottom surface.

    ``positions`` (m from the left support), ``gauge_factor``, bridge
    ``excitation`` (V), white ``noise`` at the bridge output (V rms), DAQ input
    ``adc_range`` (+- V full scale) and ``adc_bits``.
    """

    positions: tuple[float, ...] = (0.095, 0.110, 0.125)
    gauge_factor: float = 2.0
    excitation: float = 2.0
    noise: float = 2e-7
    adc_range: float = 0.01
    adc_bits: int = 24

    def __post_init__(self) -> None:
        positions = self.positions
        if not isinstance(positions, (list, tuple)) or not 1 <= len(positions) <= 16:
            raise ParameterError("gauges.positions", positions, "a list of 1 .. 16 positions (m)")
        object.__setattr__(self, "positions", tuple(positions))
        for i, x in enumerate(self.positions):
            _number(f"gauges.positions[{i}]", x, 0.0, 0.220)
        _number("gauges.gauge_factor", self.gauge_factor, 0.1, 10.0)
        _number("gauges.excitation", self.excitation, 0.0, 20.0, low_open=True)
        _number("gauges.noise", self.noise, 0.0, 1.0)
        _number("gauges.adc_range", self.adc_range, 1e-6, 100.0)
        _integer("gauges.adc_bits", self.adc_bits, 8, 32)

    @property
    def adc_step(self) -> float:
        """One least significant bit (V)."""
        return 2.0 * self.adc_range / 2**self.adc_bits


@dataclass(frozen=True)
class RigSpec:
    """Transport settings: key ``prefix`` of every channel, ``status_rate`` (Hz, wall clock),
    ``seed`` of the noise generators."""

    prefix: str = "granbeam/rig"
    status_rate: float = 2.0
    seed: int = 1

    def __post_init__(self) -> None:
        prefix = self.prefix
        if (not isinstance(prefix, str) or not prefix or len(prefix) > MAX_NAME_CHARACTERS
                or not set(prefix) <= KEY_CHARACTERS or "" in prefix.split("/")):
            raise ParameterError("rig.prefix", prefix,
                                 f"a zenoh key like 'granbeam/rig' of at most {MAX_NAME_CHARACTERS} characters: "
                                 "words of letters, digits, - _ . joined by single /")
        _number("rig.status_rate", self.status_rate, 0.1, 100.0)
        _integer("rig.seed", self.seed, 0, 2**63 - 1)


@dataclass(frozen=True)
class Scene:
    """A whole virtual experiment. ``amplifier`` ... ``gauges`` None = part absent."""

    name: str
    description: str = ""
    plant: PlantSpec = field(default_factory=PlantSpec)
    program: ProgramSpec = field(default_factory=ProgramSpec)
    daq: DaqSpec = field(default_factory=DaqSpec)
    amplifier: AmplifierSpec | None = None
    exciter: ExciterSpec | None = None
    force_sensor: ForceSensorSpec | None = None
    gauges: GaugeSpec | None = None
    rig: RigSpec = field(default_factory=RigSpec)
    source: str = field(default="", compare=False, repr=False)  # TOML text it came from

    def __post_init__(self) -> None:
        if (not isinstance(self.name, str) or not self.name or len(self.name) > MAX_NAME_CHARACTERS
                or not set(self.name) <= NAME_CHARACTERS or self.name.startswith(".")):
            raise ParameterError("scene.name", self.name, f"a name of 1 .. {MAX_NAME_CHARACTERS} letters, "
                                 "digits, - _ . (it names the log file: no /, not starting with .)")
        if not isinstance(self.description, str) or len(self.description) > MAX_DESCRIPTION_CHARACTERS:
            raise ParameterError("scene.description", self.description,
                                 f"a string of at most {MAX_DESCRIPTION_CHARACTERS} characters")
        limit = NYQUIST_MARGIN * self.daq.sample_rate
        if self.program.highest_frequency > limit:
            raise ParameterError("program.frequency", self.program.highest_frequency,
                                 f"<= {limit:g} Hz ({NYQUIST_MARGIN} x daq.sample_rate)")

    @property
    def force_per_volt(self) -> float:
        """Nominal force at the beam per generator volt (N/V): amplifier gain x force constant."""
        gain = self.amplifier.gain if self.amplifier else 1.0
        constant = self.exciter.force_constant if self.exciter else 1.0
        return gain * constant

    def with_program(self, program: ProgramSpec) -> Scene:
        return dataclasses.replace(self, program=program)

    def to_dict(self) -> dict:
        """All parameters as plain data (enums by value), for metadata."""
        def plain(value):
            if isinstance(value, enum.Enum):
                return value.value
            if dataclasses.is_dataclass(value):
                return {f.name: plain(getattr(value, f.name)) for f in fields(value)
                        if f.name != "source"}
            if isinstance(value, tuple):
                return [plain(v) for v in value]
            return value
        return plain(self)


_SECTIONS = {
    "plant": PlantSpec, "program": ProgramSpec, "daq": DaqSpec, "amplifier": AmplifierSpec,
    "exciter": ExciterSpec, "force_sensor": ForceSensorSpec, "gauges": GaugeSpec, "rig": RigSpec,
}
_OPTIONAL = ("amplifier", "exciter", "force_sensor", "gauges")
_NULLABLE = {"bandwidth", "clip", "force_limit", "order", "damping_ratio", "fractional", "fmu",
             "stop_frequency", "drive_position", "watchdog_timeout"}


PLANT_TABLES = ("load", "damping")  # [plant.load], [plant.damping]: PlantSpec.parameters


def _section(name: str, cls, table: Any):
    if not isinstance(table, dict):
        raise ParameterError(name, table, "a TOML table")
    allowed = [f.name for f in fields(cls) if not (cls is PlantSpec and f.name == "parameters")]
    values = {}
    if cls is PlantSpec:
        tables = {key: table[key] for key in PLANT_TABLES if key in table}
        table = {key: value for key, value in table.items() if key not in PLANT_TABLES}
        values["parameters"] = LoadParameters.from_tables(tables, where="plant.")
        allowed += list(PLANT_TABLES)
    for key, value in table.items():
        if key not in allowed:
            raise ParameterError(f"{name}.{key}", value, "a key among " + ", ".join(allowed))
        if value == "none" and key in _NULLABLE:
            value = None  # TOML has no null: "none" switches an optional limit off
        values[key] = value
    try:
        return cls(**values)
    except TypeError as error:  # a value of the wrong type reached a comparison
        raise ParameterError(name, table, f"values of the documented types ({error})") from None


def parse_scene(text: str, origin: str = "<scene>") -> Scene:
    """A ``Scene`` from TOML text; errors name the key and its allowed range. Text past
    ``MAX_SCENE_BYTES`` and nesting past the parser's depth (arrays, inline tables, dotted
    keys thousands deep) are refused with the same one-line error."""
    if len(text) > MAX_SCENE_BYTES:
        raise ParameterError("scene", origin, f"a scene of at most {MAX_SCENE_BYTES} characters "
                             f"(this one has {len(text)})")
    try:
        return _parse_scene(text, origin)
    except RecursionError:
        raise ParameterError("scene", origin, "a TOML file nested a few levels deep (a scene's tables "
                             "hold numbers, strings and flat lists; this one nests past the parser's limit)") from None


def _parse_scene(text: str, origin: str) -> Scene:
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:
        raise ParameterError("scene", origin, f"valid TOML ({error})") from None
    allowed = ["scene", *_SECTIONS]
    for key in data:
        if key not in allowed:
            raise ParameterError(key, data[key], "a section among " + ", ".join(allowed))
    head = data.get("scene", {})
    if not isinstance(head, dict):
        raise ParameterError("scene", head, "a TOML table with name and description")
    for key in head:
        if key not in ("name", "description"):
            raise ParameterError(f"scene.{key}", head[key], "a key among name, description")
    parts = {name: _section(name, cls, data[name]) for name, cls in _SECTIONS.items() if name in data}
    for name, cls in _SECTIONS.items():
        if name not in parts and name not in _OPTIONAL:
            parts[name] = cls()
    description = head.get("description", "")
    if not isinstance(description, str):
        raise ParameterError("scene.description", description, "a string")
    stem = "".join(c if c in NAME_CHARACTERS else "-" for c in Path(origin).stem).lstrip(".")
    return Scene(name=head.get("name", stem or "scene"), description=description,
                 source=text, **parts)


def load_scene(path: str | Path) -> Scene:
    """Read and parse a scene file."""
    path = Path(path)
    try:
        size = path.stat().st_size
        if size > MAX_SCENE_BYTES:
            raise ParameterError("scene", str(path), f"a scene file of at most {MAX_SCENE_BYTES} bytes "
                                 f"(this one has {size})")
        with path.open("rb") as handle:  # read at most one byte past the limit: the file may grow
            raw = handle.read(MAX_SCENE_BYTES + 1)
        if len(raw) > MAX_SCENE_BYTES:
            raise ParameterError("scene", str(path), f"a scene file of at most {MAX_SCENE_BYTES} bytes")
        text = raw.decode("utf-8")
    except OSError as error:
        raise ParameterError("scene", str(path), f"a readable TOML file ({error.strerror})") from None
    except UnicodeDecodeError as error:
        raise ParameterError("scene", str(path), f"a UTF-8 TOML file (byte {error.start} is not UTF-8)") from None
    return parse_scene(text, str(path))


DEFAULT_SCENE_FILE = "default_scene.toml"


def default_scene() -> Scene:
    """The embedded default: the route to chaos (see the comments in the file)."""
    text = resources.files("granbeam.shaker_bridge").joinpath(DEFAULT_SCENE_FILE).read_text(encoding="utf-8")
    return parse_scene(text, DEFAULT_SCENE_FILE)


def seconds_to_samples(seconds: float, sample_rate: float) -> int:
    """Sample count of a time span on the DAQ clock (rounded to the nearest sample)."""
    return int(math.floor(seconds * sample_rate + 0.5))
