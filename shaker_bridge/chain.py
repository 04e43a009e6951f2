"""Signal models of the drive chain and the sensors, block by block (docs/model.md section 1).

Each model is a small stateful object whose ``process`` maps one block of
input samples to one block of output samples on the DAQ clock. Outputs depend
only on the inputs and the model's own state and seeded noise, so a run gives
the same samples whatever the pacing. Units are SI at every interface.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from granbeam.fmu_model.errors import ParameterError

from .chain_kernels import first_order_section
from .layout import NodeRole
from .plant_protocol import Plant
from .scene import (
    AmplifierSpec,
    ExciterSpec,
    ForceSensorSpec,
    GaugeSpec,
    ProgramKind,
    ProgramSpec,
    Scene,
    seconds_to_samples,
)


class ChainElement(Protocol):
    """What a processing node of the rig runs on each block: ``transform`` maps one block of
    each input channel (in the node's source order) to one block of each output channel, on
    the same sample times; ``counters`` are the element's running totals for its status
    (samples clipped, limited, ...); ``halt_reason`` is why the program must stop (the beam
    escaped), or None."""

    def transform(self, inputs: tuple[np.ndarray, ...]) -> tuple[np.ndarray, ...]:
        ...

    def counters(self) -> dict:
        ...

    def halt_reason(self) -> str | None:
        ...


class _OneToOne:
    """A chain element with one input and one output channel, written as ``process``."""

    def process(self, samples: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def transform(self, inputs: tuple[np.ndarray, ...]) -> tuple[np.ndarray, ...]:
        return (self.process(inputs[0]),)

    def counters(self) -> dict:
        return {}

    def halt_reason(self) -> str | None:
        return None


@dataclass(frozen=True)
class Setting:
    """What the generator plays from sample ``start`` on: ``amplitude`` (V peak),
    ``frequency`` (Hz) and ``sweep_rate`` (Hz/s, 0 for a steady sine)."""

    start: int
    amplitude: float
    frequency: float
    sweep_rate: float = 0.0
    source: str = "program"  # "program" or "control" (a live query)

    def as_dict(self) -> dict:
        return {"start": self.start, "amplitude": self.amplitude, "frequency": self.frequency,
                "sweep_rate": self.sweep_rate, "source": self.source}


class Generator:
    """Sine generator with a continuous phase: v_n = a_n sin(theta_n),
    theta_{n+1} = theta_n + 2 pi f_n / fs.

    The program is a list of settings; ``override`` applies a live change from a
    given sample on, until the program's next setting.
    """

    def __init__(self, program: ProgramSpec, sample_rate: float, duration: float) -> None:
        self.sample_rate = sample_rate
        self.total = max(1, seconds_to_samples(duration, sample_rate))
        self.settings: list[Setting] = []
        start = 0
        if program.kind is ProgramKind.LEVELS:
            for amplitude, hold, frequency in zip(program.amplitudes, program.holds,
                                                  program.level_frequencies()):
                self.settings.append(Setting(start, amplitude, frequency))
                start += seconds_to_samples(hold, sample_rate)
        else:
            rate = (program.stop_frequency - program.frequency) / program.holds[0]
            self.settings.append(Setting(0, program.amplitudes[0], program.frequency, rate))
        self.program = program
        self.phase = 0.0
        self.position = 0
        self._overrides: list[Setting] = []

    @property
    def finished(self) -> bool:
        return self.position >= self.total

    def override(self, amplitude: float | None, frequency: float | None) -> Setting:
        """A live change from the next block on (V, Hz); returns the setting applied."""
        current = self.setting_at(self.position)
        if amplitude is not None and not 0.0 <= amplitude <= 10.0:
            raise ParameterError("amplitude", amplitude, "0 <= amplitude <= 10 V")
        nyquist = 0.45 * self.sample_rate
        if frequency is not None and not 0.0 < frequency <= nyquist:
            raise ParameterError("frequency", frequency, f"0 < frequency <= {nyquist:g} Hz")
        setting = Setting(self.position,
                          current.amplitude if amplitude is None else float(amplitude),
                          self._frequency(current, self.position) if frequency is None else float(frequency),
                          0.0 if frequency is not None else current.sweep_rate, "control")
        self._overrides.append(setting)
        return setting

    def setting_at(self, index: int) -> Setting:
        program = [s for s in self.settings if s.start <= index][-1]
        live = [s for s in self._overrides if program.start <= s.start <= index]
        return live[-1] if live else program

    def frequency_at(self, index: int) -> float:
        """Frequency (Hz) at DAQ sample ``index``."""
        return float(self._frequency(self.setting_at(index), index))

    def _frequency(self, setting: Setting, index: int) -> float:
        return setting.frequency + setting.sweep_rate * (index - setting.start) / self.sample_rate

    def next_block(self, size: int) -> tuple[int, np.ndarray, list[Setting]]:
        """(first sample index, command samples in V, settings in force in the block)."""
        start = self.position
        count = min(size, self.total - start)
        index = start + np.arange(count)
        amplitude = np.empty(count)
        frequency = np.empty(count)
        used = []
        bounds = sorted({s.start for s in self.settings + self._overrides if start < s.start < start + count})
        for lo, hi in zip([start, *bounds], [*bounds, start + count]):
            setting = self.setting_at(lo)
            used.append(setting)
            sl = slice(lo - start, hi - start)
            amplitude[sl] = setting.amplitude
            frequency[sl] = self._frequency(setting, index[sl])
        increments = 2.0 * math.pi * frequency / self.sample_rate
        phases = self.phase + np.concatenate(([0.0], np.cumsum(increments[:-1])))
        command = amplitude * np.sin(phases)
        self.phase = math.fmod(self.phase + float(np.sum(increments)), 2.0 * math.pi)
        self.position += count
        return start, command, used


class Amplifier(_OneToOne):
    """tau i' + i = G v (tau = 1/(2 pi bandwidth)), then clipped at +-clip (A).

    The filter is the exact solution for an input linear between samples, so it
    has no extra delay and its DC gain is G; without a bandwidth it is i = G v.
    """

    def __init__(self, spec: AmplifierSpec | None, sample_rate: float) -> None:
        self.gain = spec.gain if spec else 1.0
        self.clip = spec.clip if spec else None
        self.bandwidth = spec.bandwidth if spec else None
        self.clipped = 0  # samples that hit the clip
        self._section = None  # (b0, b1, a1) of the filter
        self._state = 0.0
        if self.bandwidth is not None:
            dt = 1.0 / sample_rate
            tau = 1.0 / (2.0 * math.pi * self.bandwidth)
            a = math.exp(-dt / tau)
            c = tau / dt * (1.0 - a)
            self._section = (self.gain * (1.0 - c), self.gain * (c - a), -a)

    @property
    def coefficients(self) -> tuple[np.ndarray, np.ndarray]:
        """(b, a) of the discrete filter, as scipy.signal.lfilter takes them (A/V)."""
        if self._section is None:
            return np.array([self.gain]), np.array([1.0])
        b0, b1, a1 = self._section
        return np.array([b0, b1]), np.array([1.0, a1])

    def response(self, frequency: float) -> complex:
        """Steady-state transfer i/v at ``frequency`` (Hz) of the continuous filter (A/V)."""
        if self.bandwidth is None:
            return complex(self.gain)
        return self.gain / complex(1.0, frequency / self.bandwidth)

    def process(self, command: np.ndarray) -> np.ndarray:
        if self._section is not None:
            current, self._state = first_order_section(*self._section, np.asarray(command, dtype=float),
                                                       self._state)
        else:
            current = self.gain * command
        if self.clip is not None:
            self.clipped += int(np.count_nonzero(np.abs(current) > self.clip))
            current = np.clip(current, -self.clip, self.clip)
        return current

    def counters(self) -> dict:
        return {"clipped": self.clipped}


class Exciter(_OneToOne):
    """F = K i, limited to +-force_limit (N): the force pushed into the beam.

    ``ramp_down(count)`` is the watchdog's way out: the force from its last value to zero
    over ``count`` samples (half a cosine), after which the exciter stays off."""

    def __init__(self, spec: ExciterSpec | None) -> None:
        self.force_constant = spec.force_constant if spec else 1.0
        self.force_limit = spec.force_limit if spec else None
        self.limited = 0
        self.last_force = 0.0  # N, the last sample pushed into the beam
        self.off = False  # the watchdog switched the exciter off

    def process(self, current: np.ndarray) -> np.ndarray:
        force = self.force_constant * current
        if self.force_limit is not None:
            self.limited += int(np.count_nonzero(np.abs(force) > self.force_limit))
            force = np.clip(force, -self.force_limit, self.force_limit)
        if self.off:
            force = np.zeros_like(force)
        if force.size:
            self.last_force = float(force[-1])
        return force

    def ramp_down(self, count: int) -> np.ndarray:
        """``count`` samples from the last force to 0 N (half a cosine, ending at exactly 0);
        the exciter is off from then on (N)."""
        k = np.arange(1, count + 1)
        force = self.last_force * 0.5 * (1.0 + np.cos(np.pi * k / count))
        self.off, self.last_force = True, 0.0
        return force

    def counters(self) -> dict:
        return {"limited": self.limited, "off": self.off}


class ForceSensor(_OneToOne):
    """v = S F + white noise (V)."""

    def __init__(self, spec: ForceSensorSpec, seed: int) -> None:
        self.sensitivity = spec.sensitivity
        self.noise = spec.noise
        self._rng = np.random.default_rng(seed)

    def process(self, force: np.ndarray) -> np.ndarray:
        signal = self.sensitivity * force
        if self.noise > 0.0:
            signal = signal + self._rng.normal(0.0, self.noise, force.size)
        return signal


def bridge_voltage(strain: np.ndarray, gauge_factor: float, excitation: float) -> np.ndarray:
    """Quarter Wheatstone bridge with one active gauge (V):
    v = V_ex (GF eps / 4) / (1 + GF eps / 2)."""
    x = gauge_factor * strain
    return excitation * 0.25 * x / (1.0 + 0.5 * x)


def bridge_strain(voltage: np.ndarray, gauge_factor: float, excitation: float) -> np.ndarray:
    """Inverse of ``bridge_voltage``: eps = 4 v / (GF (V_ex - 2 v))."""
    return 4.0 * voltage / (gauge_factor * (excitation - 2.0 * voltage))


class StrainGauges:
    """Bridge voltage of each gauge plus white noise, digitized by the DAQ's ADC
    (rounded to the LSB, clipped to +-adc_range). Input: the bending strain at each
    gauge (m/m); each gauge has its own noise stream (seed, gauge)."""

    def __init__(self, spec: GaugeSpec, seed: int) -> None:
        self.spec = spec
        self.saturated = 0
        self._rngs = [np.random.default_rng([seed, gauge]) for gauge in range(len(spec.positions))]

    def transform(self, inputs: tuple[np.ndarray, ...]) -> tuple[np.ndarray, ...]:
        """The strain (m/m) at each gauge -> its digitized bridge voltage (V)."""
        return tuple(self._digitize(np.asarray(strain, dtype=float), rng)
                     for strain, rng in zip(inputs, self._rngs, strict=True))

    def counters(self) -> dict:
        return {"saturated": self.saturated}

    def halt_reason(self) -> str | None:
        return None

    def _digitize(self, strain: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        spec = self.spec
        v = bridge_voltage(strain, spec.gauge_factor, spec.excitation)
        if spec.noise > 0.0:
            v = v + rng.normal(0.0, spec.noise, v.size)
        self.saturated += int(np.count_nonzero(np.abs(v) > spec.adc_range))
        return np.clip(np.round(v / spec.adc_step) * spec.adc_step, -spec.adc_range, spec.adc_range)


def build_element(role: NodeRole, scene: Scene, plant: Plant | None = None) -> ChainElement:
    """The signal model of the node playing ``role``. An absent part is an ideal unit
    transfer (1 A/V, 1 N/A): such a node does not exist and its input is used as it is."""
    from .plant import PlantElement  # the beam's element wraps a plant (plant.py imports no chain)

    seed = scene.rig.seed
    factories = {
        NodeRole.AMPLIFIER: lambda: Amplifier(scene.amplifier, scene.daq.sample_rate),
        NodeRole.EXCITER: lambda: Exciter(scene.exciter),
        NodeRole.FORCE_SENSOR: lambda: ForceSensor(scene.force_sensor, seed * 7919 + 1),
        NodeRole.BEAM: lambda: PlantElement(plant),
        NodeRole.GAUGES: lambda: StrainGauges(scene.gauges, seed * 7919 + 2),
    }
    return factories[role]()
