"""The beam of the virtual rig: the native fractional solver, or the granbeam FMU.

The plant receives the point force F0 at the drive position (N) on the DAQ
clock and returns, at the same sample times, with one mode (``plant.modes`` = 1)
the modal displacement U (m); with N > 1 modes a list: the midspan deflection
w(L/2) (m) and the bending strain at each gauge (m/m), both summed over the
modes by ``fmu_model.modes.ModalProjection``. The force is taken as linear
between samples (first-order hold). The native plant feeds that history to
``fmu_model.solver.Solver`` (or ``ModalSystemSolver``) node by node in one call
per block; the FMU plant holds the mean force of each sample interval over one
co-simulation step (fmpy).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from fmu_model import Solver, SolverOptions
from fmu_model.errors import SolverError
from fmu_model.modes import ModalSystemSolver
from fmu_model.solver import RunStatus

from .beam_model import plant_modal_system, plant_model, substeps_per_sample  # noqa: F401 (re-exported)
from .scene import GaugeSpec, PlantKind, PlantSpec


class NativePlant:
    """The beam played by the native solver (fast memory): ``Solver`` on one mode,
    ``ModalSystemSolver`` on ``plant.modes`` > 1 (fed the point force itself)."""

    kind = PlantKind.NATIVE

    def __init__(self, spec: PlantSpec, sample_rate: float, gauges: GaugeSpec | None = None) -> None:
        self.spec = spec
        self.n_modes = spec.modes
        self.oscillator, self.system = plant_model(spec, gauges)
        self.gauges = gauges
        self.sample_rate = sample_rate
        self.substeps = substeps_per_sample(spec, sample_rate)
        self.options = SolverOptions(step=1.0 / sample_rate / self.substeps, tolerance=spec.tolerance)
        if self.n_modes == 1:
            self.solver = Solver(self.oscillator, self.options)
            self.projection = None
        else:
            self.modal_system, _, self.projection = plant_modal_system(spec, gauges)
            self.solver = ModalSystemSolver(self.modal_system, self.options)
        self.state = self.solver.initial_state()
        # load the numba kernels now (from the on-disk cache), not inside the first block
        self.solver.run(self.state, self.options.step, node_force=np.zeros(2))
        self._last_force: float | None = None  # solver forcing at the last sample (N)
        self.escaped = False
        self.t_escape: float | None = None
        self.steps = 0

    @property
    def drive_factor(self) -> float:
        return self.system.drive_factor

    def describe(self) -> dict:
        out = {"kind": self.kind.value, "solver_step_s": self.options.step,
               "substeps_per_sample": self.substeps, "memory": self.options.memory.value,
               "memory_terms": self.solver.memory_terms, "tolerance": self.options.tolerance,
               "force_hold": "linear between samples", "modes": self.n_modes}
        if self.n_modes > 1:
            out["solver"] = "fmu_model.modes.ModalSystemSolver"
        return out

    def process(self, force: np.ndarray) -> np.ndarray | list[np.ndarray]:
        """At the sample times of ``force`` (point force F0, N): one mode, the modal
        displacement U (m); several, [w(L/2) (m), strain at each gauge (m/m)]."""
        if self.n_modes > 1:
            return self._outputs(self._modal_run(np.asarray(force, dtype=float)))
        return self._modal_run(np.asarray(force, dtype=float) * self.drive_factor)

    def _outputs(self, modal: np.ndarray) -> list[np.ndarray]:
        """(samples, N) modal amplitudes -> [midspan deflection, strain at each gauge]."""
        p = self.projection
        out = [modal @ p.midspan_factors]
        if self.gauges is not None:
            out += list((modal @ p.strain_factors.T).T)
        return out

    def _modal_run(self, modal: np.ndarray) -> np.ndarray:
        """Modal displacement(s) at the sample times of ``modal``, the solver's forcing
        (one mode: the modal force Phi(xi) F0; several: the point force F0), N."""
        shape = (modal.size,) if self.n_modes == 1 else (modal.size, self.n_modes)
        out = np.full(shape, np.nan)
        if self.escaped or modal.size == 0:
            return out
        if self._last_force is None:
            out[0] = self.solver.displacement(self.state)
            nodes, first = modal, 1
        else:
            nodes, first = np.concatenate(([self._last_force], modal)), 0
        self._last_force = float(modal[-1])
        intervals = nodes.size - 1
        if intervals == 0:
            return out
        sub = self.substeps
        node_force = np.interp(np.arange(intervals * sub + 1) / sub, np.arange(intervals + 1), nodes)
        trajectory = self.solver.run(self.state, (node_force.size - 1) * self.options.step,
                                     record_every=sub, node_force=node_force)
        self.steps += trajectory.steps
        if trajectory.status is RunStatus.STEP_TOO_LARGE:
            raise SolverError(f"plant: {trajectory.message} (plant.step = {self.spec.step})")
        out[first:first + trajectory.displacement.shape[0]] = trajectory.displacement
        if trajectory.escaped:
            self.escaped = True
            self.t_escape = trajectory.t_escape
        else:
            self.state = trajectory.state
        return out


def make_plant(spec: PlantSpec, sample_rate: float, gauges: GaugeSpec | None = None,
               workdir: Path | None = None):
    """The plant a scene asks for."""
    if spec.kind is PlantKind.NATIVE:
        return NativePlant(spec, sample_rate, gauges)
    from .fmu_plant import FmuPlant

    return FmuPlant(spec, sample_rate, gauges, workdir)
