"""Why a run that escapes from period 1 shows no chaos: the numbers a user needs beside the verdict.

The Melnikov criterion (docs/model.md section 5) is necessary, not sufficient: above its
threshold the manifolds cross, but the orbit may still leave the well before any period
doubling. What decides it is the damping of the scaled form (docs/model.md section 4): the
viscous zeta and the fractional b, whose steady-state part in phase with the velocity acts like
a damping ratio zeta_b(Omega) = b Omega^(q-1) sin(q pi / 2) / 2 (``ScaledOscillator.
fractional_damping_ratio``). ``granbeam threshold`` and ``granbeam analyze`` print the
sentence of ``EscapeWithoutChaos``; the study's numerical route (the validation preset) is the
yardstick it quotes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from granbeam.fmu_model.parameters import ModalOscillator
from granbeam.fmu_model.presets import get_preset

from .melnikov import chaos_threshold


@dataclass(frozen=True)
class EscapeWithoutChaos:
    """The numbers behind "no chaos before escape" at one drive.

    Forces are F0 (N) at the drive point for a physical model (``drive_factor`` given), else
    F1 in the preset's unit. ``fractional`` b and ``order`` q of the scaled form,
    ``scaled_frequency`` Omega = omega / omega_0, ``damping_ratio`` zeta, ``fractional_damping_ratio``
    zeta_b(Omega); ``reference_damping`` zeta + zeta_b of the study's numerical route (the
    validation preset at its q = 1.1 and Omega = 0.8), the damping under which it doubles.
    """

    escape_force: float
    melnikov_force: float
    fractional: float
    order: float
    scaled_frequency: float
    damping_ratio: float
    fractional_damping_ratio: float
    reference_damping: float
    physical: bool
    highest_period: int | None = 1
    last_regular_force: float | None = None

    @property
    def total_damping(self) -> float:
        return self.damping_ratio + self.fractional_damping_ratio

    @property
    def escape_over_melnikov(self) -> float:
        return self.escape_force / self.melnikov_force if self.melnikov_force > 0 else math.inf

    def sentence(self) -> str:
        """One paragraph for the console and the report."""
        name = "F0" if self.physical else "F1"
        unit = " N" if self.physical else ""
        route = ("stayed period 1" if self.highest_period in (None, 1)
                 else f"reached period {self.highest_period} but no chaos")
        regular = ("" if self.last_regular_force is None
                   else f" (last regular level {name} = {self.last_regular_force:.4g}{unit})")
        return (f"why no chaos: the response {route} up to the escape over the saddle at "
                f"{name} = {self.escape_force:.4g}{unit}{regular}, {self.escape_over_melnikov:.3g} x the Melnikov "
                f"threshold {name} = {self.melnikov_force:.4g}{unit}; the criterion is necessary, not "
                f"sufficient. The beads' scaled fractional damping b = {self.fractional:.4g} (q = {self.order:.4g}) "
                f"acts at Omega = {self.scaled_frequency:.4g} like a damping ratio of "
                f"{self.fractional_damping_ratio:.3g} (b Omega^(q-1) sin(q pi/2) / 2), on top of the viscous "
                f"zeta = {self.damping_ratio:.3g}: {self.total_damping:.3g} in all, against "
                f"{self.reference_damping:.3g} on the study's numerical route, so the orbit reaches the "
                "saddle before it can double (docs/model.md section 10)")


def reference_damping() -> float:
    """zeta + zeta_b of the study's numerical route: the validation preset at q = 1.1, Omega = 0.8."""
    preset = get_preset("validation")
    scaled = preset.oscillator.scaled()
    omega = preset.drive.angular_frequency * scaled.time_scale
    return scaled.damping_ratio + scaled.fractional_damping_ratio(omega)


def escape_without_chaos(oscillator: ModalOscillator, angular_frequency: float, escape_F1: float,
                         drive_factor: float | None = None, highest_period: int | None = 1,
                         last_regular_F1: float | None = None) -> EscapeWithoutChaos:
    """The explanation for ``oscillator`` driven at omega (rad/s; dimensionless per unit mass)
    that escaped at modal force ``escape_F1`` without chaos; forces are reported as F0 =
    F1 / drive_factor (N) when ``drive_factor`` is given (a physical model)."""
    scaled = oscillator.scaled()
    omega = angular_frequency * scaled.time_scale
    melnikov = chaos_threshold(oscillator, angular_frequency, drive_factor)
    factor = abs(drive_factor) if drive_factor is not None else 1.0
    return EscapeWithoutChaos(
        escape_force=escape_F1 / factor,
        melnikov_force=melnikov.drive_force if drive_factor is not None else melnikov.modal_force,
        fractional=scaled.fractional, order=scaled.order, scaled_frequency=omega,
        damping_ratio=scaled.damping_ratio, fractional_damping_ratio=scaled.fractional_damping_ratio(omega),
        reference_damping=reference_damping(), physical=drive_factor is not None,
        highest_period=highest_period,
        last_regular_force=None if last_regular_F1 is None else last_regular_F1 / factor)
