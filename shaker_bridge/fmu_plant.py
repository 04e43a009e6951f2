"""The beam played by the granbeam FMU (fmu_model.fmu) through fmpy.

One co-simulation step per DAQ interval: the FMU holds its input ``F_d`` over
the step, so the plant feeds the mean of the force at the interval's two
samples (the same area as the native plant's linear hold) and reads
``modal.displacement`` at the step's end (``plant.modes`` > 1: the FMU's
``modes`` is set and the plant reads ``midspan.deflection`` and ``strain[i]``,
the FMU's own sums over the modes, as the native plant publishes them). The parameters the scene sets are
written in initialization mode, so a prebuilt FMU (``plant.fmu``) plays the
same beam as one built for the run.
"""

from __future__ import annotations

import shutil
import zipfile
from pathlib import Path

import numpy as np

from fmu_model.errors import GranbeamError, ParameterError

from fmu_model.fmu.interface import GAUGE_COUNT

from .beam_model import plant_model, substeps_per_sample
from .plant_protocol import PlantOutputs
from .scene import GaugeSpec, PlantKind, PlantSpec


class FmuPlant:
    """The beam as an FMU (FMI 2 co-simulation) loaded by fmpy."""

    kind = PlantKind.FMU

    def __init__(self, spec: PlantSpec, sample_rate: float, gauges: GaugeSpec | None = None,
                 workdir: Path | None = None) -> None:
        from fmpy import extract, read_model_description
        from fmpy.fmi2 import FMU2Slave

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
            from fmu_model.fmu.builder import build_fmu

            path = build_fmu(workdir / "GranularBeam.fmu")
        self.path = path
        with zipfile.ZipFile(path) as archive:
            self.model_description = archive.read("modelDescription.xml")
        description = read_model_description(str(path))
        self._refs = {v.name: v.valueReference for v in description.modelVariables}
        for name in ("F_d", "modal.displacement", "escaped"):
            if name not in self._refs:
                raise GranbeamError(f"{path}: no variable {name}: not a granbeam FMU")
        self._unzipped = extract(str(path), unzipdir=str(workdir / "fmu-unzipped"))
        self.fmu = FMU2Slave(guid=description.guid, unzipDirectory=self._unzipped,
                             modelIdentifier=description.coSimulation.modelIdentifier,
                             instanceName="beam")
        self.fmu.instantiate()
        self.fmu.setupExperiment(startTime=0.0)
        self.fmu.enterInitializationMode()
        self._set_parameters()
        self.fmu.exitInitializationMode()
        self.time = 0.0
        self._last_force: float | None = None
        self.escaped = False
        self.t_escape: float | None = None
        self.steps = 0

    def _set_parameters(self) -> None:
        o, beam = self.oscillator, self.system.beam
        reals = {
            "load.order": o.order,
            "damping.modal": o.modal_damping,
            "load.viscous_coefficient": 2.0 * o.fractional_coefficient / beam.length,  # beta_1 = beta_0 L / 2
            "drive_position": self.system.drive_position,
            "solver.internal_step": self.dt / self.substeps,
            "solver.tolerance": self.spec.tolerance,
            "source.F0": 0.0,
        }
        self.fmu.setReal([self._refs[k] for k in reals], list(reals.values()))
        self.fmu.setBoolean([self._refs["damping.measured"]], [True])
        if "modes" not in self._refs:
            raise GranbeamError(f"{self.path}: no parameter modes: rebuild the FMU")
        self.fmu.setInteger([self._refs["modes"]], [self.n_modes])
        names = [f"gauge_positions[{i + 1}]" for i in range(self.gauge_count)]
        self.fmu.setReal([self._refs[k] for k in names], list(self.system.gauge_positions)[:self.gauge_count])
        self._outputs = [self._refs["midspan.deflection"], self._refs["bead_force"]] + [
            self._refs[f"strain[{i + 1}]"] for i in range(self.gauge_count)]

    @property
    def drive_factor(self) -> float:
        return self.system.drive_factor

    def describe(self) -> dict:
        return {"kind": self.kind.value, "fmu": str(self.path), "solver_step_s": self.dt / self.substeps,
                "substeps_per_sample": self.substeps, "tolerance": self.spec.tolerance,
                "force_hold": "F_d = mean of the two samples, held over each DAQ interval",
                "modes": self.n_modes}

    def _step(self, force: float) -> float:
        from fmpy.fmi1 import FMICallException

        self.fmu.setReal([self._refs["F_d"]], [force])
        try:
            self.fmu.doStep(currentCommunicationPoint=self.time, communicationStepSize=self.dt)
        except FMICallException:
            escaped = self.fmu.getBoolean([self._refs["escaped"]])[0]
            if not escaped:
                raise GranbeamError(f"FMU doStep failed at t = {self.time:.6g} s") from None
            self.escaped, self.t_escape = True, self.time
            return [float("nan")] * len(self._outputs)
        self.time += self.dt
        self.steps += self.substeps
        return self._read()

    def _read(self):
        """[w(L/2) (m), bead force (N), strain at each gauge (m/m)]."""
        return self.fmu.getReal(self._outputs)

    def process(self, force: np.ndarray) -> PlantOutputs:
        """The beam at the sample times of ``force`` (point force F0, N)."""
        force = np.asarray(force, dtype=float)
        out = np.full((force.size, len(self._outputs)), np.nan)
        for k, value in enumerate(force):
            if self.escaped:
                break
            if self._last_force is None:
                out[k] = self._read()
            else:
                out[k] = self._step(0.5 * (self._last_force + value))
            self._last_force = float(value)
        return PlantOutputs(midspan=out[:, 0], strains=tuple(out[:, 2:].T), bead_force=out[:, 1])

    def close(self) -> None:
        try:
            self.fmu.terminate()
            self.fmu.freeInstance()
        finally:
            shutil.rmtree(self._unzipped, ignore_errors=True)
