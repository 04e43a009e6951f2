"""Lyapunov exponents from the solver's tangent map (granbeam.fmu_model.tangent, granbeam.analysis.lyapunov).

References: finite differences of the solver's own step map, eigenvalues of a
linear damped oscillator (closed form), the trace of the Jacobian (Liouville), the
determinant of the step map, and an independent integer-order Benettin code on
scipy's solve_ivp for the q -> 1 limit.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from granbeam.analysis.lyapunov import lyapunov_exponents
from granbeam.fmu_model import (HarmonicDrive, MemoryMethod, ModalOscillator, ParameterError, Solver,
                       SolverOptions, get_preset, oscillator_kernels, restoring, tangent)


def _step_map(solver, state, force):
    """z -> z' for one step of the solver's own kernel (oscillator_kernels.run_fast with two force nodes)."""
    c = solver.step_coefficients(solver.h)
    decay, phi_prev, phi_next = c.decay, c.phi_prev, c.phi_next
    w_prev, w_self, history_weight = c.w_prev, c.w_self, c.history_weight
    s = solver.scaled
    out_x, out_v = np.empty(1), np.empty(1)
    none, empty = np.zeros((0, 0)), np.zeros(0)

    def apply(z):
        memory = np.array(z[3:])
        status, steps, x1, v1, p1, *_ = oscillator_kernels.run_fast(
            z[0], z[1], z[2], 0.0, state.v0, memory, force, solver.h, s.damping_ratio, s.cubic,
            s.fractional, w_prev, w_self, history_weight, decay, phi_prev, phi_next, 3.0, 1, out_x,
            out_v, none, empty, 1, empty)
        assert status == 0 and steps == 1
        return np.concatenate([[x1, v1, p1], memory])

    def derivative(z, x1, column):
        out = column.copy()
        tangent.tangent_step(out, z[0], x1, solver.h, s.damping_ratio, s.cubic, s.fractional, w_prev,
                             w_self, history_weight, decay, phi_prev, phi_next)
        return out

    return apply, derivative


@pytest.mark.parametrize("order, amplitude", [(1.1, 0.3), (1.7, 0.33)])
def test_tangent_map_matches_finite_differences_of_the_step_map(order, amplitude):
    preset = get_preset("validation", order)
    period = 2 * math.pi / 0.8
    solver = Solver(preset.oscillator, SolverOptions(step=period / 7840))
    drive = HarmonicDrive(amplitude, 0.8)
    state = solver.run(solver.initial_state(), 30 * period, drive=drive, record_every=7840).state
    force = solver.forces(solver.scaled_forcing(drive), state.phase, 2, solver.h)
    apply, derivative = _step_map(solver, state, force)
    z0 = np.concatenate([[state.x, state.v, state.p], state.memory])
    x1 = apply(z0)[0]
    dimension = z0.size
    worst = 0.0
    for j in range(dimension):
        # central differences: truncation ~ eps_j^2 |Phi'''| <~ 1e-14, rounding ~ 1e-16 |z| / eps_j,
        # plus the Newton stopping error (|update| <= 1e-9 -> residual error ~1e-18) over eps_j
        eps = 1e-6 * max(abs(z0[j]), 1e-1)
        plus, minus = z0.copy(), z0.copy()
        plus[j] += eps
        minus[j] -= eps
        numeric = (apply(plus) - apply(minus)) / (2 * eps)
        unit = np.zeros(dimension)
        unit[j] = 1.0
        exact = derivative(z0, x1, unit)
        worst = max(worst, float(np.max(np.abs(exact - numeric) / (1e-6 + np.abs(numeric)))))
        np.testing.assert_allclose(exact, numeric, rtol=1e-6, atol=1e-8)
    assert worst < 1e-2


def test_restoring_slope_is_the_derivative_of_restoring():
    for kappa in (-1.0, 0.0, 1.0):
        for x in (-1.3, 0.2, 0.9):
            eps = 1e-6
            numeric = (restoring.restoring(x + eps, kappa) - restoring.restoring(x - eps, kappa)) / (2 * eps)
            assert restoring.restoring_slope(x, kappa) == pytest.approx(numeric, rel=1e-9)


def test_tangent_run_follows_the_solver_trajectory():
    """The exponents ride along Solver.run (tangents=...): the end state must be the plain
    run's (chaotic level, 10 periods; the chunks of the two runs differ, so the forces differ
    by rounding, 1e-15, grown by at most exp(0.06 * 80) ~ 1e2)."""
    preset = get_preset("validation", 1.1)
    period = 2 * math.pi / 0.8
    solver = Solver(preset.oscillator, SolverOptions(step=period / 7840))
    drive = HarmonicDrive(0.34, 0.8)
    state = solver.run(solver.initial_state(), 10 * period, drive=drive, record_every=7840).state
    by_solver = solver.run(state, 10 * period, drive=drive, record_every=7840).state
    by_tangent = lyapunov_exponents(solver, state, 10 * period, drive=drive, count=2).state
    assert by_tangent.x == pytest.approx(by_solver.x, abs=1e-11)
    assert by_tangent.v == pytest.approx(by_solver.v, abs=1e-11)
    assert by_tangent.p == pytest.approx(by_solver.p, abs=1e-11)
    np.testing.assert_allclose(by_tangent.memory, by_solver.memory, rtol=1e-9, atol=1e-12)
    assert by_tangent.phase == pytest.approx(by_solver.phase, abs=1e-9)


@pytest.mark.parametrize("damping", [0.4, 4.0])
def test_linear_damped_oscillator_exponents_are_real_parts_of_eigenvalues(damping):
    """x'' + c x' + x = 0 (b = 0, no cubic): the exponents are Re of
    lambda = -c/2 +- sqrt(c^2/4 - 1). Over T = 2000 the error is the O(1)/T transient of
    the tangent vectors' orientation (<~ 5e-4) plus the trapezoidal O(h^2 lambda^3 / 12)
    (4e-4 for lambda = -3.73, h = 0.01)."""
    oscillator = ModalOscillator(1.0, damping, 1.0, 0.0, 0.0, 1.5)
    solver = Solver(oscillator, SolverOptions(step=0.01))
    result = lyapunov_exponents(solver, solver.initial_state(0.1, 0.0), 2000.0, count=2,
                                renorm_every=10)
    eigen = np.roots([1.0, damping, 1.0])
    expected = np.sort(eigen.real)[::-1]
    assert result.dimension == 3  # memory left out: b = 0 does not let it act
    np.testing.assert_allclose(result.exponents, expected, atol=1e-3)
    # the sum is exact per step (log det of the Cayley map): the trace -c to O(h^2)
    assert result.total == pytest.approx(-damping, abs=5e-4)


def test_sum_of_exponents_is_the_trace_for_the_integer_order_duffing():
    """b = 0: the flow's divergence is the constant -2 zeta (per unit mass: -c/m), so the two
    exponents sum to it on any orbit, here a chaotic one of the hardening Duffing
    (lambda_1 ~ +0.2). h = 0.005 keeps the trapezoidal error below 1e-4."""
    oscillator = ModalOscillator(1.0, 0.1, 1.0, 1.0, 0.0, 1.5)
    solver = Solver(oscillator, SolverOptions(step=0.005, escape_level=1e6))
    drive = HarmonicDrive(30.0, 1.4)
    state = solver.run(solver.initial_state(), 100.0, drive=drive, record_every=20000).state
    result = lyapunov_exponents(solver, state, 600.0, drive=drive, count=2)
    assert result.total == pytest.approx(-0.1, abs=1e-4)
    assert result.largest > 0.1  # chaotic: broadband, positive exponent


def test_more_exponents_keep_the_largest():
    """Gram-Schmidt keeps the first vector's direction: asking for 3 exponents must not change
    the first (same seed), on the fractional validation preset with its memory."""
    preset = get_preset("validation", 1.3)
    solver = Solver(preset.oscillator, SolverOptions(step=0.01))
    drive = HarmonicDrive(0.3, 0.8)
    state = solver.run(solver.initial_state(), 50.0, drive=drive, record_every=5000).state
    one = lyapunov_exponents(solver, state, 200.0, drive=drive, count=1)
    three = lyapunov_exponents(solver, state, 200.0, drive=drive, count=3)
    assert three.dimension == 3 + solver.memory_terms
    # the first vector's growth is untouched by the others; sorting may move it
    assert min(abs(e - one.largest) for e in three.exponents) < 1e-9
    assert list(three.exponents) == sorted(three.exponents, reverse=True)


def _ode_benettin(damping, amplitude, omega, duration, transient, interval):
    """Integer-order Duffing x'' + d x' + x + x^3 = A sin(omega t) with its variational
    equations on solve_ivp (DOP853), QR every ``interval``: an independent reference."""

    def rhs(t, y):
        x, v = y[0], y[1]
        slope = -1.0 - 3.0 * x * x
        return [v, amplitude * math.sin(omega * t) - damping * v - x - x**3,
                y[3], slope * y[2] - damping * y[3], y[5], slope * y[4] - damping * y[5]]

    y = np.array([0.0, 0.0, 1.0, 0.0, 0.0, 1.0])
    y = solve_ivp(rhs, (0.0, transient), y, method="DOP853", rtol=1e-9, atol=1e-11).y[:, -1]
    # the tangent vectors start orthonormal after the transient: carried through it unnormalised
    # they come out nearly parallel (condition ~e^26), and the first interval's QR then put an
    # error of 3 into log |det| (2e-3 in the exponents' sum, seen on one machine)
    y[2:] = [1.0, 0.0, 0.0, 1.0]
    t, logs = transient, np.zeros(2)
    for _ in range(int(duration / interval)):
        y = solve_ivp(rhs, (t, t + interval), y, method="DOP853", rtol=1e-9, atol=1e-11).y[:, -1]
        t += interval
        q, r = np.linalg.qr(np.array([y[2:4], y[4:6]]).T)
        logs += np.log(np.abs(np.diag(r)))
        y[2:4], y[4:6] = q[:, 0], q[:, 1]
    return logs / (t - transient)


@pytest.mark.slow
def test_q_to_one_limit_matches_integer_order_benettin():
    """As q -> 1, b D^q x -> b x' (docs/model.md section 5): 2 mu = 0.05, b = 0.05 at q = 1.001 is
    the Duffing with d = 0.1. Chaotic finite-time exponents fluctuate by ~0.01 over 1000 time
    units (measured), so means over 3000 (fractional) and 1500 (ODE) differ by <~ 0.03
    (3 sigma): 20 % of lambda_1 ~ 0.16. The second fractional exponent is the near-neutral
    memory mode (at q = 1, x - integral of v is conserved: exponent 0)."""
    drive = HarmonicDrive(30.0, 1.4)
    oscillator = ModalOscillator(1.0, 0.05, 1.0, 1.0, 0.05, 1.001)
    solver = Solver(oscillator, SolverOptions(step=0.005, escape_level=1e6))
    state = solver.run(solver.initial_state(), 200.0, drive=drive, record_every=40000).state
    fractional = lyapunov_exponents(solver, state, 3000.0, drive=drive, count=2)
    reference = _ode_benettin(0.1, 30.0, 1.4, 1500.0, 100.0, 10.0)
    # the reference's own trace check: -d exactly (measured within 2e-10)
    assert reference[0] + reference[1] == pytest.approx(-0.1, abs=1e-6)
    assert fractional.largest == pytest.approx(reference[0], rel=0.2)
    assert abs(fractional.exponents[1]) < 0.01


def test_bad_input_names_the_parameter():
    preset = get_preset("validation")
    fast = Solver(preset.oscillator, SolverOptions(step=0.01))
    with pytest.raises(ParameterError, match="count"):
        lyapunov_exponents(fast, fast.initial_state(), 1.0, count=fast.memory_terms + 4)
    with pytest.raises(ParameterError, match="renorm_every"):
        lyapunov_exponents(fast, fast.initial_state(), 1.0, renorm_every=0)
    full = Solver(preset.oscillator, SolverOptions(step=0.01, memory=MemoryMethod.FULL))
    with pytest.raises(ParameterError, match="memory"):
        lyapunov_exponents(full, full.initial_state(), 1.0)


def test_cli_labels_chaos_only_when_the_exponent_reproduces_and_the_zero_one_test_agrees(capsys):
    """A linear response far above resonance cannot be chaotic (its exponents are those of a
    damped linear map, <= 0 in the limit), yet a barely settled one gives a small positive
    exponent over a short window: it must not be labelled chaos. The study's chaotic level
    (q = 1.1, F1 = 0.4535 > the published onset 0.451) must be, with both checks passing."""
    import json

    from granbeam.analysis.cli import main

    def run(*argv):
        assert main(["lyapunov", *argv, "--json"]) == 0
        return json.loads(capsys.readouterr().out.strip().splitlines()[-1])

    short = run("--F1", "0.3", "--omega", "100", "--settle", "5", "--periods", "64")
    assert short["exponents"][0] > 0.0 and short["label"] == "not settled" and short["chaos_confirmed"] is False
    longer = run("--F1", "0.3", "--omega", "100", "--settle", "5", "--periods", "200")
    assert longer["label"] != "chaos"
    chaos = run("--F1", "0.4535", "--q", "1.1")
    assert chaos["label"] == "chaos" and chaos["chaos_confirmed"] is True
    assert chaos["exponent_spread"] <= 0.25 and chaos["zero_one"] > 0.9
