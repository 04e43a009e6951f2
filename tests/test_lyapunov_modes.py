"""Lyapunov exponents over several Galerkin modes (granbeam.fmu_model.tangent, granbeam.analysis.lyapunov).

References: finite differences of the N-mode solver's own step (``oscillator_kernels.run_fast_modes``),
the single-mode estimate for N = 1, the N-mode solver's trajectory, closed-form eigenvalues
of decoupled linear modes (integer order, and the q -> 1 limit with the memory), the
eigenvalues of the exactly assembled linear step map, and the trace of the Jacobian.
"""

from __future__ import annotations

import itertools
import json
import math

import numpy as np
import pytest

from granbeam.analysis.lyapunov import lyapunov_exponents
from granbeam.fmu_model import (HarmonicDrive, ParameterError, Solver, SolverOptions, SolverState, get_preset,
                       oscillator_kernels, tangent)
from granbeam.fmu_model.modes import ModalSystem, ModalSystemSolver, beam_modal_system
from granbeam.fmu_model.parameters import BeamSystem


def _step_map(solver, state, force):
    """z -> z' for one step of the solver's own N-mode kernel, and the exact tangent map."""
    c = solver.step_coefficients(solver.h)
    s = solver.scaled
    n, terms = solver.system.n_modes, c.soe.size
    v0 = state.v0  # read-only, as the solver passes it: one compiled signature of the kernel
    none = np.zeros((0, 0))

    def split(z):
        return (np.array(z[:n]), np.array(z[n:2 * n]), np.array(z[2 * n:3 * n]),
                np.array(z[3 * n:]).reshape(n, terms))

    def advance(z, vectors):
        x, v, p, memory = split(z)
        dv, dp = np.zeros(n), np.zeros(n)
        metric, growth = np.ones(vectors.shape[1]), np.zeros(vectors.shape[0])
        status, steps, _ = oscillator_kernels.modes_kernel(n, solver.grid_shapes.shape[0])(
            x, v, p, dv, dp, v0, memory, force, s.drive, solver.h, s.damping_ratio, s.stiffness,
            solver.grid_shapes, solver.load_weights, s.fractional, c.w_prev, c.w_self,
            c.history_weight, c.decay, c.phi_prev, c.phi_next, 1e6, 1, np.empty((1, n)),
            np.empty((1, n)), vectors, metric, 2, growth)
        assert status == 0 and steps == 1  # one step, no re-orthonormalisation (every 2)
        return np.concatenate([x, v, p, memory.reshape(-1)])

    def apply(z):
        return advance(z, none)

    def derivative(z, column):
        """The kernel's own tangent step: ``column`` carried along one step."""
        out = column.copy()[None, :]
        advance(z, out)
        return out[0]

    return apply, derivative


def _beam_state():
    system = beam_modal_system(BeamSystem(drive_position=0.07), 3)
    solver = ModalSystemSolver(system, SolverOptions(step=0.005 / system.natural_frequencies[0]))
    drive = HarmonicDrive(8.0, 2 * math.pi * 330)
    return solver, drive, solver.run(solver.initial_state(), 0.05, drive, record_every=1000).state


def _asymmetric_state():
    """A per-unit-mass system whose cubic tensor is symmetric only in its last three indices
    (the cubic force sees only that part), not between the force's mode i and the others:
    the beam's fully symmetric tensor would not tell R_ij from R_ji."""
    rng = np.random.default_rng(7)
    raw = 0.3 * rng.standard_normal((3,) * 4)
    coupling = sum(raw.transpose(0, *order) for order in itertools.permutations((1, 2, 3))) / 6
    coupling[0, 0, 0, 0] = 1.0
    system = ModalSystem([1.0, 1.2, 0.9], [0.1, 0.2, 0.15], [1.0, 3.0, 6.0], coupling, 0.2, 1.6,
                         [1.0, 0.6, -0.4])
    solver = ModalSystemSolver(system, SolverOptions(step=0.01, escape_level=1e6))
    drive = HarmonicDrive(0.8, 1.1)
    return solver, drive, solver.run(solver.initial_state(), 40.0, drive, record_every=4000).state


@pytest.mark.parametrize("make_state", [_beam_state, _asymmetric_state])
def test_tangent_map_matches_finite_differences_of_the_step_map(make_state):
    solver, drive, state = make_state()
    n = solver.system.n_modes
    assert np.max(np.abs(state.x)) > 0.15 and np.all(np.abs(state.memory).max(axis=1) > 1e-4)
    force = solver.forces(solver.scaled_forcing(drive), state.phase, 2, solver.h)
    apply, derivative = _step_map(solver, state, force)
    z0 = np.concatenate([state.x, state.v, state.p, state.memory.reshape(-1)])
    dimension = z0.size
    assert dimension == 3 * n + n * solver.memory_terms
    image = np.abs(apply(z0))
    # memory W_ik acts through b_i w_k W_ik (the norm of granbeam.analysis.lyapunov): perturb each
    # coordinate by 3e-3 of that unit, so that every column moves the motion measurably
    unit_size = np.ones(dimension)
    weights = solver.step_coefficients(solver.h).soe.weights
    unit_size[3 * n:] = 1.0 / np.abs(np.multiply.outer(solver.scaled.fractional, weights)).reshape(-1)
    checked = 0
    for j in range(dimension):
        unit = np.zeros(dimension)
        unit[j] = 1.0
        exact = derivative(z0, unit)
        eps = 3e-3 * max(abs(z0[j]), unit_size[j])
        numeric = _richardson(apply, z0, unit, eps)
        # Richardson-extrapolated central differences: truncation O(eps^4), measured <~ 3e-8
        # relative at 1e-2 and falling as eps^4; rounding ~ 1e-16 |z'| / eps on an output
        # (times the Newton solve's cancellations, hence the factor 100; measured errors fall
        # as 1/eps below 1e-3); the Newton stopping error (<= 1e-16 (1 + |x1|) left, see
        # ``oscillator_kernels.run_fast_modes``) over eps is far smaller. Each entry must agree to 1e-7 of itself or be
        # below that rounding floor.
        noise = 100 * np.finfo(float).eps * (image + image[:3 * n].max()) / eps
        error = np.abs(exact - numeric)
        np.testing.assert_array_less(error, 1e-7 * np.abs(numeric) + noise, err_msg=f"column {j}")
        checked += int(np.count_nonzero(np.abs(numeric) > 1e3 * noise))
    assert checked > 3 * dimension  # most columns have several entries well above the floor


def _richardson(apply, z, direction, eps):
    """(4 D(eps/2) - D(eps)) / 3 with central differences D: error O(eps^4)."""
    def central(step):
        return (apply(z + step * direction) - apply(z - step * direction)) / (2 * step)

    return (4 * central(eps / 2) - central(eps)) / 3


def _single_mode_pair(order):
    """The validation oscillator as a Solver and as a one-mode ModalSystemSolver."""
    o = get_preset("validation", order).oscillator
    single = Solver(o, SolverOptions(step=0.01))
    system = ModalSystem([o.modal_mass], [o.modal_damping], [o.modal_stiffness],
                         np.full((1,) * 4, o.cubic_stiffness), o.fractional_coefficient, o.order, [1.0])
    return single, ModalSystemSolver(system, SolverOptions(step=0.01))


def _as_modal(state, solver):
    """The same state (x, v, p, memory) in the one-mode solver's array layout."""
    return SolverState(method=state.method, time=state.time, phase=state.phase, x=np.array([state.x]),
                       v=np.array([state.v]), p=np.array([state.p]), v0=np.array([state.v0]),
                       memory=state.memory[None, :], step=state.step, signature=solver.signature)


@pytest.mark.parametrize("order, amplitude", [(1.3, 0.3), (1.1, 0.34)])
def test_one_mode_gives_the_single_mode_exponents(order, amplitude):
    """Same state, seed and norm: the N-mode kernels reduce to the single-mode ones, the only
    arithmetic difference being the order of a few sums (rounding ~1e-16 a step, summed over
    15000 steps and grown by at most exp(lambda_1 T) ~ 1 here, lambda_1 <= 4e-4): 1e-10 bounds
    it with room. Two orders, with the memory in the tangent space (dimension 3 + M)."""
    single, modes = _single_mode_pair(order)
    drive = HarmonicDrive(amplitude, 0.8)
    state = single.run(single.initial_state(), 60.0, drive=drive, record_every=6000).state
    one = lyapunov_exponents(single, state, 150.0, drive=drive, count=3)
    many = lyapunov_exponents(modes, _as_modal(state, modes), 150.0, drive=drive, count=3)
    assert many.dimension == one.dimension == 3 + single.memory_terms
    np.testing.assert_allclose(many.exponents, one.exponents, rtol=0, atol=1e-10)
    assert many.state.x[0] == pytest.approx(one.state.x, abs=1e-12)
    np.testing.assert_allclose(many.state.memory[0], one.state.memory, rtol=1e-10, atol=1e-14)


def test_tangent_run_follows_the_modal_solver_trajectory():
    """The exponents ride along ModalSystemSolver.run (tangents=...): over 4000 steps (26 forcing
    periods, not chaotic) the end state is the plain run's to rounding."""
    solver, drive, state = _beam_state()
    duration = 4000 * solver.options.step  # whole steps, so both take the same h
    by_solver = solver.run(state, duration, drive, record_every=1000).state
    by_tangent = lyapunov_exponents(solver, state, duration, drive=drive, count=4).state
    for name in ("x", "v", "p"):
        np.testing.assert_allclose(getattr(by_tangent, name), getattr(by_solver, name), rtol=0,
                                   atol=1e-12, err_msg=name)
    np.testing.assert_allclose(by_tangent.memory, by_solver.memory, rtol=1e-9, atol=1e-14)
    assert by_tangent.phase == pytest.approx(by_solver.phase, abs=1e-9)
    assert by_tangent.time == pytest.approx(by_solver.time, rel=1e-12)


def _decoupled(damping_ratio, stiffness, fractional, order):
    """Per-unit-mass linear modes with no coupling (omega_1 = 1, so scaled = physical)."""
    n = len(damping_ratio)
    return ModalSystem(np.ones(n), 2.0 * np.asarray(damping_ratio), stiffness, np.zeros((n,) * 4),
                       fractional, order, np.ones(n))


def _eigen_real_parts(damping, stiffness):
    """Re of the roots of lambda^2 + damping lambda + stiffness, for each mode."""
    return np.concatenate([np.roots([1.0, c, k]).real for c, k in zip(damping, stiffness)])


def test_decoupled_integer_order_modes_give_each_modes_eigenvalues_and_the_trace():
    """b = 0, no cubic: x_i'' + 2 zeta_i x_i' + Omega_i^2 x_i = 0; the 2N exponents are the
    Re lambda of every mode (an overdamped one gives two distinct ones).

    Tolerance: the step map is the trapezoidal (Cayley) map of each mode, whose eigenvalues
    differ from exp(lambda h) by O(h^2 |lambda|^3 / 12) <= 3e-4 here; the Benettin estimate
    has the O(1)/T transient of the tangent vectors' orientation (log of the initial
    projection and of the non-orthogonal eigenvectors of the overdamped mode): measured
    1.0e-3 at T = 2000 and 4.9e-4 at T = 4000, i.e. C/T with C ~ 2; 2e-3 bounds it."""
    zeta, stiffness = np.array([0.05, 0.1, 1.5]), np.array([1.0, 4.0, 1.8])
    solver = ModalSystemSolver(_decoupled(zeta, stiffness, 0.0, 1.5), SolverOptions(step=0.01))
    state = solver.initial_state([0.1, -0.05, 0.02], 0.0)
    result = lyapunov_exponents(solver, state, 2000.0, count=6)
    assert result.dimension == 9  # memory left out: b = 0 does not let it act
    expected = np.sort(_eigen_real_parts(2 * zeta, stiffness))[::-1]
    np.testing.assert_allclose(result.exponents, expected, rtol=0, atol=2e-3)
    # The sum is the log-volume growth on the map's 2N-dimensional image: per step the log
    # det of each mode's Cayley map (I - hA/2)^-1 (I + hA/2), exactly (rounding only); it is
    # the trace -2 sum zeta_i to O(h^2) (6.8e-5 here).
    h = solver.h
    cayley = np.log((1 - h * zeta + h * h * stiffness / 4) / (1 + h * zeta + h * h * stiffness / 4)) / h
    assert result.total == pytest.approx(cayley.sum(), abs=1e-9)
    assert result.total == pytest.approx(-2 * zeta.sum(), abs=1e-4)


def test_sum_of_exponents_is_the_trace_for_coupled_integer_order_modes():
    """b = 0 with the beam's cubic coupling (hardening here, so no escape) and a strong drive:
    the divergence of the 2N-dimensional flow is -2 sum zeta_i whatever the coupling, so the
    2N exponents sum to it on any orbit. The step map's log det differs by O(h^2) (5e-5 at
    h = 0.005, as for one mode), the finite window adds O(1)/T ~ 1e-4."""
    from granbeam.fmu_model.modes import coupling_tensor

    length = 8.0 / 3.0  # P_1111 = 3 L / 8 = 1
    system = ModalSystem([1.0, 1.0], [0.1, 0.16], [1.0, 3.0], coupling_tensor(2, length), 0.0, 1.5,
                         [1.0, 0.5])
    solver = ModalSystemSolver(system, SolverOptions(step=0.005, escape_level=1e6))
    drive = HarmonicDrive(30.0, 1.4)
    state = solver.run(solver.initial_state(), 100.0, drive=drive, record_every=20000).state
    result = lyapunov_exponents(solver, state, 600.0, drive=drive, count=4)
    assert np.max(np.abs(state.x)) > 1.0  # the cubic force dominates the linear one
    assert result.total == pytest.approx(-(0.1 + 0.16), abs=3e-4)


def _linear_step_matrix(solver):
    """The one-step map of decoupled linear modes at zero force and v0 = 0 is linear: its
    matrix, column by column, from the solver's own kernel (oscillator_kernels.run_fast_modes)."""
    c = solver.step_coefficients(solver.h)
    s = solver.scaled
    n, terms = solver.system.n_modes, c.soe.size
    dimension = 3 * n + n * terms
    v0 = np.zeros(n)
    v0.setflags(write=False)  # as the solver passes it: one compiled signature of the kernel
    columns = []
    for j in range(dimension):
        z = np.zeros(dimension)
        z[j] = 1.0
        x, v, p = (np.array(z[i * n:(i + 1) * n]) for i in range(3))
        memory = z[3 * n:].reshape(n, terms).copy()
        status, _, _ = oscillator_kernels.modes_kernel(n, solver.grid_shapes.shape[0])(
            x, v, p, np.zeros(n), np.zeros(n), v0, memory, np.zeros(2), s.drive, solver.h,
            s.damping_ratio, s.stiffness, solver.grid_shapes, solver.load_weights, s.fractional,
            c.w_prev, c.w_self, c.history_weight, c.decay, c.phi_prev, c.phi_next, 1e6, 1,
            np.empty((1, n)), np.empty((1, n)), np.zeros((0, 0)), np.zeros(0), 1, np.zeros(0))
        assert status == 0
        columns.append(np.concatenate([x, v, p, memory.reshape(-1)]))
    return np.column_stack(columns)


def test_decoupled_modes_in_the_q_to_one_limit_give_the_integer_order_exponents():
    """q = 1.001, b = 0.1: b D^q x -> b x' (docs/model.md section 5), so mode i tends to
    x'' + (2 zeta_i + b) x' + Omega_i^2 x = 0 with roots lambda_i. The memory adds its own
    exponents (about -s_k for each exponential of the kernel, and 0 for the conserved
    x - integral v), interleaved with the oscillators' on the real line.

    1. The exponents of a linear map are log |mu| / h over its eigenvalues mu: the step
       matrix has, for each mode, the pair exp(lambda_i h) to 2e-4 (the q - 1 = 0.001 shift
       b lambda (lambda^(q-1) - 1) / (2 lambda + 2 zeta + b) ~ 0.5e-3 b |log lambda| ~ 1e-4,
       mostly in the frequency; the trapezoidal O(h^2 lambda^3 / 12) ~ 1e-5), and so
       exponents Re lambda_i to 3e-5.
    2. Benettin (lyapunov_exponents, memory in the tangent space) reproduces that spectrum
       down past the oscillators'. Its error is the O(1)/T orientation transient, measured
       1.2e-2 at T = 250 and 6.6e-3 at T = 500 (C/T, C ~ 3.3, largest on the complex pair
       whose two vectors share a plane): 1e-2 at T = 500. The damping ratios put each pair
       between two memory exponents (gaps >= 0.02), so the pairs cannot be confused with them.
    The memory horizon of 1e4 steps (100 time units, where the tangent vectors have decayed
    by e^-10) keeps 54 terms, 31 of them with s_k < 0.2."""
    zeta, stiffness, b = np.array([0.05, 0.108]), np.array([1.0, 2.5]), 0.1
    options = SolverOptions(step=0.01, memory_horizon_steps=1e4, tolerance=1e-8)
    solver = ModalSystemSolver(_decoupled(zeta, stiffness, b, 1.001), options)
    h = solver.h
    mu = np.linalg.eigvals(_linear_step_matrix(solver))
    rates = np.sort(np.log(np.abs(mu[mu != 0])) / h)[::-1]
    roots = [np.roots([1.0, 2 * zeta[i] + b, stiffness[i]]) for i in range(2)]
    for i, pair in enumerate(roots):
        assert np.all(pair.imag != 0)  # underdamped: one complex pair, two equal exponents
        for lam in pair:
            nearest = mu[np.argmin(np.abs(mu - np.exp(lam * h)))]
            assert abs(np.log(nearest) / h - lam) < 2e-4, (i, lam)
            assert abs(np.log(abs(nearest)) / h - lam.real) < 3e-5, (i, lam)
    expected = np.concatenate([pair.real for pair in roots])
    top = int(np.count_nonzero(rates > expected.min() - 0.01))  # down past both pairs
    count = int(np.count_nonzero(rates > -0.3))  # a few more, so the last vectors are not ours
    state = solver.initial_state([0.1, -0.05], 0.0)
    result = lyapunov_exponents(solver, state, 500.0, count=count)
    assert result.dimension == 2 * (3 + solver.memory_terms)
    benettin = np.array(result.exponents[:top])
    np.testing.assert_allclose(benettin, rates[:top], rtol=0, atol=1e-2)
    for value in expected:  # each oscillator exponent is there, not a memory one nearby
        assert np.min(np.abs(benettin - value)) < 1e-2


def test_bad_input_names_the_parameter():
    solver, drive, state = _beam_state()
    dimension = 3 * 3 + 3 * solver.memory_terms
    with pytest.raises(ParameterError, match="count"):
        lyapunov_exponents(solver, state, 1e-3, drive=drive, count=dimension + 1)
    with pytest.raises(ParameterError, match="state"):  # a state of another solver
        other = ModalSystemSolver(beam_modal_system(BeamSystem(drive_position=0.07), 2), solver.options)
        lyapunov_exponents(other, state, 1e-3, drive=drive)
    with pytest.raises(ParameterError, match="count"):  # b = 0: the memory is left out
        modes = ModalSystemSolver(_decoupled([0.1, 0.1], [1.0, 2.0], 0.0, 1.5), SolverOptions(step=0.01))
        lyapunov_exponents(modes, modes.initial_state(), 1.0, count=7)


def test_lyapunov_cli_with_one_mode_reproduces_the_single_mode_model(capsys):
    """granbeam lyapunov --modes 1 on the rig preset: the same run (ramp, settle, window) on the
    one-mode ModalSystemSolver; F0 = F1 at the midspan drive (sin(pi/2) = 1). Not chaotic at
    F1 = 14 N (P1), so the two differ by rounding only."""
    from granbeam.analysis.cli import main

    argv = ["lyapunov", "--preset", "experiment-h45", "--F1", "14", "--count", "2", "--settle", "20",
            "--periods", "100", "--json"]
    assert main(argv) == 0
    single = json.loads(capsys.readouterr().out)
    assert main(argv + ["--modes", "1"]) == 0
    modal = json.loads(capsys.readouterr().out)
    assert modal["modes"] == 1 and modal["F0"] == pytest.approx(14.0)
    assert modal["dimension"] == single["dimension"]
    np.testing.assert_allclose(modal["exponents"], single["exponents"], rtol=0, atol=1e-9)
    assert modal["label"] == single["label"]


@pytest.mark.parametrize("argv, allowed", [(["--modes", "2"], "physical preset"),
                                           (["--preset", "experiment-h45", "--modes", "0"], "1 .. 12")])
def test_lyapunov_cli_refuses_bad_modes(argv, allowed, capsys):
    from granbeam.analysis.cli import main

    with pytest.raises(SystemExit) as exit_info:
        main(["lyapunov", "--F1", "14", "--settle", "0", "--periods", "64"] + argv)
    assert exit_info.value.code == 2
    error = capsys.readouterr().err
    assert "--modes" in error and allowed in error
