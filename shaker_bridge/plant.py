"""The beam of the virtual rig: the native fractional solver, or the granbeam FMU.

A plant (``plant_protocol.Plant``) receives the point force F0 at the drive position (N)
on the DAQ clock and returns, at the same sample times, ``PlantOutputs``: the midspan
deflection w(L/2) (m), the bending strain at each gauge (m/m) and the bead force, all
summed over the ``plant.modes`` = N modes by ``granbeam.fmu_model.modes.ModalProjection`` (N = 1
is the ordinary case). The force is taken as linear between samples (first-order hold).
The native plant feeds that history to ``granbeam.fmu_model.modes.ModalSystemSolver`` node by
node, a block in chunks planned to take at most ``CHUNK_S`` so that a stop is honoured
within a fraction of a second; the FMU plant holds the mean force of each
sample interval over one co-simulation step (fmpy).
"""

from __future__ import annotations

import zipfile
from collections.abc import Callable
from pathlib import Path

import numpy as np

from granbeam.fmu_model.errors import GranbeamError, ParameterError, SolverError
from granbeam.fmu_model.solver import RunStatus

from .scene_beam import plant_modal_system, plant_model, plant_solver, substeps_per_sample  # noqa: F401
from .plant_protocol import Plant, PlantOutputs
from .scene import GaugeSpec, PlantKind, PlantSpec, Scene

STEP_COST_S = 2e-6  # wall time of one solver step per mode (s): 1.5 us at N = 1, 10 us at N = 5, measured
CHUNK_S = 0.25  # longest a solver call of the native plant is planned to take (s)
MAX_SOLVER_STEPS = 2e9  # most solver steps x modes a run may plan (about an hour of computing)


class PlantInterrupted(GranbeamError):
    """A stop was asked for while the plant was in a block: the block is not finished."""


def planned_cost(scene: Scene, duration: float) -> tuple[float, float]:
    """(solver steps, estimated wall seconds) of ``duration`` s of signal with ``scene``'s
    plant: steps = duration x sample rate x substeps, each ``STEP_COST_S`` x N."""
    substeps = substeps_per_sample(scene.plant, scene.daq.sample_rate)
    steps = duration * scene.daq.sample_rate * substeps
    return steps, steps * scene.plant.modes * STEP_COST_S


def check_cost(scene: Scene, duration: float) -> tuple[float, float]:
    """``planned_cost``, refused with ``ParameterError`` naming ``plant.step`` past
    ``MAX_SOLVER_STEPS`` (steps x modes)."""
    steps, seconds = planned_cost(scene, duration)
    if steps * scene.plant.modes > MAX_SOLVER_STEPS:
        fs = scene.daq.sample_rate
        smallest = duration * scene.plant.modes / MAX_SOLVER_STEPS
        raise ParameterError("plant.step", scene.plant.step,
                             f">= {smallest:.3g} s for {duration:g} s of signal at {fs:g} Hz with "
                             f"{scene.plant.modes} mode(s): {steps:.3g} solver steps, about "
                             f"{seconds / 3600:.1f} h; the rig plans at most {MAX_SOLVER_STEPS:.0e}")
    return steps, seconds


class NativePlant:
    """The beam played by the native solver (fast memory) on the ``plant.modes`` = N mode
    model of the scene (``beam_model.plant_solver``), fed the point force itself.

    ``interrupted``: asked between chunks of a block; when it returns True the block is
    abandoned with ``PlantInterrupted``."""

    kind = PlantKind.NATIVE

    def __init__(self, spec: PlantSpec, sample_rate: float, gauges: GaugeSpec | None = None,
                 interrupted: Callable[[], bool] | None = None) -> None:
        self.spec = spec
        self.n_modes = spec.modes
        self.solver, self.system, self.projection = plant_solver(spec, sample_rate, gauges)
        self.gauge_count = len(gauges.positions) if gauges is not None else 0
        self.sample_rate = sample_rate
        self.substeps = substeps_per_sample(spec, sample_rate)
        self.options = self.solver.options
        # each solver call has a fixed cost (about 9 ms at N = 5), so a block is split only
        # when it would take longer than CHUNK_S
        self.chunk_samples = max(1, int(CHUNK_S / (STEP_COST_S * self.n_modes * self.substeps)))
        self.interrupted = interrupted or (lambda: False)
        self.state = self.solver.initial_state()
        # load the numba kernels now (from the on-disk cache), not inside the first block
        self.solver.run(self.state, 2 * self.options.step, record_every=1, node_force=np.zeros(3))
        self._last_force: float | None = None  # point force at the last sample (N)
        self.escaped = False
        self.t_escape: float | None = None
        self.steps = 0

    def describe(self) -> dict:
        return {"kind": self.kind.value, "solver": type(self.solver).__name__,
                "solver_step_s": self.options.step, "substeps_per_sample": self.substeps,
                "memory": self.options.memory.value, "memory_terms": self.solver.memory_terms,
                "tolerance": self.options.tolerance, "force_hold": "linear between samples",
                "modes": self.n_modes, "chunk_samples": self.chunk_samples,
                "bead_force": "at the last sample of each solver call (NaN between)"}

    def attachments(self) -> tuple[tuple[str, str, bytes], ...]:
        return ()

    def process(self, force: np.ndarray) -> PlantOutputs:
        """The beam at the sample times of ``force`` (point force F0, N)."""
        modal, bead = self._modal_run(np.asarray(force, dtype=float))
        p = self.projection
        strains = tuple(modal @ p.strain_factors[i] for i in range(self.gauge_count))
        return PlantOutputs(midspan=modal @ p.midspan_factors, strains=strains, bead_force=bead)

    def _modal_run(self, force: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(samples, N) modal amplitudes (m) and the bead point force (N) at the sample times."""
        out = np.full((force.size, self.n_modes), np.nan)
        bead = np.full(force.size, np.nan)
        if self.escaped or force.size == 0:
            return out, bead
        if self._last_force is None:
            out[0] = self.solver.displacement(self.state)
            nodes, first = force, 1
        else:
            nodes, first = np.concatenate(([self._last_force], force)), 0
        self._last_force = float(force[-1])
        sub = self.substeps
        # sample k of ``out`` is node k + 1 - first of ``nodes``; chunks end on samples
        for lo in range(0, nodes.size - 1, self.chunk_samples):
            if self.interrupted():
                raise PlantInterrupted(f"plant: stopped inside a block ({lo} of {nodes.size - 1} "
                                       "sample intervals done)")
            hi = min(lo + self.chunk_samples, nodes.size - 1)
            node_force = np.interp(np.arange((hi - lo) * sub + 1) / sub, np.arange(hi - lo + 1),
                                   nodes[lo:hi + 1])
            trajectory = self.solver.run(self.state, (node_force.size - 1) * self.options.step,
                                         record_every=sub, node_force=node_force)
            self.steps += trajectory.steps
            if trajectory.status is RunStatus.STEP_TOO_LARGE:
                raise SolverError(f"plant: {trajectory.message} (plant.step = {self.spec.step})")
            records = trajectory.displacement  # one a sample, after the chunk's start
            k = lo + first
            out[k:k + records.shape[0]] = records
            if trajectory.escaped:
                self.escaped, self.t_escape = True, trajectory.t_escape
                break
            self.state = trajectory.state
            bead[k + records.shape[0] - 1] = self.projection.bead_point_force(trajectory.bead_force)
        return out, bead

    def close(self) -> None:
        """Nothing to release: the solver lives in this process."""


class PlantElement:
    """A plant as the beam node's chain element (``chain.ChainElement``): the force (N) ->
    the midspan deflection (m) and the strain at each gauge (m/m)."""

    def __init__(self, plant: Plant) -> None:
        self.plant = plant

    def transform(self, inputs: tuple[np.ndarray, ...]) -> tuple[np.ndarray, ...]:
        (force,) = inputs
        outputs = self.plant.process(force)
        return (outputs.midspan, *outputs.strains)

    def counters(self) -> dict:
        return {"escaped": self.plant.escaped, "t_escape": self.plant.t_escape,
                "solver_steps": self.plant.steps}

    def halt_reason(self) -> str | None:
        if not self.plant.escaped:
            return None
        return f"beam escaped over the saddle at t = {self.plant.t_escape:.6g} s"


def check_fmu_file(spec: PlantSpec) -> None:
    """``plant.fmu`` must be a readable FMU archive (a zip with a modelDescription.xml)."""
    if spec.fmu is None:
        return
    path = Path(spec.fmu)
    try:
        with zipfile.ZipFile(path) as archive:
            archive.getinfo("modelDescription.xml")
    except (OSError, zipfile.BadZipFile, KeyError) as error:
        reason = error.strerror if isinstance(error, OSError) and error.strerror else type(error).__name__
        raise ParameterError("plant.fmu", spec.fmu, f"a readable .fmu archive ({reason})") from None


def make_plant(spec: PlantSpec, sample_rate: float, gauges: GaugeSpec | None = None,
               workdir: Path | None = None, interrupted: Callable[[], bool] | None = None) -> Plant:
    """The plant a scene asks for."""
    if spec.kind is PlantKind.NATIVE:
        return NativePlant(spec, sample_rate, gauges, interrupted)
    check_fmu_file(spec)
    from .fmu_plant import FmuPlant

    return FmuPlant(spec, sample_rate, gauges, workdir)

