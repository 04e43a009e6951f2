"""Melnikov criterion of the fractional softening Duffing oscillator (docs/model.md section 5).

The analytic reference for the chaos threshold: the Melnikov function M(tau)
along the heteroclinic orbit of the unperturbed oscillator, and the force
amplitude above which M has simple zeros (transverse heteroclinic points,
Smale-horseshoe chaos), per unit mass (F_c), as modal force (F1 = m F_c) and
as point force at the drive (F0 = F1 / drive_factor).

Every function takes the per-unit-mass parameters of ``ModalOscillator``
(natural_frequency omega_0, gamma, mu, beta, order q) and the drive angular
frequency omega, as floats or numpy arrays that broadcast against each other.
The modal projection itself stays in ``BeamSystem.modal()``.

Derivation (checked by quadrature in tests/test_melnikov.py). With
phi = omega_0/sqrt 2 and a = omega_0/sqrt(gamma) the orbit is
u0 = a tanh(phi t), u0' = a phi sech^2(phi t), a phi = omega_0^2/sqrt(2 gamma)
(the **correction** of docs/model.md section 5), and

    M(tau) = int u0'(t) [F sin(omega (t + tau)) - 2 mu u0' - beta D^q u0] dt
           = G F sin(omega tau) + D_mu + D_beta

    G      = sqrt2 pi omega csch(pi omega / (sqrt2 omega_0)) / sqrt(gamma)
    D_mu   = -4 sqrt2 mu omega_0^3 / (3 gamma)
    D_beta = 2 beta a^2 phi^3 I3 / Gamma(2 - q)
           = 2^(1-q/2) beta omega_0^(q+2) J(q) / (gamma Gamma(2 - q))
    I3     = phi^(q-3) J(q),  J(q) = q (q^2 - 1) sec(q pi/2) zeta_R(q+1) / pi^q  (< 0)

so F_c = -(D_mu + D_beta) / G, which is the printed inequality of docs/model.md
section 5 solved for F. (J(q) also equals -2 Gamma(2-q) Gamma(q+2) sin(q pi/2)
zeta_R(q+1) / pi^(q+1) by Parseval; the two forms agree identically.)
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from enum import Enum
from typing import Sequence

import numpy as np

from granbeam.fmu_model.errors import ParameterError
from granbeam.fmu_model.parameters import ORDER_MAX, ORDER_MIN, BeamSystem, ModalOscillator
from granbeam.fmu_model.presets import Preset

SQRT2 = math.sqrt(2.0)
FREQUENCY_BAND = (200.0, 600.0)  # Hz: the default map axis, around the 350 Hz experiment


# ----------------------------------------------------------------------------- validation


def _first_bad(values: np.ndarray, good: np.ndarray) -> float:
    """The first value of ``values`` where ``good`` is False (as a float)."""
    return float(values.reshape(-1)[np.flatnonzero(~good.reshape(-1))[0]])


def _require(name: str, values: np.ndarray, good: np.ndarray, allowed: str, hint: str = "") -> None:
    good = good & np.isfinite(values)
    if not np.all(good):
        raise ParameterError(name, _first_bad(values, good), allowed, hint)


def check_applicable(natural_frequency, gamma, mu, beta, order, angular_frequency) -> tuple[np.ndarray, ...]:
    """Broadcast the parameters to float arrays and check the criterion applies.

    Needs omega_0 > 0, a softening cubic gamma > 0 (k_N < 0: saddles and a
    heteroclinic orbit exist), mu >= 0, beta >= 0, 1 < q < 2 and omega > 0.
    Raises ``ParameterError`` naming the first parameter (and value) that fails.
    """
    inputs = [np.asarray(x, dtype=float) for x in (natural_frequency, gamma, mu, beta, order, angular_frequency)]
    try:
        arrays = np.broadcast_arrays(*inputs)
    except ValueError:
        raise ParameterError("parameter shapes", tuple(x.shape for x in inputs),
                             "arrays that broadcast together (numpy rules)") from None
    w0, g, m, b, q, w = arrays
    _require("natural_frequency", w0, w0 > 0.0, "> 0 (rad/s)")
    _require("gamma", g, g > 0.0, "> 0, a softening cubic (k_N < 0, gamma_1 < 0)",
             "the Melnikov criterion needs the saddles and heteroclinic orbit of a softening "
             "cubic; a hardening or linear cubic has none")
    _require("mu", m, m >= 0.0, ">= 0 (1/s)")
    _require("beta", b, b >= 0.0, ">= 0")
    _require("order", q, (q > ORDER_MIN) & (q < ORDER_MAX), f"{ORDER_MIN} < q < {ORDER_MAX}",
             "the closed form of the fractional term holds only for 1 < q < 2")
    _require("angular_frequency", w, w > 0.0, "> 0 (rad/s)")
    return w0, g, m, b, q, w


def _scalar_or_array(x: np.ndarray):
    """A Python float for a scalar (arithmetic ten times faster than on a 0-d array), else ``x``."""
    return float(x) if np.ndim(x) == 0 else x


def _float_or_array(x) -> float | np.ndarray:
    """An input as a Python float or a float array."""
    return _scalar_or_array(np.asarray(x, dtype=float))


# ----------------------------------------------------------------------------- special functions

ZETA_TERMS = 10  # N: the terms summed directly before the Euler-Maclaurin tail
_HEAD = tuple(float(k) for k in range(ZETA_TERMS - 1, 0, -1))  # n = N-1 .. 1: smallest terms first
# B_2k / (2k)! (Bernoulli numbers B_2 .. B_16) and the two factors the rising product gains a term
_TAIL = tuple((b / math.factorial(2 * k), 2.0 * k - 1.0, 2.0 * k) for k, b in enumerate(
    (1 / 6, -1 / 30, 1 / 42, -1 / 30, 5 / 66, -691 / 2730, 7 / 6, -3617 / 510), start=1))


def riemann_zeta(s):
    """zeta_R(s) for real s >= 2 (used at s = q + 1 in (2, 3)); floats or arrays.

    Euler-Maclaurin with N = 10: sum_{n<N} n^-s + N^(1-s)/(s-1) + N^-s/2
    + sum_{k=1}^{8} B_2k/(2k)! s(s+1)...(s+2k-2) N^(1-s-2k). For real s the
    remainder is below the first omitted term (k = 9), under 1e-17 on [2, 3], so
    rounding (a few ulp) sets the error.
    """
    s = _float_or_array(s)
    n = float(ZETA_TERMS)
    total = sum([k**-s for k in _HEAD]) + n ** (1.0 - s) / (s - 1.0) + 0.5 * n**-s
    rising, power = s, n ** (-1.0 - s)  # s(s+1)...(s+2k-2) and N^(1-s-2k) at k = 1
    for coefficient, first, second in _TAIL:
        total = total + coefficient * rising * power
        rising = rising * (s + first) * (s + second)
        power = power / (n * n)
    return _scalar_or_array(total)


def _gamma(x: float) -> float:
    return math.gamma(x) if x > 0.0 else math.nan


_gamma_elementwise = np.frompyfunc(_gamma, 1, 1)


def gamma_function(x):
    """Gamma(x) for x > 0 (math.gamma, elementwise over arrays); nan for x <= 0."""
    x = _float_or_array(x)
    return _gamma(x) if isinstance(x, float) else np.asarray(_gamma_elementwise(x), dtype=float)


# ----------------------------------------------------------------------------- the pieces


def heteroclinic_orbit(t, natural_frequency: float, gamma: float) -> tuple[np.ndarray, np.ndarray]:
    """(u0, u0') of the upper heteroclinic orbit (docs/model.md section 5), from -a to +a.

    u0 = (omega_0/sqrt gamma) tanh(omega_0 t/sqrt2), u0' = omega_0^2/sqrt(2 gamma) sech^2(.).
    """
    t = np.asarray(t, dtype=float)
    phi = natural_frequency / SQRT2
    amplitude = natural_frequency / math.sqrt(gamma)
    sech = 1.0 / np.cosh(phi * t)
    return amplitude * np.tanh(phi * t), amplitude * phi * sech**2


def order_integral(order):
    """J(q) = q (q^2-1) sec(q pi/2) zeta_R(q+1) / pi^q, the dimensionless I3 (negative on (1, 2))."""
    q = _float_or_array(order)
    value = q * (q * q - 1.0) / np.cos(0.5 * math.pi * q) * riemann_zeta(q + 1.0) / math.pi**q
    return _scalar_or_array(value)


def order_factor(order):
    """2^(1-q/2) J(q) / Gamma(2-q): D_beta = beta omega_0^(q+2) order_factor / gamma (negative on (1, 2)).

    For 1 < q < 2 (``check_applicable`` checks; nan for q >= 2). ``melnikov_terms`` evaluates it
    on the orders' own array, not broadcast over a map's frequencies.
    """
    q = _float_or_array(order)
    value = 2.0 ** (1.0 - q / 2.0) * order_integral(q) / gamma_function(2.0 - q)
    return _scalar_or_array(value)


def fractional_integral(order, natural_frequency):
    """I3 = 2^((3-q)/2) q (q^2-1) sec(q pi/2) zeta_R(q+1) / (pi^q omega_0^(3-q)) (docs/model.md section 5).

    Units s^(3-q) when omega_0 is in rad/s.
    """
    q = np.asarray(order, dtype=float)
    w0 = np.asarray(natural_frequency, dtype=float)
    return _scalar_or_array(2.0 ** ((3.0 - q) / 2.0) * order_integral(q) / w0 ** (3.0 - q))


@dataclass(frozen=True)
class MelnikovTerms:
    """M(tau) = forcing_gain F sin(omega tau) + damping_term + fractional_term (docs/model.md section 5).

    ``forcing_gain`` G (M per unit force per unit mass; s, so that G F is in m^2/s),
    ``damping_term`` D_mu and ``fractional_term`` D_beta (m^2/s, both <= 0),
    ``angular_frequency`` omega (rad/s); floats or arrays of one broadcast shape.
    Units are SI for physical presets and the study's units for the validation preset.
    """

    forcing_gain: np.ndarray | float
    damping_term: np.ndarray | float
    fractional_term: np.ndarray | float
    angular_frequency: np.ndarray | float

    @property
    def dissipation(self):
        """-(D_mu + D_beta) >= 0 (m^2/s): what the forcing part must beat."""
        return _scalar_or_array(-(np.asarray(self.damping_term) + np.asarray(self.fractional_term)))

    @property
    def threshold(self):
        """F_c = dissipation / G (m/s^2, force per unit mass) above which M(tau) has simple zeros."""
        with np.errstate(divide="ignore"):
            return _scalar_or_array(np.asarray(self.dissipation) / np.asarray(self.forcing_gain))

    def evaluate(self, tau, force):
        """M(tau) (m^2/s) at time shift ``tau`` (s) for force amplitude ``force`` per unit mass."""
        forces = np.asarray(force, dtype=float)
        _require("force", forces, forces >= 0.0, ">= 0 (per unit mass)")
        tau = np.asarray(tau, dtype=float)
        value = (np.asarray(self.forcing_gain) * forces * np.sin(np.asarray(self.angular_frequency) * tau)
                 + np.asarray(self.damping_term) + np.asarray(self.fractional_term))
        return _scalar_or_array(value)


def melnikov_terms(natural_frequency, gamma, mu, beta, order, angular_frequency) -> MelnikovTerms:
    """The parts of M(tau) for floats or broadcasting arrays of parameters (docs/model.md section 5).

    omega_0 (rad/s), gamma (1/(m^2 s^2)), mu (1/s), beta (s^(q-2)), q, omega (rad/s).
    """
    w0, g, m, b, q, w = check_applicable(natural_frequency, gamma, mu, beta, order, angular_frequency)
    x = math.pi * w / (SQRT2 * w0)
    with np.errstate(over="ignore"):
        gain = SQRT2 * math.pi * w / (np.sinh(x) * np.sqrt(g))
    damping = -4.0 * SQRT2 * m * w0**3 / (3.0 * g)
    fractional = b * w0 ** (q + 2.0) * order_factor(order) / g
    return MelnikovTerms(*(_scalar_or_array(np.asarray(v)) for v in (gain, damping, fractional, w)))


def melnikov_function(tau, force, natural_frequency, gamma, mu, beta, order, angular_frequency):
    """M(tau) (m^2/s) for force amplitude F per unit mass (docs/model.md section 5); all broadcast."""
    return melnikov_terms(natural_frequency, gamma, mu, beta, order, angular_frequency).evaluate(tau, force)


def threshold_force(natural_frequency, gamma, mu, beta, order, angular_frequency):
    """F_c, the Melnikov threshold force per unit mass (m/s^2); vectorised over the parameters."""
    return melnikov_terms(natural_frequency, gamma, mu, beta, order, angular_frequency).threshold


def oscillator_parameters(oscillators: ModalOscillator | Sequence[ModalOscillator]) -> dict[str, np.ndarray]:
    """natural_frequency, gamma, mu, beta, order (and modal_mass) of one or several oscillators, as arrays."""
    items = [oscillators] if isinstance(oscillators, ModalOscillator) else list(oscillators)
    names = ("natural_frequency", "gamma", "mu", "beta", "order", "modal_mass")
    return {name: np.array([getattr(o, name) for o in items], dtype=float) for name in names}


# ----------------------------------------------------------------------------- one oscillator


@dataclass(frozen=True)
class ChaosThreshold:
    """The Melnikov chaos threshold of one oscillator at one drive frequency (docs/model.md section 5).

    ``force_per_unit_mass`` F_c (m/s^2), ``modal_force`` F1 = m F_c (N), ``drive_force``
    F0 = F1 / drive_factor (N; None without a beam system). Units are the preset's:
    for the per-unit-mass validation preset F_c = F1 and there is no F0.
    """

    order: float
    angular_frequency: float
    natural_frequency: float
    gamma: float
    mu: float
    beta: float
    modal_mass: float
    terms: MelnikovTerms
    drive_factor: float | None = None

    def __post_init__(self) -> None:
        if self.drive_factor is not None and not abs(self.drive_factor) > 1e-12:
            raise ParameterError("drive_factor", self.drive_factor, "|sin(n pi xi / L)| > 0",
                                 "the drive sits on a node of the mode: no finite F0 excites it")

    @property
    def force_per_unit_mass(self) -> float:
        return float(self.terms.threshold)

    @property
    def modal_force(self) -> float:
        return self.modal_mass * self.force_per_unit_mass

    @property
    def drive_force(self) -> float | None:
        if self.drive_factor is None:
            return None
        return self.modal_force / abs(self.drive_factor)

    @property
    def frequency(self) -> float:
        """f = omega / (2 pi) (Hz for physical presets, cycles per time unit otherwise)."""
        return self.angular_frequency / (2.0 * math.pi)

    @property
    def fractional_integral(self) -> float:
        """I3 of docs/model.md section 5 for this oscillator."""
        return float(fractional_integral(self.order, self.natural_frequency))

    def as_dict(self) -> dict:
        """Plain floats for JSON and CSV (keys name the quantity, units in docs/melnikov.md)."""
        result = {
            "q": self.order,
            "omega": self.angular_frequency,
            "frequency": self.frequency,
            "natural_frequency": self.natural_frequency,
            "gamma": self.gamma,
            "mu": self.mu,
            "beta": self.beta,
            "modal_mass": self.modal_mass,
            "I3": self.fractional_integral,
            "forcing_gain": float(self.terms.forcing_gain),
            "damping_term": float(self.terms.damping_term),
            "fractional_term": float(self.terms.fractional_term),
            "threshold_Fc": self.force_per_unit_mass,
            "threshold_F1": self.modal_force,
        }
        if self.drive_factor is not None:
            result["drive_factor"] = self.drive_factor
            result["threshold_F0"] = self.drive_force
        return result


def chaos_threshold(oscillator: ModalOscillator, angular_frequency: float,
                    drive_factor: float | None = None) -> ChaosThreshold:
    """The Melnikov threshold of ``oscillator`` driven at omega (rad/s); F0 if ``drive_factor`` is given."""
    terms = melnikov_terms(oscillator.natural_frequency, oscillator.gamma, oscillator.mu,
                           oscillator.beta, oscillator.order, angular_frequency)
    return ChaosThreshold(
        order=oscillator.order, angular_frequency=float(angular_frequency),
        natural_frequency=oscillator.natural_frequency, gamma=oscillator.gamma, mu=oscillator.mu,
        beta=oscillator.beta, modal_mass=oscillator.modal_mass, terms=terms, drive_factor=drive_factor,
    )


def preset_threshold(preset: Preset, angular_frequency: float | None = None) -> ChaosThreshold:
    """The threshold of a preset at its drive frequency or at omega (rad/s); F0 for physical presets."""
    omega = preset.drive.angular_frequency if angular_frequency is None else angular_frequency
    factor = preset.beam_system.drive_factor if preset.beam_system is not None else None
    return chaos_threshold(preset.oscillator, omega, factor)


def order_table(preset: Preset, orders: Sequence[float],
                angular_frequency: float | None = None) -> tuple[ChaosThreshold, ...]:
    """Thresholds of ``preset`` over several orders q at one drive frequency (the theory of figure 6)."""
    return tuple(preset_threshold(preset.with_order(float(q)), angular_frequency) for q in orders)


# ----------------------------------------------------------------------------- threshold maps


class MapPlane(Enum):
    """A parameter of ``GranularLoad`` against the drive frequency (the planes of the study's figure 9)."""

    Q_F = "q-f"
    BETA0_F = "beta0-f"
    KL_F = "kL-f"
    KN_F = "kN-f"

    @property
    def load_field(self) -> str:
        """The ``GranularLoad`` field varied along the map's parameter axis."""
        return {"q-f": "order", "beta0-f": "viscous_coefficient", "kL-f": "linear_stiffness",
                "kN-f": "cubic_stiffness"}[self.value]

    @property
    def symbol(self) -> str:
        return {"q-f": "q", "beta0-f": "beta_0", "kL-f": "k_L", "kN-f": "k_N"}[self.value]

    @property
    def unit(self) -> str:
        """SI unit of the parameter (the ADL acts per unit beam length, docs/model.md section 1)."""
        return {"q-f": "1", "beta0-f": "N s^q/m^2", "kL-f": "N/m^2", "kN-f": "N/m^4"}[self.value]

    def default_values(self, load_value: float, count: int = 81) -> np.ndarray:
        """A parameter axis around the preset's value ``load_value`` (k_N kept < 0, q inside (1, 2))."""
        if self is MapPlane.Q_F:
            return np.linspace(1.05, 1.95, count)
        if self is MapPlane.KN_F:
            return np.linspace(2.0 * load_value, 0.1 * load_value, count)
        return np.linspace(0.0, 2.0 * load_value, count)


@dataclass(frozen=True)
class ThresholdMap:
    """Melnikov thresholds over (parameter, frequency): arrays of shape (parameters, frequencies).

    ``parameter_values`` in ``plane.unit``, ``frequencies`` (Hz), ``drive_force`` F0 (N),
    ``modal_force`` F1 (N), ``natural_frequency`` omega_0 (rad/s) per parameter value.
    """

    plane: MapPlane
    parameter_values: np.ndarray
    frequencies: np.ndarray
    drive_force: np.ndarray
    modal_force: np.ndarray
    natural_frequency: np.ndarray
    base_value: float
    base_frequency: float | None = None

    def __post_init__(self) -> None:
        shape = (self.parameter_values.size, self.frequencies.size)
        for name in ("drive_force", "modal_force"):
            if getattr(self, name).shape != shape:
                raise ParameterError(name, getattr(self, name).shape, f"shape {shape}")


def threshold_map(system: BeamSystem, plane: MapPlane, parameter_values=None, frequencies=None,
                  base_frequency: float | None = None) -> ThresholdMap:
    """F0 over ``plane`` around ``system``: each parameter value replaces one ``GranularLoad``
    field (``dataclasses.replace``), the beam is projected again by ``BeamSystem.modal()``,
    and the thresholds over all frequencies (Hz) come from one vectorised evaluation."""
    field = plane.load_field
    base_value = float(getattr(system.load, field))
    values = plane.default_values(base_value) if parameter_values is None else parameter_values
    values = np.asarray(values, dtype=float).reshape(-1)
    freqs = np.linspace(*FREQUENCY_BAND, 81) if frequencies is None else frequencies
    freqs = np.asarray(freqs, dtype=float).reshape(-1)
    if values.size == 0 or freqs.size == 0:
        raise ParameterError("parameter_values/frequencies", (values.size, freqs.size), "non-empty axes")
    _require("frequencies", freqs, freqs > 0.0, "> 0 (Hz)")
    systems = [replace(system, load=replace(system.load, **{field: float(v)})) for v in values]
    params = oscillator_parameters([s.modal() for s in systems])
    factor = np.array([abs(s.drive_factor) for s in systems])[:, None]
    column = {name: array[:, None] for name, array in params.items()}
    try:
        fc = threshold_force(column["natural_frequency"], column["gamma"], column["mu"], column["beta"],
                             column["order"], 2.0 * math.pi * freqs[None, :])
    except ParameterError as error:
        raise ParameterError(f"{plane.symbol} (map axis)", error.value, error.allowed,
                             "choose an axis where the criterion applies") from None
    f1 = column["modal_mass"] * np.asarray(fc)
    return ThresholdMap(plane=plane, parameter_values=values, frequencies=freqs, drive_force=f1 / factor,
                        modal_force=f1, natural_frequency=params["natural_frequency"],
                        base_value=base_value, base_frequency=base_frequency)


def preset_maps(preset: Preset, planes: Sequence[MapPlane] = tuple(MapPlane), frequencies=None,
                count: int = 81) -> list[ThresholdMap]:
    """One ``threshold_map`` per plane around a physical preset's beam, each parameter axis
    ``MapPlane.default_values`` (``count`` values) about the preset's load, the preset's drive
    frequency marked (the study's figure 9; ``granbeam melnikov-map``)."""
    if preset.beam_system is None:
        raise ParameterError("preset", preset.name, "a physical preset (with a beam)")
    system = preset.beam_system
    return [threshold_map(system, plane, plane.default_values(float(getattr(system.load, plane.load_field)), count),
                          frequencies, base_frequency=preset.drive.frequency) for plane in planes]
