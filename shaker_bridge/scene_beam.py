"""The scene's beam as a model: the oscillator, the N-mode system and its projection, the step.

Every plant (native solver, FMU) builds the beam the scene describes from here, so the
native and the FMU plant play the same beam.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from granbeam.fmu_model import BeamSystem, ModalOscillator, SolverOptions, get_preset
from granbeam.fmu_model.modes import ModalProjection, ModalSolver, ModalSystem, beam_modal_system, modal_solver

from .scene import GaugeSpec, PlantSpec


def plant_model(spec: PlantSpec, gauges: GaugeSpec | None = None) -> tuple[ModalOscillator, BeamSystem]:
    """The oscillator the scene asks for and the beam it belongs to.

    The scene's bead load and modal damping in SI (``plant.parameters``, its ``[plant.load]``
    and ``[plant.damping]``) replace the preset's first (``LoadParameters.apply``); then
    ``damping_ratio`` zeta and ``fractional`` b replace the scaled values of
    docs/model.md section 4 while the modal mass, stiffness and saddle stay the
    beam's: c = 2 zeta m omega_0, beta_1 = b m omega_0^(2-q).
    """
    preset = get_preset(spec.preset)
    system = spec.parameters.apply(preset.beam_system)
    if spec.order is not None:
        system = system.with_order(spec.order)
    if gauges is not None:
        system = dataclasses.replace(system, gauge_positions=gauges.positions)
    if spec.drive_position is not None:
        system = dataclasses.replace(system, drive_position=spec.drive_position)
    oscillator = system.modal()
    m, omega0, q = oscillator.modal_mass, oscillator.natural_frequency, oscillator.order
    if spec.damping_ratio is not None:
        oscillator = dataclasses.replace(oscillator, modal_damping=2.0 * spec.damping_ratio * m * omega0)
    if spec.fractional is not None:
        oscillator = dataclasses.replace(oscillator,
                                         fractional_coefficient=spec.fractional * m * omega0 ** (2.0 - q))
    return oscillator, system


def plant_modal_system(spec: PlantSpec, gauges: GaugeSpec | None = None
                       ) -> tuple[ModalSystem, BeamSystem, ModalProjection]:
    """The ``plant.modes`` = N mode model of the scene (``granbeam.fmu_model.modes.beam_modal_system``),
    with the scene's damping and bead coefficient on every mode as the FMU's ``modes`` does
    (``damping.modal`` c and beta_1 of ``plant_model``, shared by all modes), and its
    ``ModalProjection`` onto midspan and gauges."""
    oscillator, system = plant_model(spec, gauges)
    modal = beam_modal_system(system, spec.modes)
    modal = dataclasses.replace(modal, modal_damping=np.full(spec.modes, oscillator.modal_damping),
                                fractional_coefficient=oscillator.fractional_coefficient)
    return modal, system, ModalProjection.of(system, spec.modes)


def substeps_per_sample(spec: PlantSpec, sample_rate: float) -> int:
    """Solver steps per DAQ interval: the fewest that keep the step <= ``spec.step``."""
    return max(1, math.ceil((1.0 / sample_rate) / spec.step - 1e-9))


def plant_solver(spec: PlantSpec, sample_rate: float, gauges: GaugeSpec | None = None
                 ) -> tuple[ModalSolver, BeamSystem, ModalProjection]:
    """The native solver of the scene's N-mode model at the rig's step (``substeps_per_sample``),
    its beam and its projection (``granbeam.fmu_model.modes.modal_solver``: one mode runs on the scalar
    kernels, the solver's own fast path)."""
    modal, system, projection = plant_modal_system(spec, gauges)
    substeps = substeps_per_sample(spec, sample_rate)
    options = SolverOptions(step=1.0 / sample_rate / substeps, tolerance=spec.tolerance)
    return modal_solver(modal, options), system, projection
