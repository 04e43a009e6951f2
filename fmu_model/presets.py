"""Named parameter sets: the numerical study and the rig at H = 45 mm (docs/model.md sections 1, 6)."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from .errors import ParameterError, check_positive
from .parameter_file import LoadParameters
from .parameters import BeamSystem, HarmonicDrive, ModalOscillator


@dataclass(frozen=True)
class Preset:
    """A model with a default drive and run length.

    ``physical`` presets are SI (N, m, s) and carry the ``beam_system`` they were
    projected from; the validation preset is per unit mass, in the study's units.
    ``step`` and ``t_final`` are in the preset's time unit.
    """

    name: str
    description: str
    oscillator: ModalOscillator
    drive: HarmonicDrive
    t_final: float
    step: float
    beam_system: BeamSystem | None = None

    def __post_init__(self) -> None:
        check_positive("t_final", self.t_final)
        check_positive("step", self.step)

    @property
    def physical(self) -> bool:
        return self.beam_system is not None

    def with_order(self, order: float) -> Preset:
        if self.beam_system is not None:
            system = self.beam_system.with_order(order)
            return replace(self, beam_system=system, oscillator=system.modal())
        return replace(self, oscillator=self.oscillator.with_order(order))

    def with_drive(self, drive: HarmonicDrive) -> Preset:
        return replace(self, drive=drive)

    def with_load(self, parameters: LoadParameters) -> Preset:
        """This physical preset with another bead load and modal damping (a parameters file)."""
        if self.beam_system is None:
            raise ParameterError("parameters", self.name, "a physical preset (the bead load is in SI)")
        system = parameters.apply(self.beam_system)
        return replace(self, beam_system=system, oscillator=system.modal())


def validation(order: float = 1.1) -> Preset:
    """docs/model.md section 6: m = 1, c = 0.4, k = 1, beta_1 = 0.1, gamma_1 = -1, omega = 0.8."""
    oscillator = ModalOscillator(
        modal_mass=1.0,
        modal_damping=0.4,
        modal_stiffness=1.0,
        cubic_stiffness=-1.0,
        fractional_coefficient=0.1,
        order=order,
    )
    return Preset(
        name="validation",
        description="numerical study of the paper, per unit mass (docs/model.md section 6)",
        oscillator=oscillator,
        drive=HarmonicDrive(amplitude=0.35, angular_frequency=0.8),
        t_final=500.0,
        step=0.001,
    )


EXPERIMENT_FREQUENCY = 350.0  # Hz, the frequency of the published route to chaos
EXPERIMENT_FORCE = 2.0  # N at the beam centre: a periodic response at 350 Hz


def experiment_h45(order: float | None = None) -> Preset:
    """Table 2 beam with the ADL identified at H = 45 mm, mode 1, centre drive, 350 Hz."""
    system = BeamSystem()
    if order is not None:
        system = system.with_order(order)
    omega0 = system.modal().natural_frequency
    return Preset(
        name="experiment-h45",
        description="rig of docs/model.md section 1 at H = 45 mm, first mode, drive at midspan (SI)",
        oscillator=system.modal(),
        drive=system.modal_drive(EXPERIMENT_FORCE, EXPERIMENT_FREQUENCY),
        t_final=0.2,
        step=0.005 / omega0,
        beam_system=system,
    )


PRESETS = {"validation": validation, "experiment-h45": experiment_h45}


def get_preset(name: str, order: float | None = None) -> Preset:
    """The preset called ``name``, with its order replaced when ``order`` is given."""
    try:
        factory = PRESETS[name]
    except KeyError:
        raise ParameterError("preset", name, " or ".join(sorted(PRESETS))) from None
    preset = factory()
    if order is not None:
        preset = preset.with_order(order)
    return preset


def forcing_period(preset: Preset) -> float:
    """2 pi / omega in the preset's time unit."""
    return 2.0 * math.pi / preset.drive.angular_frequency
