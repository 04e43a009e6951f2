"""Parameters of the granules-beam model (docs/model.md sections 1-4).

Physical quantities are SI at every interface. ``BeamSystem`` is the buried
beam of the rig; ``ModalOscillator`` is its single-mode Galerkin projection
(docs/model.md section 3), or a modal model given directly (the validation preset,
per unit mass); ``ScaledOscillator`` is the dimensionless form the solver
integrates (docs/model.md section 4).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

from .errors import (
    ParameterError,
    check_finite,
    check_non_negative,
    check_open_interval,
    check_positive,
)

ORDER_MIN = 1.0
ORDER_MAX = 2.0


def check_order(name: str, q: float) -> float:
    """The Caputo order q must lie in the open interval (1, 2)."""
    return check_open_interval(name, q, ORDER_MIN, ORDER_MAX)


@dataclass(frozen=True)
class Beam:
    """Simply supported steel beam (docs/model.md section 1, Table 2). SI units."""

    length: float = 0.220  # m
    width: float = 0.028  # m
    thickness: float = 0.0033  # m
    youngs_modulus: float = 210e9  # Pa
    density: float = 7850.0  # kg/m^3

    def __post_init__(self) -> None:
        for name in ("length", "width", "thickness", "youngs_modulus", "density"):
            check_positive(f"beam.{name}", getattr(self, name))

    @property
    def area(self) -> float:
        """Cross-section area S (m^2)."""
        return self.width * self.thickness

    @property
    def second_moment(self) -> float:
        """Second moment of area I (m^4) of the rectangular section."""
        return self.width * self.thickness**3 / 12.0

    @property
    def bending_stiffness(self) -> float:
        """E I (N m^2)."""
        return self.youngs_modulus * self.second_moment


@dataclass(frozen=True)
class GranularLoad:
    """Additional dynamic load of the beads (docs/model.md section 1), per unit beam length.

    ``linear_stiffness`` k_L (N/m^2), ``cubic_stiffness`` k_N (N/m^4, negative =
    softening), ``order`` q of the Caputo derivative, ``viscous_coefficient``
    beta_0 (N s^q/m^2), ``depth`` H (m) at which they were identified.
    k_N >= 0 is allowed for simulation (no saddles then).
    """

    linear_stiffness: float = 2.3e6
    cubic_stiffness: float = -1.6e15
    order: float = 1.4930
    viscous_coefficient: float = 47.78
    depth: float = 0.045

    def __post_init__(self) -> None:
        check_non_negative("load.linear_stiffness", self.linear_stiffness)
        check_finite("load.cubic_stiffness", self.cubic_stiffness)
        check_order("load.order", self.order)
        check_non_negative("load.viscous_coefficient", self.viscous_coefficient)
        check_non_negative("load.depth", self.depth)


@dataclass(frozen=True)
class Damping:
    """Beam damping: the measured modal damping c (N s/m), or, when it is None,
    Kelvin-Voigt structural damping eta (Pa s) projected on the mode."""

    modal: float | None = 5.10912
    kelvin_voigt: float = 0.0

    def __post_init__(self) -> None:
        if self.modal is not None:
            check_non_negative("damping.modal", self.modal)
        check_non_negative("damping.kelvin_voigt", self.kelvin_voigt)


@dataclass(frozen=True)
class ModalOscillator:
    """m U'' + c U' + k U + gamma_1 U^3 + beta_1 D^q U = F1 sin(omega t) (docs/model.md section 3).

    ``modal_mass`` m (kg), ``modal_damping`` c (N s/m), ``modal_stiffness`` k
    (N/m), ``cubic_stiffness`` gamma_1 (N/m^3; negative = softening),
    ``fractional_coefficient`` beta_1 (N s^q/m), ``order`` q in (1, 2).
    For the per-unit-mass validation preset the same fields hold numbers
    without physical units.
    """

    modal_mass: float
    modal_damping: float
    modal_stiffness: float
    cubic_stiffness: float
    fractional_coefficient: float
    order: float

    def __post_init__(self) -> None:
        check_positive("modal_mass", self.modal_mass)
        check_non_negative("modal_damping", self.modal_damping)
        check_positive("modal_stiffness", self.modal_stiffness)
        check_finite("cubic_stiffness", self.cubic_stiffness)
        check_non_negative("fractional_coefficient", self.fractional_coefficient)
        check_order("order", self.order)

    @property
    def natural_frequency(self) -> float:
        """omega_0 = sqrt(k/m) (rad/s)."""
        return math.sqrt(self.modal_stiffness / self.modal_mass)

    @property
    def gamma(self) -> float:
        """gamma = -gamma_1/m (1/(m^2 s^2)); positive for a softening cubic."""
        return -self.cubic_stiffness / self.modal_mass

    @property
    def mu(self) -> float:
        """mu = c/(2m) (1/s)."""
        return self.modal_damping / (2.0 * self.modal_mass)

    @property
    def beta(self) -> float:
        """beta = beta_1/m (s^(q-2))."""
        return self.fractional_coefficient / self.modal_mass

    @property
    def saddle_amplitude(self) -> float:
        """omega_0/sqrt(gamma) (m): the saddles of a softening cubic; inf without one."""
        if self.gamma <= 0.0:
            return math.inf
        return self.natural_frequency / math.sqrt(self.gamma)

    def with_order(self, order: float) -> ModalOscillator:
        return replace(self, order=order)

    def scaled(self) -> ScaledOscillator:
        """The dimensionless form of docs/model.md section 4."""
        omega0 = self.natural_frequency
        if self.cubic_stiffness != 0.0:
            length = math.sqrt(self.modal_stiffness / abs(self.cubic_stiffness))
        else:
            length = 1.0
        return ScaledOscillator(
            damping_ratio=self.mu / omega0,
            cubic=self.cubic_stiffness * length**2 / self.modal_stiffness,
            fractional=self.beta * omega0 ** (self.order - 2.0),
            order=self.order,
            length_scale=length,
            time_scale=1.0 / omega0,
            force_scale=self.modal_stiffness * length,
        )


@dataclass(frozen=True)
class ScaledOscillator:
    """x'' + 2 zeta x' + x + kappa x^3 + b D^q x = a(tau) (docs/model.md section 4).

    u = length_scale * x, t = time_scale * tau, modal force = force_scale * a.
    kappa is -1 for the softening beam (saddles at x = +-1), +1 hardening, 0 linear.
    """

    damping_ratio: float
    cubic: float
    fractional: float
    order: float
    length_scale: float = 1.0
    time_scale: float = 1.0
    force_scale: float = 1.0

    def __post_init__(self) -> None:
        check_non_negative("damping_ratio", self.damping_ratio)
        check_finite("cubic", self.cubic)
        check_non_negative("fractional", self.fractional)
        check_order("order", self.order)
        for name in ("length_scale", "time_scale", "force_scale"):
            check_positive(name, getattr(self, name))

    def fractional_damping_ratio(self, frequency: float) -> float:
        """zeta_b = b Omega^(q-1) sin(q pi/2) / 2: the damping ratio that the fractional term
        adds in steady harmonic motion at scaled frequency Omega (docs/model.md section 4)."""
        check_positive("frequency", frequency)
        return 0.5 * self.fractional * frequency ** (self.order - 1.0) * math.sin(0.5 * math.pi * self.order)


@dataclass(frozen=True)
class HarmonicDrive:
    """Modal force F1 sin(omega t): ``amplitude`` F1 (N, or per unit mass),
    ``angular_frequency`` omega (rad/s)."""

    amplitude: float
    angular_frequency: float

    def __post_init__(self) -> None:
        check_non_negative("amplitude", self.amplitude)
        check_non_negative("angular_frequency", self.angular_frequency)

    @property
    def frequency(self) -> float:
        """f = omega / (2 pi) (Hz)."""
        return self.angular_frequency / (2.0 * math.pi)


@dataclass(frozen=True)
class BeamSystem:
    """The buried beam of the rig, projected on mode ``mode`` (docs/model.md sections 2-3).

    ``drive_position`` xi (m) is where the force sensor meets the beam,
    ``gauge_positions`` (m) the strain gauges on the bottom surface.
    """

    beam: Beam = field(default_factory=Beam)
    load: GranularLoad = field(default_factory=GranularLoad)
    damping: Damping = field(default_factory=Damping)
    mode: int = 1
    drive_position: float = 0.110
    gauge_positions: tuple[float, ...] = (0.095, 0.110, 0.125)

    def __post_init__(self) -> None:
        if not isinstance(self.mode, int) or isinstance(self.mode, bool) or self.mode < 1:
            raise ParameterError("mode", self.mode, "an integer >= 1")
        length = self.beam.length
        xi = check_finite("drive_position", self.drive_position)
        if not 0.0 < xi < length:
            raise ParameterError("drive_position", xi, f"0 < drive_position < {length} m (the beam)")
        object.__setattr__(self, "gauge_positions", tuple(self.gauge_positions))
        for i, x in enumerate(self.gauge_positions):
            x = check_finite(f"gauge_positions[{i}]", x)
            if not 0.0 <= x <= length:
                raise ParameterError(
                    f"gauge_positions[{i}]", x, f"0 <= gauge position <= {length} m (on the beam)"
                )

    def mode_shape(self, x: float) -> float:
        """Phi_n(x) = sin(n pi x / L)."""
        return math.sin(self.mode * math.pi * x / self.beam.length)

    @property
    def drive_factor(self) -> float:
        """F1 / F0 = sin(n pi xi / L)."""
        return self.mode_shape(self.drive_position)

    @property
    def midspan_factor(self) -> float:
        """w(L/2) / U_n = sin(n pi / 2)."""
        return self.mode_shape(0.5 * self.beam.length)

    def strain_factors(self) -> tuple[float, ...]:
        """Bottom-surface bending strain per unit modal amplitude at each gauge (1/m).

        eps(x) = (T_h/2) w_xx(x) with w positive along the drive force, so a beam
        pushed up by the exciter shortens its bottom fibres: eps < 0 (docs/model.md section 3).
        """
        n_pi_over_l = self.mode * math.pi / self.beam.length
        half_thickness = 0.5 * self.beam.thickness
        return tuple(-half_thickness * n_pi_over_l**2 * self.mode_shape(x) for x in self.gauge_positions)

    def modal(self) -> ModalOscillator:
        """Single-mode Galerkin projection (docs/model.md section 3)."""
        beam, load, n = self.beam, self.load, self.mode
        length = beam.length
        n4pi4 = n**4 * math.pi**4
        if self.damping.modal is not None:
            c = self.damping.modal
        else:
            c = self.damping.kelvin_voigt * beam.second_moment * n4pi4 / (2.0 * length**3)
        return ModalOscillator(
            modal_mass=beam.density * beam.area * length / 2.0,
            modal_damping=c,
            modal_stiffness=(beam.bending_stiffness * n4pi4 + load.linear_stiffness * length**4)
            / (2.0 * length**3),
            cubic_stiffness=3.0 * length * load.cubic_stiffness / 8.0,
            fractional_coefficient=load.viscous_coefficient * length / 2.0,
            order=load.order,
        )

    def with_order(self, order: float) -> BeamSystem:
        return replace(self, load=replace(self.load, order=order))

    def modal_drive(self, force_amplitude: float, frequency: float) -> HarmonicDrive:
        """Modal drive for a point force F0 (N) at ``drive_position`` at f (Hz)."""
        check_non_negative("F0", force_amplitude)
        check_non_negative("frequency", frequency)
        return HarmonicDrive(force_amplitude * self.drive_factor, 2.0 * math.pi * frequency)
