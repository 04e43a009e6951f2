"""Several Galerkin modes: projection integrals, the one-mode limit, decoupled and coupled references."""

import itertools
import math

import numpy as np
import pytest
from scipy.integrate import quad, solve_ivp

from granbeam.fmu_model import HarmonicDrive, ParameterError, RunStatus, Solver, SolverOptions, SolverState
from granbeam.fmu_model.memory import MemoryMethod
from granbeam.fmu_model.modes import (
    ModalSystem,
    ModalSystemSolver,
    SingleModeSolver,
    beam_modal_system,
    coupling_tensor,
    modal_solver,
    projection_integral,
)
from granbeam.fmu_model.parameters import BeamSystem

LENGTH = 0.22


@pytest.mark.parametrize("index", [(1, 1, 1, 1), (1, 1, 1, 3), (1, 2, 1, 2), (1, 2, 3, 4), (2, 3, 4, 5),
                                   (1, 1, 2, 2), (3, 3, 3, 3), (1, 2, 2, 3), (1, 1, 1, 2)])
def test_projection_integral_against_quadrature(index):
    def integrand(x):
        return math.prod(math.sin(n * math.pi * x / LENGTH) for n in index)

    reference, _ = quad(integrand, 0, LENGTH, limit=200, epsabs=1e-15)
    assert projection_integral(*index, LENGTH) == pytest.approx(reference, abs=1e-14)


def test_one_mode_projection_is_three_eighths_and_tensor_symmetric():
    assert projection_integral(1, 1, 1, 1, LENGTH) == pytest.approx(3 * LENGTH / 8)
    tensor = coupling_tensor(4, LENGTH)
    for permutation in itertools.permutations(range(4)):
        assert np.array_equal(tensor, tensor.transpose(permutation))


def test_one_mode_reproduces_the_single_mode_model():
    system = BeamSystem(drive_position=0.08)
    step = 0.005 / system.modal().natural_frequency
    force, frequency = 3.0, 340.0
    single = Solver(system.modal(), SolverOptions(step=step))
    reference = single.run(single.initial_state(), 0.05, system.modal_drive(force, frequency))
    modes = ModalSystemSolver(beam_modal_system(system, 1), SolverOptions(step=step))
    trajectory = modes.run(modes.initial_state(), 0.05, HarmonicDrive(force, 2 * math.pi * frequency))
    assert modes.memory_terms == single.memory_terms
    scale = np.abs(reference.displacement).max()
    # same scheme; the Newton iterations differ (the scalar one full from the velocity's
    # extrapolation, the N-mode one simplified from the cubic load's, stopped by its rounding
    # bound) and the summation order of the cubic: equal to rounding (6e-16 measured)
    assert np.max(np.abs(trajectory.displacement[:, 0] - reference.displacement)) < 1e-13 * scale
    assert trajectory.bead_force[0] == pytest.approx(reference.bead_force, rel=1e-9)


def test_one_mode_system_runs_on_the_scalar_fast_path_with_the_same_numbers():
    """``modal_solver`` gives one mode the scalar kernels behind the N-mode interface (point
    force in, (samples, N) out); the reference is ``ModalSystemSolver`` on the same system."""
    system = beam_modal_system(BeamSystem(drive_position=0.08), 1)
    options = SolverOptions(step=0.005 / float(system.natural_frequencies[0]))
    fast, reference = modal_solver(system, options), ModalSystemSolver(system, options)
    assert isinstance(fast, SingleModeSolver) and isinstance(modal_solver(beam_modal_system(
        BeamSystem(drive_position=0.08), 2), options), ModalSystemSolver)
    force = 3.0 * np.sin(2 * math.pi * 340.0 * options.step * np.arange(2001))
    a = fast.run(fast.initial_state(), 2000 * options.step, record_every=1, node_force=force)
    b = reference.run(reference.initial_state(), 2000 * options.step, record_every=1, node_force=force)
    assert a.displacement.shape == b.displacement.shape and a.displacement.shape[1] == 1
    assert np.max(np.abs(a.displacement - b.displacement)) < 1e-13 * np.abs(b.displacement).max()


@pytest.mark.parametrize("q", [1.3, 1.7])
def test_linear_modes_follow_their_own_frequency_responses(q):
    """k_N = 0: the modes decouple, each with A d_i / |Omega_i^2 - Omega^2 + 2 i zeta_i Omega + b (i Omega)^q|."""
    system = ModalSystem(modal_mass=[1.0, 1.0], modal_damping=[0.4, 0.6], modal_stiffness=[1.0, 2.5],
                         cubic_coupling=np.zeros((2,) * 4), fractional_coefficient=0.1, order=q,
                         drive_factors=[1.0, 0.7])
    scaled = system.scaled()
    omega, amplitude = 1.3, 0.1
    period = 2 * math.pi / omega
    solver = ModalSystemSolver(system, SolverOptions(step=0.01))
    trajectory = solver.run(solver.initial_state(), 300 * period, HarmonicDrive(amplitude, omega))
    t = trajectory.time
    window = t > t[-1] - 20 * period
    basis = np.c_[np.sin(omega * t[window]), np.cos(omega * t[window])]
    for i in range(2):
        coefficients, *_ = np.linalg.lstsq(basis, trajectory.displacement[window, i], rcond=None)
        response = (scaled.stiffness[i] - omega**2 + 2j * scaled.damping_ratio[i] * omega
                    + scaled.fractional[i] * (1j * omega) ** q)
        # O(h^2) error at h = 0.01 as for one mode (test_solver): 5e-5 relative
        assert np.hypot(*coefficients) == pytest.approx(amplitude * scaled.drive[i] / abs(response), rel=5e-5)


def test_cubic_coupling_against_an_integer_order_reference():
    """q -> 1: the coupled system tends to an ODE with damping 2 zeta_i + b_i, solved here by
    solve_ivp with the cubic force written independently (einsum over the tensor)."""
    system = beam_modal_system(BeamSystem(drive_position=0.07), 3)
    reference_system = system.scaled()
    zeta, omega2, kappa, d = (reference_system.damping_ratio, reference_system.stiffness,
                              reference_system.coupling, reference_system.drive)
    # b = beta omega_1^(q-2) / ... at q = 1 (the scaled coefficient depends on q)
    b = system.fractional_coefficient * reference_system.time_scale / system.modal_mass
    amplitude, omega = 0.3, 1.05

    def rhs(t, y):
        x, v = y[:3], y[3:]
        cubic = np.einsum("ijkl,j,k,l->i", kappa, x, x, x)
        return np.concatenate([v, d * amplitude * math.sin(omega * t) - (2 * zeta + b) * v
                               - omega2 * x - cubic])

    t_end = 30.0
    exact = solve_ivp(rhs, (0, t_end), np.zeros(6), method="DOP853", rtol=1e-12, atol=1e-14,
                      dense_output=True)
    errors = []
    for q in (1.01, 1.001):
        modes = ModalSystem(system.modal_mass, system.modal_damping, system.modal_stiffness,
                            system.cubic_coupling, system.fractional_coefficient, q, system.drive_factors)
        solver = ModalSystemSolver(modes, SolverOptions(step=0.002 * reference_system.time_scale))
        drive = HarmonicDrive(amplitude * reference_system.force_scale, omega / reference_system.time_scale)
        trajectory = solver.run(solver.initial_state(), t_end * reference_system.time_scale, drive)
        x = trajectory.displacement / reference_system.length_scale
        tau = trajectory.time / reference_system.time_scale
        errors.append(np.max(np.abs(x - exact.sol(tau)[:3].T)))
    assert np.max(np.abs(exact.y[:3])) > 0.3  # the cubic matters: 9 % of the linear force or more
    # at q = 1.001 the scaled b still differs from its limit by omega_1^(q-1) - 1 = 0.8 %
    assert errors[1] < 1e-2
    assert 6.0 < errors[0] / errors[1] < 14.0, errors


def test_states_have_one_memory_set_per_mode_and_round_trip(tmp_path):
    system = beam_modal_system(BeamSystem(), 3)
    solver = ModalSystemSolver(system, SolverOptions(step=2.5e-6))
    drive = HarmonicDrive(2.0, 2 * math.pi * 350)
    whole = solver.run(solver.initial_state(), 0.004, drive)
    first = solver.run(solver.initial_state(), 0.0015, drive)
    assert first.state.memory.shape == (3, solver.memory_terms)
    first.state.save(tmp_path / "modes.npz")
    second = solver.run(SolverState.load(tmp_path / "modes.npz"), 0.0025, drive)
    joined = np.concatenate([first.displacement, second.displacement])
    assert whole.status is RunStatus.COMPLETED
    assert np.max(np.abs(joined - whole.displacement)) < 1e-12 * np.abs(whole.displacement).max()


def test_mode_count_kernel_refuses_arrays_of_another_count():
    """``oscillator_kernels.modes_kernel(N, G)`` is compiled for N modes on G grid points (loops unrolled, no
    bounds checks): arrays of another count are refused before the loop reads past them."""
    from granbeam.fmu_model import oscillator_kernels

    solver = ModalSystemSolver(beam_modal_system(BeamSystem(), 3), SolverOptions(step=2.5e-6))
    s, c = solver.scaled, solver.step_coefficients(solver.h)
    kernel = oscillator_kernels.modes_kernel(3, solver.grid_shapes.shape[0])
    v0 = np.zeros(3)
    v0.setflags(write=False)  # as the solver passes it: the solver's compiled signature

    def call(n, memory_rows):
        return kernel(np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n), v0,
                      np.zeros((memory_rows, solver.memory_terms)), np.zeros(3), s.drive, solver.h,
                      s.damping_ratio, s.stiffness, solver.grid_shapes, solver.load_weights, s.fractional,
                      c.w_prev, c.w_self, c.history_weight, c.decay, c.phi_prev, c.phi_next, 1e6, 1,
                      np.empty((2, 3)), np.empty((2, 3)), np.zeros((0, 0)), np.zeros(0), 1, np.zeros(0))

    assert call(3, 3)[:2] == (0, 2)  # the solver's own counts: two steps from rest
    for n, rows in ((2, 3), (3, 2), (5, 5)):
        with pytest.raises(ValueError, match="another mode or grid point count"):
            call(n, rows)


def test_bad_modal_input_is_refused():
    with pytest.raises(ParameterError, match="n_modes"):
        coupling_tensor(0, LENGTH)
    with pytest.raises(ParameterError, match="modal_stiffness"):
        ModalSystem([1.0, 1.0], [0.1, 0.1], [1.0], np.zeros((2,) * 4), 0.1, 1.5, [1.0, 1.0])
    with pytest.raises(ParameterError, match="cubic_coupling"):
        ModalSystem([1.0], [0.1], [1.0], np.zeros((2,) * 4), 0.1, 1.5, [1.0])
    with pytest.raises(ParameterError, match="memory"):
        ModalSystemSolver(beam_modal_system(BeamSystem(), 2), SolverOptions(step=1e-6, memory=MemoryMethod.FULL))


@pytest.mark.parametrize("n_modes", [1, 2, 3, 5])
def test_cubic_grid_form_is_the_projection_tensor(n_modes):
    """The grid form of the cubic load (modes.cubic_grid: the trapezoidal rule on 2N points for the
    beam, polarization for any other tensor) against the tensor contraction it replaces, for the
    beam's scaled tensor and a random one symmetric in its last three indices: equal to rounding
    (1e-13 of the largest term)."""
    from granbeam.fmu_model.modes import cubic_grid

    rng = np.random.default_rng(n_modes)
    beam = beam_modal_system(BeamSystem(drive_position=0.07), n_modes).scaled().coupling
    raw = rng.standard_normal((n_modes,) * 4)
    other = sum(raw.transpose(0, *order) for order in itertools.permutations((1, 2, 3))) / 6
    for tensor, grid_points in ((beam, 2 * n_modes), (other, None)):
        shapes, weights = cubic_grid(tensor)
        if grid_points is not None:
            assert shapes.shape == (grid_points, n_modes)  # the beam's: the exact trapezoidal rule
        for _ in range(5):
            x = rng.standard_normal(n_modes)
            exact = np.einsum("ijkl,j,k,l->i", tensor, x, x, x)
            grid = weights @ (shapes @ x) ** 3
            scale = np.einsum("ijkl,j,k,l->i", np.abs(tensor), *(np.abs(x),) * 3).max()
            assert np.max(np.abs(grid - exact)) < 1e-13 * scale
