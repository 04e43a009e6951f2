"""Several Galerkin modes (docs/model.md section 3, "Several modes").

w(x, t) = sum_n sin(n pi x / L) U_n(t), n = 1..N. The linear and fractional terms
stay diagonal; the cubic load couples the modes through the projection integrals
P_ijkl = integral_0^L Phi_i Phi_j Phi_k Phi_l dx (3L/8 for one mode).

The scaled form uses the first mode's scales (time 1/omega_1, length
sqrt(k_1/|gamma_1111|)), so one mode reproduces ``ModalOscillator.scaled`` and the
memory kernel, which depends only on q and the step, is shared by all modes.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, replace

import numpy as np

from . import oscillator_kernels
from .errors import ParameterError, check_finite, check_non_negative, check_positive
from .memory import MemoryMethod
from .parameters import BeamSystem, ModalOscillator, check_order
from .run_protocol import FastStep, Working
from .solver import BaseSolver, Solver, SolverOptions, SolverState, Trajectory


def projection_integral(i: int, j: int, k: int, m: int, length: float) -> float:
    """integral_0^L sin(i pi x/L) sin(j pi x/L) sin(k pi x/L) sin(m pi x/L) dx, exactly.

    The product of four sines is (1/8) sum over signs s of s1 s2 s3 cos((i + s1 j + s2 k + s3 m) pi x/L)
    plus terms that integrate to zero; only zero frequencies survive the integral.
    """
    total = 0
    for s1, s2, s3 in itertools.product((1, -1), repeat=3):
        if i + s1 * j + s2 * k + s3 * m == 0:
            total += s1 * s2 * s3
    return length * total / 8.0


def coupling_tensor(n_modes: int, length: float) -> np.ndarray:
    """P_ijkl for modes 1..n_modes, shape (N, N, N, N) (m)."""
    if not isinstance(n_modes, int) or isinstance(n_modes, bool) or not 1 <= n_modes <= 12:
        raise ParameterError("n_modes", n_modes, "an integer 1 .. 12")
    tensor = np.empty((n_modes,) * 4)
    for index in itertools.product(range(n_modes), repeat=4):
        tensor[index] = projection_integral(*(n + 1 for n in index), length)
    return tensor


@dataclass(frozen=True, eq=False)
class ModalSystem:
    """m_i U_i'' + c_i U_i' + k_i U_i + sum_jkl G_ijkl U_j U_k U_l + beta_1 D^q U_i = phi_i F(t).

    ``modal_mass``, ``modal_damping``, ``modal_stiffness``: (N,) in kg, N s/m, N/m;
    ``cubic_coupling`` G (N, N, N, N) in N/m^3 (k_N P_ijkl for the beam);
    ``fractional_coefficient`` beta_1 (N s^q/m), ``order`` q;
    ``drive_factors`` phi_i = Phi_i(xi): the share of a point force F on each mode.
    """

    modal_mass: np.ndarray
    modal_damping: np.ndarray
    modal_stiffness: np.ndarray
    cubic_coupling: np.ndarray
    fractional_coefficient: float
    order: float
    drive_factors: np.ndarray

    def __post_init__(self) -> None:
        arrays = {}
        for name in ("modal_mass", "modal_damping", "modal_stiffness", "drive_factors"):
            value = np.array(getattr(self, name), dtype=float).reshape(-1)
            arrays[name] = value
        n = arrays["modal_mass"].size
        if n < 1:
            raise ParameterError("modal_mass", self.modal_mass, "at least one mode")
        for name, value in arrays.items():
            if value.size != n:
                raise ParameterError(name, value.size, f"{n} values, one per mode")
            for i, x in enumerate(value):
                check_finite(f"{name}[{i}]", x)
        for i in range(n):
            check_positive(f"modal_mass[{i}]", arrays["modal_mass"][i])
            check_non_negative(f"modal_damping[{i}]", arrays["modal_damping"][i])
            check_positive(f"modal_stiffness[{i}]", arrays["modal_stiffness"][i])
        coupling = np.array(self.cubic_coupling, dtype=float)
        if coupling.shape != (n,) * 4:
            raise ParameterError("cubic_coupling", coupling.shape, f"shape {(n,) * 4}")
        if not np.all(np.isfinite(coupling)):
            raise ParameterError("cubic_coupling", "non-finite entries", "finite numbers")
        # only the part symmetric in (j, k, l) acts on U_j U_k U_l; the Newton Jacobian
        # of the kernels (3 sum_kl G_ijkl U_k U_l) assumes it
        coupling = sum(coupling.transpose(0, *order) for order in itertools.permutations((1, 2, 3))) / 6.0
        check_non_negative("fractional_coefficient", self.fractional_coefficient)
        check_order("order", self.order)
        for name, value in arrays.items():
            value.setflags(write=False)
            object.__setattr__(self, name, value)
        coupling.setflags(write=False)
        object.__setattr__(self, "cubic_coupling", coupling)

    @property
    def n_modes(self) -> int:
        return int(self.modal_mass.size)

    @property
    def natural_frequencies(self) -> np.ndarray:
        """omega_i = sqrt(k_i/m_i) (rad/s)."""
        return np.sqrt(self.modal_stiffness / self.modal_mass)

    def scaled(self) -> ScaledModalSystem:
        """Dimensionless form on the first mode's scales (docs/model.md section 4)."""
        m1, k1 = self.modal_mass[0], self.modal_stiffness[0]
        omega1 = math.sqrt(k1 / m1)
        g1111 = self.cubic_coupling[0, 0, 0, 0]
        length = math.sqrt(k1 / abs(g1111)) if g1111 != 0.0 else 1.0
        mass_ratio = m1 / self.modal_mass  # (N,)
        return ScaledModalSystem(
            damping_ratio=self.modal_damping / (2.0 * self.modal_mass * omega1),
            stiffness=self.modal_stiffness / (self.modal_mass * omega1**2),
            coupling=self.cubic_coupling * length**2 / (self.modal_mass * omega1**2)[:, None, None, None],
            fractional=self.fractional_coefficient * omega1 ** (self.order - 2.0) / self.modal_mass,
            order=self.order,
            drive=self.drive_factors * mass_ratio,
            length_scale=length,
            time_scale=1.0 / omega1,
            force_scale=k1 * length,
        )


@dataclass(frozen=True, eq=False)
class ScaledModalSystem:
    """x_i'' + 2 zeta_i x_i' + Omega_i^2 x_i + sum kappa_ijkl x_j x_k x_l + b_i D^q x_i = d_i a(tau).

    Arrays (N,) and (N, N, N, N); a point force F is a = F / force_scale.
    """

    damping_ratio: np.ndarray
    stiffness: np.ndarray
    coupling: np.ndarray
    fractional: np.ndarray
    order: float
    drive: np.ndarray
    length_scale: float
    time_scale: float
    force_scale: float

    @property
    def cubic(self) -> float:
        """kappa_1111: -1 for the softening beam (escape is judged on the first mode's scale)."""
        return float(self.coupling[0, 0, 0, 0])


def cubic_grid(coupling: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The cubic load sum_jkl K_ijkl x_j x_k x_l of a tensor K (N, N, N, N), symmetric in its last
    three indices, in grid form (``granbeam.fmu_model.restoring``): (grid_shapes (G, N), load_weights (N, G))
    with sum_g load_weights[i, g] (grid_shapes[g] . x)^3 equal to it.

    A sine-mode beam's tensor (row i a multiple c_i of P_i...) is the trapezoidal rule on the
    2N interior points of 2N + 1 intervals: G = 2N, weights c_i (L / M) Phi_i(x_g) read off K_iiii
    = c_i 3L/8. Any other tensor is written exactly through the polarization identities
    x_j^2 x_k = ((x_j + x_k)^3 - (x_j - x_k)^3 - 2 x_k^3) / 6 and
    x_j x_k x_l = ((x_j + x_k + x_l)^3 - (x_j + x_k - x_l)^3 - (x_j - x_k + x_l)^3
    + (x_j - x_k - x_l)^3) / 24 (G up to N^3 / 6 + N^2)."""
    coupling = np.asarray(coupling, dtype=float)
    n = coupling.shape[0]
    scale = max(float(np.max(np.abs(coupling))), 1e-300)
    intervals = 2 * n + 1
    shapes = np.sin(np.outer(np.arange(1, intervals), np.arange(1, n + 1)) * math.pi / intervals)
    diagonal = np.array([coupling[i, i, i, i] for i in range(n)])
    weights = (diagonal * 8.0 / (3.0 * intervals))[:, None] * shapes.T
    if np.max(np.abs(_grid_tensor(shapes, weights) - coupling)) <= 1e-13 * scale:
        return _frozen(shapes), _frozen(weights)
    shapes, weights = _polarized(coupling)
    if np.max(np.abs(_grid_tensor(shapes, weights) - coupling)) > 1e-12 * scale:
        raise ParameterError("cubic_coupling", "a tensor not symmetric in its last three indices",
                             "K_ijkl symmetric in j, k, l")
    return _frozen(shapes), _frozen(weights)


def _grid_tensor(shapes: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """The tensor sum_g weights[i, g] shapes[g, j] shapes[g, k] shapes[g, l] of a grid form."""
    return np.einsum("ig,gj,gk,gl->ijkl", weights, shapes, shapes, shapes)


def _polarized(coupling: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    n = coupling.shape[0]
    forms: dict[tuple, int] = {}
    columns: list[np.ndarray] = []

    def add(form, weight):
        key = tuple(form)
        if key not in forms:
            forms[key] = len(columns)
            columns.append(np.zeros(n))
        columns[forms[key]] += weight

    for j, k, m in itertools.combinations_with_replacement(range(n), 3):
        row = coupling[:, j, k, m] * len(set(itertools.permutations((j, k, m))))
        if not np.any(row):
            continue
        if j == k == m:
            add(np.eye(n)[j], row)
            continue
        if j == k or k == m:
            a, b = (j, m) if j == k else (k, j)  # x_a^2 x_b
            e_a, e_b = np.eye(n)[a], np.eye(n)[b]
            add(e_a + e_b, row / 6.0)
            add(e_a - e_b, -row / 6.0)
            add(e_b, -row / 3.0)
            continue
        e_j, e_k, e_m = np.eye(n)[j], np.eye(n)[k], np.eye(n)[m]
        for sign_k, sign_m, weight in ((1, 1, 1), (1, -1, -1), (-1, 1, -1), (-1, -1, 1)):
            add(e_j + sign_k * e_k + sign_m * e_m, weight * row / 24.0)
    shapes = np.array([list(key) for key in forms], dtype=float).reshape(-1, n)
    weights = np.array(columns).T.reshape(n, -1)
    return shapes, weights


def _frozen(array: np.ndarray) -> np.ndarray:
    array = np.ascontiguousarray(array, dtype=float)
    array.setflags(write=False)
    return array


class ModalSystemSolver(BaseSolver):
    """Solver for several coupled modes (a ``ModalSystem``) with the fast memory: one set of
    memory states per mode, the same kernel quadrature for all, the same
    orchestration (segments, checkpoints, escape confirmation, tangents) as one mode.

    States hold arrays (N,) for x, v, p, v0 and (N, K) for the memory; a
    ``HarmonicDrive`` amplitude is the point force F0 (N) at the drive, and
    ``Trajectory.displacement`` is (samples, N), the modal amplitudes U_i (m).
    """

    def __init__(self, system: ModalSystem, options: SolverOptions) -> None:
        if options.memory is not MemoryMethod.FAST:
            raise ParameterError("memory", options.memory.value, "fast (several modes use the fast memory)")
        self.system = system
        super().__init__(system, options)
        self.grid_shapes, self.load_weights = cubic_grid(self.scaled.coupling)
        self._kernel = oscillator_kernels.modes_kernel(system.n_modes, self.grid_shapes.shape[0])

    @property
    def n_modes(self) -> int:
        return self.system.n_modes

    @property
    def natural_frequency(self) -> float:
        """omega_1 (rad/s), the first mode's."""
        return float(self.system.natural_frequencies[0])

    def _signature_parts(self) -> list:
        s = self.scaled
        return [self.system.n_modes, s.damping_ratio.tobytes(), s.stiffness.tobytes(),
                s.coupling.tobytes(), s.fractional.tobytes(), s.drive.tobytes()]

    def initial_state(self, displacement=0.0, velocity=0.0) -> SolverState:
        """Rest, or modal displacements (m) and velocities (m/s), scalars or (N,)."""
        n, s = self.system.n_modes, self.scaled
        x0 = np.broadcast_to(np.asarray(displacement, dtype=float), (n,)) / s.length_scale
        v0 = np.broadcast_to(np.asarray(velocity, dtype=float), (n,)) * s.time_scale / s.length_scale
        for i in range(n):
            check_finite(f"displacement[{i}]", x0[i])
            check_finite(f"velocity[{i}]", v0[i])
        return SolverState(method=MemoryMethod.FAST, time=0.0, phase=0.0, x=x0.copy(), v=v0.copy(),
                           p=v0.copy(), v0=v0.copy(), memory=np.zeros((n, self._soe.size)),
                           step=self.h, signature=self.signature)

    def _working(self, state: SolverState) -> Working:
        n = self.system.n_modes
        return Working(state.x.copy(), state.v.copy(), state.p.copy(), np.zeros(n), np.zeros(n),
                       state.v0, state.memory.copy())

    def _output(self, count: int) -> np.ndarray:
        return np.empty((count, self.system.n_modes))

    @property
    def bead_force_scale(self) -> np.ndarray:
        """N per scaled unit of b_i D^q x_i for each mode: equation i is scaled by m_i omega_1^2 ell."""
        return self.scaled.force_scale * self.system.modal_mass / self.system.modal_mass[0]

    def _kernel_arguments(self, h: float, step: FastStep) -> tuple:
        s = self.scaled
        return (s.drive, h, s.damping_ratio, s.stiffness, self.grid_shapes, self.load_weights,
                s.fractional, step.w_prev, step.w_self, step.history_weight, step.decay, step.phi_prev,
                step.phi_next, self.escape_level)

    def _advance_impl(self, work, force, coefficients, stride, out_x, out_v, tangents):
        return self._kernel(work.x, work.v, work.p, work.dv, work.dp, work.v0, work.memory, force,
                            *coefficients, stride, out_x, out_v, *tangents)


def beam_modal_system(beam_system: BeamSystem, n_modes: int) -> ModalSystem:
    """The first ``n_modes`` sine modes of a ``BeamSystem`` (docs/model.md section 3).

    Damping as ``BeamSystem.modal``: the measured modal damping (``Damping.modal``)
    on every mode when it is given, else Kelvin-Voigt, eta I n^4 pi^4 / (2 L^3) per mode.
    """
    beam, load = beam_system.beam, beam_system.load
    length = beam.length
    n = np.arange(1, n_modes + 1, dtype=float)
    n4pi4 = n**4 * math.pi**4
    if beam_system.damping.modal is not None:
        damping = np.full(n_modes, beam_system.damping.modal)
    else:
        damping = beam_system.damping.kelvin_voigt * beam.second_moment * n4pi4 / (2.0 * length**3)
    return ModalSystem(
        modal_mass=np.full(n_modes, beam.density * beam.area * length / 2.0),
        modal_damping=damping,
        modal_stiffness=(beam.bending_stiffness * n4pi4 + load.linear_stiffness * length**4)
        / (2.0 * length**3),
        cubic_coupling=load.cubic_stiffness * coupling_tensor(n_modes, length),
        fractional_coefficient=load.viscous_coefficient * length / 2.0,
        order=load.order,
        drive_factors=np.sin(n * math.pi * beam_system.drive_position / length),
    )


@dataclass(frozen=True, eq=False)
class ModalProjection:
    """Modal amplitudes U_n -> physical outputs (docs/model.md section 3), from each mode's own
    ``BeamSystem`` factors, so one mode gives exactly the single-mode outputs:

        w(L/2)  = sum_n Phi_n(L/2) U_n
        eps(x)  = -(T_h/2) sum_n (n pi/L)^2 sin(n pi x/L) U_n      (negative when bent upwards)
        F_beads = -sum_n Phi_n(xi) B_n / sum_n Phi_n(xi)^2,        B_n = beta_1 D^q U_n

    F_beads is the point force at the drive whose modal forces come closest (least
    squares over the modes) to the beads' modal forces -B_n; for one mode -B/Phi(xi).
    ``drive_factors``, ``midspan_factors`` (N,) = Phi_n(xi), Phi_n(L/2);
    ``strain_factors`` (gauges, N) in 1/m (strain per metre of U_n)."""

    drive_factors: np.ndarray
    midspan_factors: np.ndarray
    strain_factors: np.ndarray

    def __post_init__(self) -> None:
        # w(L/2) and the strains of U_n in one product (``observe``)
        object.__setattr__(self, "_deflection_and_strains", np.vstack([self.midspan_factors, self.strain_factors]))

    @classmethod
    def of(cls, system: BeamSystem, n_modes: int = 1) -> ModalProjection:
        """One mode: the system's own mode n. Several: modes 1..n_modes (``system.mode`` must be 1)."""
        if n_modes == 1:
            modes = [system]
        elif system.mode != 1:
            raise ParameterError("mode", system.mode, f"1 with modes = {n_modes} (several modes are 1 .. modes)")
        else:
            modes = [replace(system, mode=n) for n in range(1, n_modes + 1)]
        arrays = (np.array([m.drive_factor for m in modes]), np.array([m.midspan_factor for m in modes]),
                  np.array([m.strain_factors() for m in modes]).T.reshape(len(system.gauge_positions),
                                                                           len(modes)))
        for array in arrays:
            array.setflags(write=False)
        return cls(*arrays)

    @property
    def n_modes(self) -> int:
        return int(self.drive_factors.size)

    def observe(self, displacement: float | np.ndarray, velocity: float | np.ndarray) -> list[float]:
        """[w(L/2) (m), its rate (m/s), the strain at each gauge (m/m)] of modal displacements
        U_n (m) and velocities (m/s) in two products, for callers that step in small segments."""
        values = (self._deflection_and_strains @ np.atleast_1d(displacement)).tolist()
        values.insert(1, float(self.midspan_factors @ np.atleast_1d(velocity)))
        return values

    def bead_point_force(self, modal_bead_force: float | np.ndarray) -> float:
        """F_beads (N, positive along the drive) of the beads' modal forces B_n = beta_1 D^q U_n (N)."""
        phi = self.drive_factors
        b = phi * 0.0 + modal_bead_force  # (N,); a scalar is every mode's (np.broadcast_to costs 20 us)
        if self.n_modes == 1:  # written as the single-mode FMU always did (same rounding)
            return float(-b[0] / phi[0])
        return float(-(phi @ b) / (phi @ phi))


class SingleModeSolver:
    """``ModalSystemSolver``'s interface on the scalar kernels of ``Solver``, for N = 1 (the
    fast path inside the solver): fed the point force F0 (N), modal amplitudes as (samples, 1).
    Numbers equal the N-mode solver's with one mode to rounding (4.2e-21 m, 9e-16 of the peak, over
    1 s of a 2 N sine, measured); it runs 1.1 x faster over such a run (1.6 x before the N-mode
    kernel's one-pass Newton), and its short segments cost less to call, which keeps the 20 kHz rig
    in real time."""

    def __init__(self, oscillator: ModalOscillator, drive_factor: float, options: SolverOptions) -> None:
        self.solver = Solver(oscillator, options)
        self.drive_factor = drive_factor
        self.options = options

    @property
    def memory_terms(self) -> int:
        return self.solver.memory_terms

    def initial_state(self) -> SolverState:
        return self.solver.initial_state()

    def displacement(self, state: SolverState) -> np.ndarray:
        """Modal amplitude (1,) of a state (m)."""
        return np.atleast_1d(self.solver.displacement(state))

    def run(self, state: SolverState, duration: float, record_every: int | None = None,
            node_force: np.ndarray | None = None) -> Trajectory:
        """``Solver.run`` on the modal force Phi(xi) F0 of the point force ``node_force`` (N)."""
        trajectory = self.solver.run(state, duration, record_every=record_every,
                                     node_force=node_force * self.drive_factor)
        return replace(trajectory, displacement=trajectory.displacement.reshape(-1, 1))


ModalSolver = ModalSystemSolver | SingleModeSolver


def modal_solver(system: ModalSystem, options: SolverOptions) -> ModalSolver:
    """The solver of an N-mode system, fed the point force (N) and giving modal amplitudes
    (samples, N): ``ModalSystemSolver``, or for one mode the scalar kernels of ``Solver`` on
    the same coefficients (P_1111 = 3L/8 makes the coupling the single mode's gamma_1)."""
    if system.n_modes > 1:
        return ModalSystemSolver(system, options)
    oscillator = ModalOscillator(
        modal_mass=float(system.modal_mass[0]), modal_damping=float(system.modal_damping[0]),
        modal_stiffness=float(system.modal_stiffness[0]), cubic_stiffness=float(system.cubic_coupling[0, 0, 0, 0]),
        fractional_coefficient=system.fractional_coefficient, order=system.order)
    return SingleModeSolver(oscillator, float(system.drive_factors[0]), options)


NODE_FACTOR = 1e-9  # |sin(n pi xi / L)| below this: the drive sits on a node of the mode


def point_force_solver(system: BeamSystem, n_modes: int, options: SolverOptions) -> tuple[BaseSolver, float]:
    """The solver of ``n_modes`` modes of ``system`` and its forcing per newton of point force at
    the drive (the FMU's model). One mode: ``Solver`` on the system's own mode n
    (``BeamSystem.modal()``, n may be > 1), forced by Phi_n(xi) per newton, the drive off the
    mode's nodes. Several: ``ModalSystemSolver`` on modes 1 .. N (``system.mode`` = 1), which
    takes the point force itself (gain 1)."""
    if n_modes > 1:
        if system.mode != 1:
            raise ParameterError("modes", n_modes, f"1 when mode = {system.mode} (modes = N > 1 takes "
                                 "modes 1 .. N; set mode = 1)")
        return ModalSystemSolver(beam_modal_system(system, n_modes), options), 1.0
    if abs(system.drive_factor) < NODE_FACTOR:
        raise ParameterError("drive_position", system.drive_position,
                             f"off the nodes of mode {system.mode} (the drive would not excite it)")
    return Solver(system.modal(), options), system.drive_factor
