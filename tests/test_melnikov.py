"""The Melnikov criterion (docs/model.md section 5) against quadrature and limits computed here.

References are independent of granbeam.analysis.melnikov: scipy.integrate.quad of the
Melnikov integral along the heteroclinic orbit, with the Caputo derivative of
the orbit (alpha = -infinity) evaluated by QAWS quadrature of its definition and
u0'' taken from the unperturbed equation of motion; the ordinary-damping
integral for the q -> 1 limit; and the printed inequality of docs/model.md.
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import replace

import numpy as np
import pytest
from scipy import integrate, special

from granbeam.analysis.melnikov import (
    MapPlane,
    chaos_threshold,
    fractional_integral,
    heteroclinic_orbit,
    melnikov_function,
    melnikov_terms,
    order_table,
    gamma_function,
    preset_threshold,
    riemann_zeta,
    threshold_force,
    threshold_map,
)
from granbeam.fmu_model import ModalOscillator, ParameterError, get_preset
from granbeam.analysis.cli import main

pytestmark = pytest.mark.filterwarnings(
    # QAWS at epsrel 1e-13 is at the edge of double precision and says so; the values are
    # checked against closed forms, which is the real test of their accuracy.
    "ignore::scipy.integrate.IntegrationWarning")

# Both tails of the orbit decay like exp(-2 phi |t|); at |t| = 40/phi they are
# below 1e-34 of the peak, so cutting the integrals there costs nothing at 1e-12.
TAIL = 40.0


def caputo_of_orbit(t: float, order: float, w0: float, gamma: float) -> float:
    """D^q u0(t), alpha = -inf: 1/Gamma(2-q) int_{-inf}^t (t-s)^(1-q) u0''(s) ds by QAWS,
    with u0'' = -w0^2 u0 + gamma u0^3 (the unperturbed equation, docs/model.md section 5)."""
    phi = w0 / math.sqrt(2.0)
    amplitude = w0 / math.sqrt(gamma)

    def acceleration(s: float) -> float:
        u = amplitude * math.tanh(phi * s)
        return -w0 * w0 * u + gamma * u**3

    value, _ = integrate.quad(acceleration, t - TAIL / phi, t, weight="alg", wvar=(0.0, 1.0 - order),
                              epsabs=0.0, epsrel=1e-13, limit=400)
    return value / special.gamma(2.0 - order)


def quad_over_orbit(function, w0: float) -> float:
    """int_R function(t) dt for an integrand concentrated on the orbit (split at t = 0)."""
    phi = w0 / math.sqrt(2.0)
    total = 0.0
    for low, high in ((-TAIL / phi, 0.0), (0.0, TAIL / phi)):
        value, _ = integrate.quad(function, low, high, epsabs=0.0, epsrel=1e-12, limit=400)
        total += value
    return total


def i3_by_quadrature(order: float, w0: float) -> float:
    """I3 = int sech^2(phi t) int_{-inf}^t (t-s)^(1-q) tanh(phi s) sech^2(phi s) ds dt, directly."""
    phi = w0 / math.sqrt(2.0)

    def inner(t: float) -> float:
        value, _ = integrate.quad(lambda s: math.tanh(phi * s) / math.cosh(phi * s) ** 2,
                                  t - TAIL / phi, t, weight="alg", wvar=(0.0, 1.0 - order),
                                  epsabs=0.0, epsrel=1e-13, limit=400)
        return value

    return quad_over_orbit(lambda t: inner(t) / math.cosh(phi * t) ** 2, w0)


APERY = 1.2020569031595942853997381615114  # zeta(3), a published constant (OEIS A002117)


def test_riemann_zeta_matches_scipy_and_closed_forms():
    """zeta_R(q + 1) over the whole range q in (1, 2) of the criterion.

    The Euler-Maclaurin remainder is below 1e-17 there (docs of ``riemann_zeta``), so what is left
    is rounding: about 3 ulp seen against 30-digit values; scipy's zeta (Cephes) is within about
    2 ulp of them. 8 ulp of the value (at most 1.8e-15 on values in [1.2, 1.65]) bounds both
    with room for the argument's own rounding.
    """
    s = np.linspace(2.0, 3.0, 20001)
    reference = special.zeta(s)
    assert np.all(np.abs(riemann_zeta(s) - reference) <= 8.0 * np.spacing(reference))
    for value, exact in ((2.0, math.pi**2 / 6.0), (3.0, APERY), (4.0, math.pi**4 / 90.0)):
        assert abs(riemann_zeta(value) - exact) <= 4.0 * np.spacing(exact)
    assert isinstance(riemann_zeta(2.5), float) and riemann_zeta(np.array([2.5])).shape == (1,)


def test_gamma_function_matches_scipy_over_the_orders():
    """Gamma(2 - q) elementwise is math.gamma, which CPython states accurate to <= 10 ulp (5 ulp from
    scipy's here); Gamma(1/2)^2 = pi."""
    x = 2.0 - np.linspace(1.0005, 1.9995, 2001)
    assert np.all(np.abs(gamma_function(x) - special.gamma(x)) <= 16.0 * np.spacing(special.gamma(x)))
    assert gamma_function(0.5) ** 2 == pytest.approx(math.pi, rel=4e-16)


@pytest.mark.parametrize("order", [1.1, 1.5, 1.9])
@pytest.mark.parametrize("w0", [0.5, 3.0, 2044.6])
def test_i3_closed_form_matches_double_integral(order, w0):
    # nested adaptive quadrature at epsrel 1e-12..1e-13 agrees with the closed form
    # to ~1e-15 in practice; 1e-9 leaves room for the cut tails and roundoff.
    with np.errstate(all="ignore"):
        reference = i3_by_quadrature(order, w0)
    assert fractional_integral(order, w0) == pytest.approx(reference, rel=1e-9)


def test_heteroclinic_orbit_is_the_saddle_connection():
    w0, gamma = 1.7, 2.3
    t = np.linspace(-6.0, 6.0, 2001)
    u, v = heteroclinic_orbit(t, w0, gamma)
    # the docs/model.md note: peak velocity omega_0^2 / sqrt(2 gamma), not omega_0^2 / (sqrt2 gamma)
    assert v.max() == pytest.approx(w0**2 / math.sqrt(2.0 * gamma), rel=1e-12)
    # energy of the saddles omega_0^4 / (4 gamma) all along the orbit
    energy = 0.5 * v**2 + 0.5 * w0**2 * u**2 - 0.25 * gamma * u**4
    np.testing.assert_allclose(energy, w0**4 / (4.0 * gamma), rtol=1e-12)
    # v = du/dt: centred differences, error h^2 |u'''| / 6 ~ 1e-5 at h = 6e-3
    np.testing.assert_allclose(np.gradient(u, t)[1:-1], v[1:-1], atol=1e-4)
    # it runs from the saddle -a to +a, a = omega_0 / sqrt(gamma)
    ends, _ = heteroclinic_orbit(np.array([-30.0, 30.0]), w0, gamma)
    np.testing.assert_allclose(ends, [-w0 / math.sqrt(gamma), w0 / math.sqrt(gamma)], rtol=1e-14)


PARAMETER_SETS = [
    # (omega_0, gamma, mu, beta, q, omega, F): the validation study, and the rig at 350 Hz
    (1.0, 1.0, 0.2, 0.1, 1.1, 0.8, 0.4),
    (1.0, 1.0, 0.2, 0.1, 1.5, 0.8, 0.4),
    (1.0, 1.0, 0.2, 0.1, 1.9, 0.8, 0.4),
    (2044.6084595791956, 1.6543965588551578e15, 32.017, 65.8726, 1.493, 2199.1149, 150.0),
]


@pytest.mark.parametrize("w0, gamma, mu, beta, order, omega, force", PARAMETER_SETS)
def test_melnikov_function_matches_quadrature(w0, gamma, mu, beta, order, omega, force):
    phi = w0 / math.sqrt(2.0)
    amplitude = w0 / math.sqrt(gamma)

    def velocity(t: float) -> float:
        return amplitude * phi / math.cosh(phi * t) ** 2

    with np.errstate(all="ignore"):
        fractional = quad_over_orbit(lambda t: velocity(t) * caputo_of_orbit(t, order, w0, gamma), w0)
        damping = quad_over_orbit(lambda t: velocity(t) ** 2, w0)
        taus = np.array([0.0, 0.3, 1.1]) / phi
        numeric = [quad_over_orbit(lambda t, tau=tau: velocity(t) * (
            force * math.sin(omega * (t + tau)) - 2.0 * mu * velocity(t)), w0) - beta * fractional
            for tau in taus]
        gain = quad_over_orbit(lambda t: velocity(t) * math.cos(omega * t), w0)
    closed = melnikov_function(taus, force, w0, gamma, mu, beta, order, omega)
    scale = abs(gain * force) + 2.0 * mu * damping + beta * abs(fractional)
    # quadratures at epsrel 1e-12; 1e-9 of the size of the terms covers roundoff in the sums
    np.testing.assert_allclose(closed, numeric, rtol=0.0, atol=1e-9 * scale)

    # threshold from the quadrature: M has simple zeros once gain F > dissipation
    numeric_threshold = (2.0 * mu * damping + beta * fractional) / gain
    assert threshold_force(w0, gamma, mu, beta, order, omega) == pytest.approx(numeric_threshold, rel=1e-9)

    # the inequality exactly as printed in docs/model.md section 5, solved for F
    rhs = (4.0 * mu * w0**3 + 3.0 * beta * math.pi ** (-order) * w0 ** (order + 2.0)
           * 2.0 ** ((1.0 - order) / 2.0) * order * (1.0 - order**2) / math.cos(order * math.pi / 2.0)
           * special.zeta(order + 1.0) / special.gamma(2.0 - order)) / (3.0 * math.sqrt(gamma))
    printed = rhs * math.sinh(math.pi * omega / (math.sqrt(2.0) * w0)) / (math.pi * omega)
    assert printed == pytest.approx(numeric_threshold, rel=1e-9)


def test_q_to_one_limit_is_ordinary_damping():
    # as q -> 1, beta D^q u -> beta u': beta plays the part of 2 mu. The reference
    # is the ordinary damping integral int u0'^2 dt by quadrature.
    w0, gamma, beta, omega = 1.3, 0.7, 0.25, 0.9
    damping_integral = quad_over_orbit(
        lambda t: heteroclinic_orbit(t, w0, gamma)[1] ** 2, w0)
    errors = []
    for eps in (1e-3, 1e-4, 1e-5):
        terms = melnikov_terms(w0, gamma, 0.0, beta, 1.0 + eps, omega)
        errors.append(abs(terms.fractional_term + beta * damping_integral) / (beta * damping_integral))
    # the limit is approached linearly in q - 1 (first-order Taylor term)
    assert errors[-1] < 1e-4
    assert errors[0] / errors[1] == pytest.approx(10.0, rel=0.05)
    assert errors[1] / errors[2] == pytest.approx(10.0, rel=0.05)
    # and the threshold with (mu, beta) near q = 1 is that of damping mu + beta/2 alone
    near = threshold_force(w0, gamma, 0.1, beta, 1.0 + 1e-6, omega)
    damped = threshold_force(w0, gamma, 0.1 + beta / 2.0, 0.0, 1.5, omega)
    assert near == pytest.approx(damped, rel=1e-5)


def test_fractional_part_is_negative_on_the_open_interval():
    orders = np.linspace(1.0005, 1.9995, 400)
    terms = melnikov_terms(1.0, 1.0, 0.2, 0.1, orders, 0.8)
    assert np.all(terms.fractional_term < 0.0)
    assert np.all(fractional_integral(orders, 2.0) < 0.0)
    assert np.all(np.asarray(terms.dissipation) > 0.0)
    # the direct quadrature has the same sign (independent of the closed form)
    for q in (1.05, 1.95):
        assert i3_by_quadrature(q, 1.0) < 0.0


def test_threshold_rises_with_frequency_over_the_experiment_band():
    preset = get_preset("experiment-h45")
    frequencies = np.linspace(200.0, 600.0, 401)
    forces = [preset_threshold(preset, 2.0 * math.pi * f).drive_force for f in frequencies]
    assert np.all(np.diff(forces) > 0.0)


def test_threshold_scales_as_inverse_sqrt_gamma():
    system = get_preset("experiment-h45").beam_system
    base = chaos_threshold(system.modal(), 2.0 * math.pi * 350.0).force_per_unit_mass
    for factor in (0.25, 4.0, 9.0):
        stiffer = replace(system, load=replace(system.load, cubic_stiffness=factor * system.load.cubic_stiffness))
        oscillator = stiffer.modal()
        assert oscillator.natural_frequency == system.modal().natural_frequency  # k_N leaves k alone
        value = chaos_threshold(oscillator, 2.0 * math.pi * 350.0).force_per_unit_mass
        assert value == pytest.approx(base / math.sqrt(factor), rel=1e-12)


def test_vectorised_equals_scalar_and_units():
    preset = get_preset("experiment-h45")
    rows = order_table(preset, [1.2, 1.5, 1.8], 2.0 * math.pi * 350.0)
    osc = [preset.with_order(q).oscillator for q in (1.2, 1.5, 1.8)]
    vector = threshold_force(np.array([o.natural_frequency for o in osc]), np.array([o.gamma for o in osc]),
                             np.array([o.mu for o in osc]), np.array([o.beta for o in osc]),
                             np.array([1.2, 1.5, 1.8]), 2.0 * math.pi * 350.0)
    np.testing.assert_allclose(vector, [r.force_per_unit_mass for r in rows], rtol=1e-14)
    for row, o in zip(rows, osc):
        assert row.modal_force == pytest.approx(o.modal_mass * row.force_per_unit_mass, rel=1e-14)
        assert row.drive_force == pytest.approx(row.modal_force / preset.beam_system.drive_factor, rel=1e-14)


def test_off_centre_drive_divides_by_the_mode_shape():
    preset = get_preset("experiment-h45")
    system = replace(preset.beam_system, drive_position=0.055)  # sin(pi/4)
    result = chaos_threshold(system.modal(), 2.0 * math.pi * 350.0, system.drive_factor)
    assert result.drive_force == pytest.approx(result.modal_force * math.sqrt(2.0), rel=1e-12)


def test_validation_thresholds_lie_below_the_published_chaos_onset():
    # docs/model.md section 6: at q = 1.1 the numerical study finds chaos at F1 ~ 0.451, and the
    # first-order Melnikov threshold lies below it.
    value = preset_threshold(get_preset("validation", order=1.1), 0.8).modal_force
    assert 0.3 < value < 0.451


def test_not_applicable_raises_parameter_error():
    hardening = ModalOscillator(1.0, 0.4, 1.0, 1.0, 0.1, 1.5)
    with pytest.raises(ParameterError, match="gamma.*softening"):
        chaos_threshold(hardening, 0.8)
    with pytest.raises(ParameterError, match="order = 2.0"):
        threshold_force(1.0, 1.0, 0.2, 0.1, np.array([1.5, 2.0]), 0.8)
    with pytest.raises(ParameterError, match="angular_frequency"):
        threshold_force(1.0, 1.0, 0.2, 0.1, 1.5, -1.0)
    with pytest.raises(ParameterError, match="broadcast"):
        threshold_force(np.ones(2), 1.0, 0.2, 0.1, np.array([1.2, 1.5, 1.8]), 0.8)
    with pytest.raises(ParameterError, match="drive_factor"):
        chaos_threshold(get_preset("validation").oscillator, 0.8, drive_factor=0.0)


def test_threshold_map_matches_scalar_thresholds():
    preset = get_preset("experiment-h45")
    values = np.array([1.2, preset.beam_system.load.order, 1.8])
    result = threshold_map(preset.beam_system, MapPlane.Q_F, values, [250.0, 350.0, 550.0])
    assert result.drive_force.shape == (3, 3)
    assert result.drive_force[1, 1] == pytest.approx(preset_threshold(preset).drive_force, rel=1e-13)
    for i, q in enumerate(values):
        for j, f in enumerate(result.frequencies):
            expected = preset_threshold(preset.with_order(q), 2.0 * math.pi * f).drive_force
            assert result.drive_force[i, j] == pytest.approx(expected, rel=1e-13)
    with pytest.raises(ParameterError, match="k_N"):
        threshold_map(preset.beam_system, MapPlane.KN_F, [-1e15, 1e15], [350.0])


# ----------------------------------------------------------------------------- CLI


def run_cli(argv, capsys):
    code = main(argv)
    return code, capsys.readouterr().out


def test_cli_json_agrees_with_library(capsys):
    code, out = run_cli(["melnikov", "--preset", "experiment-h45", "--frequency", "350", "--json"], capsys)
    assert code == 0
    report = json.loads(out)
    library = preset_threshold(get_preset("experiment-h45"), 2.0 * math.pi * 350.0)
    for key in ("threshold_F0", "threshold_F1", "threshold_Fc", "damping_term", "fractional_term",
                "forcing_gain", "I3"):
        assert report[key] == pytest.approx(library.as_dict()[key], rel=1e-14)
    code, out = run_cli(["melnikov", "--preset", "validation", "--q", "1.3", "--omega", "0.8", "--json"], capsys)
    report = json.loads(out)
    assert "threshold_F0" not in report
    assert report["threshold_F1"] == pytest.approx(
        preset_threshold(get_preset("validation", order=1.3), 0.8).modal_force, rel=1e-14)


@pytest.mark.parametrize("argv, name", [
    (["melnikov", "--preset", "validation", "--q", "2.0"], "--q"),
    (["melnikov", "--preset", "validation", "--q", "1.0"], "--q"),
    (["melnikov", "--preset", "experiment-h45", "--frequency", "-350"], "--frequency"),
    (["melnikov", "--preset", "validation", "--frequency", "1"], "--frequency"),
    (["melnikov", "--preset", "validation", "--omega", "0"], "--omega"),
    (["melnikov", "--preset", "experiment-h45", "--kN", "1.6e15"], "--kN"),
    (["melnikov", "--preset", "validation", "--gamma1", "1.0"], "--gamma1"),
    (["melnikov-map", "--preset", "validation", "--out", "unused"], "--preset"),
    (["melnikov-map", "--f-min", "-1", "--out", "unused"], "--f-min"),
])
def test_cli_bad_input_exits_2_naming_the_parameter(argv, name, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    assert exit_info.value.code == 2
    assert name in capsys.readouterr().err
    assert not (tmp_path / "unused").exists()


def test_cli_q_table_writes_csv_and_json(tmp_path, capsys):
    code, _ = run_cli(["melnikov", "--preset", "validation", "--omega", "0.8", "--q-table", str(tmp_path)], capsys)
    assert code == 0
    with (tmp_path / "melnikov_q_table.csv").open() as handle:
        rows = list(csv.DictReader(handle))
    document = json.loads((tmp_path / "melnikov_q_table.json").read_text())
    expected = order_table(get_preset("validation"), [1.1 + 0.1 * i for i in range(9)], 0.8)
    assert [float(r["q"]) for r in rows] == pytest.approx([e.order for e in expected], abs=1e-12)
    for row, record, value in zip(rows, document["rows"], expected):
        assert float(row["threshold_F1"]) == pytest.approx(value.modal_force, rel=1e-14)
        assert record["threshold_F1"] == pytest.approx(value.modal_force, rel=1e-14)


def test_cli_map_writes_png_and_csv_matching_library(tmp_path, capsys):
    code, _ = run_cli(["melnikov-map", "--preset", "experiment-h45", "--plane", "kN-f", "--n", "5", "--nf", "7",
                       "--out", str(tmp_path)], capsys)
    assert code == 0
    png = tmp_path / "melnikov_map_kN-f.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    import matplotlib.image

    assert matplotlib.image.imread(png).shape[0] > 100
    with (tmp_path / "melnikov_map_kN-f.csv").open() as handle:
        reader = csv.reader(handle)
        header = next(reader)
        rows = [[float(x) for x in row] for row in reader]
    assert header[0] == "k_N (N/m^4)" and header[2] == "threshold_F0 (N)"
    assert len(rows) == 35
    system = get_preset("experiment-h45").beam_system
    for k_n, f, f0, f1, _ in rows:
        rebuilt = replace(system, load=replace(system.load, cubic_stiffness=k_n))
        expected = chaos_threshold(rebuilt.modal(), 2.0 * math.pi * f, rebuilt.drive_factor)
        assert f0 == pytest.approx(expected.drive_force, rel=1e-13)
        assert f1 == pytest.approx(expected.modal_force, rel=1e-13)
