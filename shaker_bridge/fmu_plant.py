"""The beam played by the granbeam FMU (granbeam.fmu_model.fmu) through fmpy: the native FMU unless
the scene names another (``plant.fmu``, e.g. one built with ``--runtime python``).

One co-simulation step per DAQ interval: the FMU holds its input ``F_d`` over the
step, so the plant feeds the mean of the force at the interval's two samples (the
same area as the native plant's linear hold) and reads, at the step's end, the
FMU's own physical outputs for every number of modes: ``midspan.deflection``,
``strain[i]`` at each gauge and ``bead_force`` (``PlantOutputs``). The parameters
the scene sets (modes, order, damping, bead coefficient, drive and gauge positions,
step, tolerance) are written in initialization mode, so a prebuilt FMU plays the
same beam as one built for the run.
"""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np

from granbeam.fmu_model.errors import GranbeamError, ParameterError
from granbeam.fmu_model.fmu.archive import inspect as inspect_archive
from granbeam.fmu_model.fmu.host import FmuCallError, FmuHost
from granbeam.fmu_model.fmu.interface import GAUGE_COUNT

from .scene_beam import plant_model, substeps_per_sample
from .plant_protocol import PlantOutputs
from .scene import GaugeSpec, PlantKind, PlantSpec

REQUIRED = ("F_d", "modes", "midspan.deflection", "bead_force", "escaped")


def fmu_parameters(spec: PlantSpec, sample_rate: float, gauges: GaugeSpec | None = None) -> dict:
    """The FMU variable values that make the granbeam FMU play the scene's beam (``plant_model``)
    with one FMU step per DAQ interval of ``sample_rate`` (Hz)."""
    oscillator, system = plant_model(spec, gauges)
    values = {
        "modes": spec.modes,
        "load.linear_stiffness": system.load.linear_stiffness,
        "load.cubic_stiffness": system.load.cubic_stiffness,
        "load.order": oscillator.order,
        "damping.measured": True,
        "damping.modal": oscillator.modal_damping,
        # beta_1 = beta_0 L / 2
        "load.viscous_coefficient": 2.0 * oscillator.fractional_coefficient / system.beam.length,
        "drive_position": system.drive_position,
        "solver.internal_step": 1.0 / sample_rate / substeps_per_sample(spec, sample_rate),
        "solver.tolerance": spec.tolerance,
        "source.F0": 0.0,
    }
    for i in range(len(gauges.positions) if gauges is not None else 0):
        values[f"gauge_positions[{i + 1}]"] = system.gauge_positions[i]
    return values


class FmuPlant:
    """The beam as an FMU (FMI 2 co-simulation) loaded by fmpy (``Plant``)."""

    kind = PlantKind.FMU

    def __init__(self, spec: PlantSpec, sample_rate: float, gauges: GaugeSpec | None = None,
                 workdir: Path | None = None) -> None:
        self.spec = spec
        self.n_modes = spec.modes
        self.oscillator, self.system = plant_model(spec, gauges)
        self.gauge_count = len(gauges.positions) if gauges is not None else 0
        if self.gauge_count > GAUGE_COUNT:
            raise ParameterError("gauges.positions", list(gauges.positions),
                                 f"at most {GAUGE_COUNT} gauges with plant.kind = fmu "
                                 f"(the FMU outputs strain[1 .. {GAUGE_COUNT}])")
        self.sample_rate = sample_rate
        self.dt = 1.0 / sample_rate
        self.substeps = substeps_per_sample(spec, sample_rate)
        workdir = Path(workdir or ".")
        if spec.fmu is not None:
            path = Path(spec.fmu)
            if not path.is_file():
                raise ParameterError("plant.fmu", spec.fmu, "an existing .fmu file")
        else:
            from granbeam.fmu_model.fmu.builder import build_fmu

            path = build_fmu(workdir / "GranularBeam.fmu")
        self.path = path
        inspect_archive(path)  # members, sizes, XML and binary, before anything is read or loaded
        with zipfile.ZipFile(path) as archive:
            self.model_description = archive.read("modelDescription.xml")
        self.host = FmuHost(path, "beam", unzip_dir=workdir / "fmu-unzipped")
        try:
            missing = [name for name in REQUIRED if name not in self.host.refs]
            if missing:
                raise GranbeamError(f"{path}: no variable {', '.join(missing)}: not a granbeam FMU of this "
                                    "version (rebuild it with granbeam fmu build)")
            self.host.start(fmu_parameters(spec, sample_rate, gauges))
        except Exception:
            self.host.close()
            raise
        self._outputs = ["midspan.deflection", "bead_force"] + [f"strain[{i + 1}]" for i in range(self.gauge_count)]
        self._advance = self.host.stepper(["F_d"], self._outputs)
        self._last_force: float | None = None
        self.escaped = False
        self.t_escape: float | None = None
        self.steps = 0

    def describe(self) -> dict:
        generation = self.host.description.generationTool or ""
        return {"kind": self.kind.value, "fmu": str(self.path), "fmu_generation_tool": generation,
                "solver_step_s": self.dt / self.substeps, "substeps_per_sample": self.substeps,
                "tolerance": self.spec.tolerance,
                "force_hold": "F_d = mean of the two samples, held over each DAQ interval",
                "modes": self.n_modes}

    def attachments(self) -> tuple[tuple[str, str, bytes], ...]:
        """The FMU's modelDescription.xml."""
        return (("modelDescription.xml", "application/xml", self.model_description),)

    def _read(self) -> list[float]:
        """[w(L/2) (m), bead force (N), strain at each gauge (m/m)] now."""
        return self.host.real(self._outputs)

    def _step(self, force: float) -> list[float] | None:
        """One DAQ interval with ``force`` held; None once the beam has escaped."""
        try:
            row = self._advance(self.dt, (force,))
        except FmuCallError as error:
            if not self.host.boolean("escaped"):
                raise GranbeamError(f"FMU doStep failed at t = {self.host.time:.6g} s: {error}") from None
            self.escaped, self.t_escape = True, self.host.time
            return None
        self.steps += self.substeps
        return row

    def process(self, force: np.ndarray) -> PlantOutputs:
        """The beam at the sample times of ``force`` (point force F0, N); NaN after an escape."""
        force = np.asarray(force, dtype=float)
        out = np.full((force.size, len(self._outputs)), np.nan)
        for k, value in enumerate(force):
            if self.escaped:
                break
            row = self._read() if self._last_force is None else self._step(0.5 * (self._last_force + value))
            if row is not None:
                out[k] = row
            self._last_force = float(value)
        return PlantOutputs(midspan=out[:, 0], strains=tuple(out[:, 2 + i] for i in range(self.gauge_count)),
                            bead_force=out[:, 1])

    def close(self) -> None:
        self.host.close()
