"""The fractional solver against closed forms, integer-order limits and its own full-memory reference."""

import math
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from granbeam.fmu_model import (
    HarmonicDrive,
    MemoryMethod,
    ModalOscillator,
    ParameterError,
    RunStatus,
    Solver,
    SolverOptions,
    SolverState,
    get_preset,
)
from granbeam.fmu_model import oscillator_kernels
from granbeam.fmu_model.memory import toeplitz_weights
from granbeam.fmu_model.full_memory import _solve_full

FULL, FAST = MemoryMethod.FULL, MemoryMethod.FAST
ORDERS = [1.01, 1.1, 1.5, 1.9, 1.99]
OMEGA = 0.8
PERIOD = 2 * math.pi / OMEGA


def validation(q):
    return get_preset("validation", q).oscillator


def run(oscillator, step, duration, drive, memory=FAST, tolerance=1e-13, **kwargs):
    solver = Solver(oscillator, SolverOptions(step=step, memory=memory, tolerance=tolerance))
    return solver.run(solver.initial_state(), duration, drive, **kwargs)


@pytest.mark.parametrize("memory", [FULL, FAST])
@pytest.mark.parametrize("q", ORDERS)
def test_second_order_in_the_step(q, memory):
    """Errors at t = 20 against a run 32x finer: halving the step divides them by 4."""
    drive = HarmonicDrive(0.3, OMEGA)
    finals = []
    for h in (0.08, 0.04, 0.02, 0.0025):
        trajectory = run(validation(q), h, 20.0, drive, memory)
        finals.append((trajectory.displacement[-1], trajectory.velocity[-1]))
    finals = np.array(finals)
    errors = np.abs(finals[:-1] - finals[-1]).max(axis=1)
    orders = np.log2(errors[:-1] / errors[1:])
    # the reference's own error is (0.0025/0.02)^2 = 1/64 of the smallest one: orders within 0.1 of 2
    assert np.all(np.abs(orders - 2.0) < 0.1), orders


@pytest.mark.parametrize("q", [1.1, 1.5, 1.9])
def test_fast_memory_error_scales_with_tolerance(q):
    drive = HarmonicDrive(0.35, OMEGA)
    reference = run(validation(q), 0.005, 200.0, drive, FULL)
    for tolerance in (1e-6, 1e-8, 1e-10):
        fast = run(validation(q), 0.005, 200.0, drive, FAST, tolerance=tolerance)
        difference = np.max(np.abs(fast.displacement - reference.displacement))
        # the kernel's relative error e perturbs b I^beta y by at most e b |I^beta |y||,
        # of order e here (b = 0.1, |I^beta y| ~ 1 over the run); measured ratios are 0.002 .. 0.3
        assert difference <= tolerance, (tolerance, difference)


@pytest.mark.parametrize("q", [1.05, 1.5, 1.95])
def test_recursive_fft_history_equals_direct_sum(q):
    """The O(N log^2 N) full method against the plain O(N^2) sum of the same weights."""
    scaled = validation(q).scaled()
    h, n = 0.01, 3000
    weights = toeplitz_weights(2 - q, h, n + 1)
    weights.setflags(write=False)  # as the solver passes them: one compiled signature of the kernel
    force = 0.35 * np.sin(OMEGA * h * np.arange(n + 1))
    results = []
    for recursive in (True, False):
        xs, vs, ys, acc = (np.zeros(n + 1) for _ in range(4))
        args = (0.0, 0.0, xs, vs, ys, acc, weights, force, h)
        if recursive:
            outcome = _solve_full(1, n + 1, 0, *args, scaled, 3.0, None)
        else:
            outcome = oscillator_kernels.run_full_block(1, n + 1, 0, *args, scaled.damping_ratio, scaled.cubic,
                                             scaled.fractional, 3.0)
        assert outcome[0] == oscillator_kernels.STATUS_OK
        results.append(xs)
    assert np.max(np.abs(results[0] - results[1])) < 1e-13


def test_order_one_limit_is_ordinary_damping():
    """q -> 1: b D^q x -> b x', a damped Duffing with damping 2 mu + beta (docs/model.md section 5)."""
    oscillator = validation(1.1)
    scaled = oscillator.scaled()
    damping = 2 * scaled.damping_ratio + scaled.fractional

    def duffing(t, y):
        return [y[1], 0.3 * math.sin(OMEGA * t) - damping * y[1] - y[0] + y[0] ** 3]

    t_end = 20.0
    reference = solve_ivp(duffing, (0, t_end), [0.0, 0.0], method="DOP853", rtol=1e-12, atol=1e-13,
                          dense_output=True)
    errors = []
    for q in (1.01, 1.001):
        trajectory = run(oscillator.with_order(q), 0.002, t_end, HarmonicDrive(0.3, OMEGA))
        errors.append(np.max(np.abs(trajectory.displacement - reference.sol(trajectory.time)[0])))
    # the gap closes linearly in q - 1 (discretisation error ~1e-7 is far below it)
    assert errors[1] < 1e-3
    assert 6.0 < errors[0] / errors[1] < 14.0, errors


@pytest.mark.parametrize("q", [1.2, 1.5, 1.8])
def test_linear_steady_state_amplitude(q):
    """gamma = 0: amplitude A / |1 - Omega^2 + 2 i zeta Omega + b (i Omega)^q| (docs/model.md section 4)."""
    oscillator = ModalOscillator(1.0, 0.4, 1.0, 0.0, 0.1, q)
    scaled = oscillator.scaled()
    trajectory = run(oscillator, 0.01, 400 * PERIOD, HarmonicDrive(0.1, OMEGA))
    t, u = trajectory.time, trajectory.displacement
    window = t > t[-1] - 20 * PERIOD
    basis = np.c_[np.sin(OMEGA * t[window]), np.cos(OMEGA * t[window])]
    coefficients, *_ = np.linalg.lstsq(basis, u[window], rcond=None)
    amplitude = np.hypot(*coefficients)
    response = 1 - OMEGA**2 + 2j * scaled.damping_ratio * OMEGA + scaled.fractional * (1j * OMEGA) ** q
    # O(h^2) discretisation at h = 0.01 measured 6e-6 relative; the algebraic transient is ~1e-7 by t = 400 T
    assert amplitude == pytest.approx(0.1 / abs(response), rel=5e-5)


@pytest.mark.parametrize("memory", [FULL, FAST])
def test_segments_carry_state_exactly(memory, tmp_path):
    oscillator = validation(1.3)
    solver = Solver(oscillator, SolverOptions(step=0.01, memory=memory))
    drive = HarmonicDrive(0.3, OMEGA)
    whole = solver.run(solver.initial_state(), 60.0, drive)
    first = solver.run(solver.initial_state(), 25.0, drive)
    path = tmp_path / "state.npz"
    first.state.save(path)
    second = solver.run(SolverState.load(path), 35.0, drive)
    joined = np.concatenate([first.displacement, second.displacement])
    # only the Newton predictor restarts at the join: differences at rounding level
    assert np.max(np.abs(joined - whole.displacement)) < 1e-12
    assert second.time[-1] == pytest.approx(60.0)
    restored = SolverState.from_bytes(second.state.to_bytes())
    assert np.array_equal(restored.memory, second.state.memory) and restored.x == second.state.x


def test_frequency_change_keeps_phase_continuous():
    oscillator = validation(1.3)
    solver = Solver(oscillator, SolverOptions(step=0.01))
    state = solver.run(solver.initial_state(), 10.0, HarmonicDrive(0.3, 0.8)).state
    assert state.phase == pytest.approx(math.fmod(0.8 * 10.0, 2 * math.pi))
    state = solver.run(state, 5.0, HarmonicDrive(0.3, 1.2)).state
    assert state.phase == pytest.approx(math.fmod(8.0 + 6.0, 2 * math.pi))


def test_incompatible_state_is_refused():
    a = Solver(validation(1.3), SolverOptions(step=0.01))
    b = Solver(validation(1.4), SolverOptions(step=0.01))
    with pytest.raises(ParameterError, match="state"):
        b.run(a.initial_state(), 1.0)


def test_continuation_stays_bounded_where_a_start_from_rest_escapes():
    """docs/model.md section 6 / issue: raising F1 on the running system stays in the well up to
    about 0.455 at q = 1.1, while a start from rest at 0.45 escapes in its transient."""
    oscillator = validation(1.1)
    step = PERIOD / 400
    from_rest = run(oscillator, step, 100 * PERIOD, HarmonicDrive(0.45, OMEGA), tolerance=1e-10)
    assert from_rest.status is RunStatus.ESCAPED and "confirmed" in from_rest.message
    assert 0 < from_rest.t_escape < 100 * PERIOD
    assert np.all(np.isfinite(from_rest.displacement))
    assert np.max(np.abs(from_rest.displacement)) < 3.5  # stopped just past the escape level
    solver = Solver(oscillator, SolverOptions(step=step))
    state = solver.initial_state()
    for amplitude in np.arange(0.30, 0.4551, 0.005):
        trajectory = solver.run(state, 100 * PERIOD, HarmonicDrive(amplitude, OMEGA), record_every=400)
        assert trajectory.status is RunStatus.COMPLETED, amplitude
        state = trajectory.state
    assert np.max(np.abs(trajectory.displacement)) < 1.0


@pytest.mark.parametrize("q", [1.001, 1.999])
def test_extreme_orders_are_bounded_and_converge(q):
    drive = HarmonicDrive(0.3, OMEGA)
    coarse = run(validation(q), 0.02, 100.0, drive)
    fine = run(validation(q), 0.01, 100.0, drive)
    assert coarse.status is RunStatus.COMPLETED and fine.status is RunStatus.COMPLETED
    assert np.max(np.abs(coarse.displacement[1::2] - fine.displacement[3::4])) < 1e-3


def test_large_steps_stay_bounded():
    """Steps up to 0.5 scaled (16 a forcing period): A-stable, bounded, roughly right."""
    drive = HarmonicDrive(0.2, OMEGA)
    fine = run(validation(1.5), 0.005, 200.0, drive)
    for step in (0.1, 0.25, 0.5):
        coarse = run(validation(1.5), step, 200.0, drive)
        assert coarse.status is RunStatus.COMPLETED
        assert np.all(np.isfinite(coarse.displacement))
        late = coarse.time > 100
        amplitude_error = abs(np.abs(coarse.displacement[late]).max() - np.abs(fine.displacement).max())
        # second order: error ~ (step * Omega)^2 / 12 relative = 1.3 % at 0.5
        assert amplitude_error < 0.05 * np.abs(fine.displacement).max(), step


def test_long_horizon_has_a_fixed_memory_size():
    solver = Solver(validation(1.5), SolverOptions(step=0.05))
    state = solver.initial_state()
    size = state.memory.size
    trajectory = solver.run(state, 50_000.0, HarmonicDrive(0.3, OMEGA), record_every=1000)
    assert trajectory.status is RunStatus.COMPLETED and trajectory.steps == 1_000_000
    assert trajectory.state.memory.size == size == solver.memory_terms
    assert np.all(np.isfinite(trajectory.displacement))
    assert np.max(np.abs(trajectory.displacement)) < 1.0


def test_experiment_preset_in_si():
    preset = get_preset("experiment-h45")
    solver = Solver(preset.oscillator, SolverOptions(step=preset.step))
    trajectory = solver.run(solver.initial_state(), 0.05, preset.drive)
    assert trajectory.status is RunStatus.COMPLETED
    saddle = preset.oscillator.saddle_amplitude
    assert saddle == pytest.approx(50e-6, rel=0.02)  # docs/model.md section 4: about 50 um
    peak = np.max(np.abs(trajectory.displacement))
    assert 0 < peak < saddle
    # quasi-static check of the units: far below resonance F1/k sets the scale of U
    assert peak > 0.1 * preset.drive.amplitude / preset.oscillator.modal_stiffness


@pytest.mark.parametrize(
    "field, value, name",
    [("order", 2.0, "order"), ("order", 1.0, "order"), ("modal_mass", 0.0, "modal_mass"),
     ("modal_stiffness", -1.0, "modal_stiffness"), ("fractional_coefficient", math.nan,
                                                     "fractional_coefficient"),
     ("cubic_stiffness", math.inf, "cubic_stiffness")],
)
def test_bad_oscillator_parameters_name_themselves(field, value, name):
    values = dict(modal_mass=1.0, modal_damping=0.4, modal_stiffness=1.0, cubic_stiffness=-1.0,
                  fractional_coefficient=0.1, order=1.5)
    values[field] = value
    with pytest.raises(ParameterError, match=name):
        ModalOscillator(**values)


@pytest.mark.parametrize(
    "options, name",
    [(dict(step=0.0), "step"), (dict(step=0.01, tolerance=1e-20), "tolerance"),
     (dict(step=0.01, memory="exact"), "memory"), (dict(step=0.01, escape_level=0.5), "escape_level")],
)
def test_bad_solver_options_name_themselves(options, name):
    with pytest.raises(ParameterError, match=name):
        SolverOptions(**options)


def test_full_memory_needs_whole_steps():
    solver = Solver(validation(1.5), SolverOptions(step=0.01, memory=FULL))
    with pytest.raises(ParameterError, match="duration"):
        solver.run(solver.initial_state(), 0.015)


def test_second_process_loads_compiled_kernels_from_cache():
    import subprocess
    import sys

    solver = Solver(validation(1.5), SolverOptions(step=0.01))
    solver.run(solver.initial_state(), 1.0, HarmonicDrive(0.3, OMEGA))  # compiles or loads: cache exists
    probe = (
        "from granbeam.fmu_model import *; from granbeam.fmu_model import oscillator_kernels\n"
        "s = Solver(get_preset('validation', 1.5).oscillator, SolverOptions(step=0.01))\n"
        "s.run(s.initial_state(), 1.0, HarmonicDrive(0.3, 0.8))\n"
        "st = [k.stats for k in (oscillator_kernels.run_fast, oscillator_kernels.run_fast_segment)]\n"
        "print(sum(sum(s.cache_hits.values()) for s in st), sum(sum(s.cache_misses.values()) for s in st))\n"
    )
    result = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=300)
    hits, misses = map(int, result.stdout.split())
    assert hits >= 1 and misses == 0, result.stderr


@pytest.mark.parametrize("memory", [FULL, FAST])
def test_sampled_node_force_equals_the_harmonic_drive(memory):
    """node_force: the same sine given as samples at the nodes gives the same run; a bad
    length or a NaN is refused by name."""
    solver = Solver(validation(1.4), SolverOptions(step=0.01, memory=memory))
    drive = HarmonicDrive(0.3, OMEGA)
    harmonic = solver.run(solver.initial_state(), 40.0, drive)
    samples = 0.3 * np.sin(OMEGA * 0.01 * np.arange(4001))
    sampled = solver.run(solver.initial_state(), 40.0, node_force=samples)
    assert np.max(np.abs(sampled.displacement - harmonic.displacement)) < 1e-12
    with pytest.raises(ParameterError, match="node_force"):
        solver.run(solver.initial_state(), 40.0, node_force=samples[:-1])
    with pytest.raises(ParameterError, match="node_force"):
        solver.run(solver.initial_state(), 40.0, node_force=np.full(4001, np.nan))


def test_sampled_force_escape_is_confirmed_on_the_interpolated_force():
    solver = Solver(validation(1.1), SolverOptions(step=PERIOD / 400))
    steps = 100 * 400
    samples = 0.45 * np.sin(OMEGA * solver.options.step * np.arange(steps + 1))
    trajectory = solver.run(solver.initial_state(), steps * solver.options.step, node_force=samples)
    reference = solver.run(solver.initial_state(), steps * solver.options.step,
                           HarmonicDrive(0.45, OMEGA))
    assert trajectory.status is RunStatus.ESCAPED and "confirmed" in trajectory.message
    # the fine run sees the linear interpolant of the samples: a second-order close escape time
    assert trajectory.t_escape == pytest.approx(reference.t_escape, rel=1e-3)


def test_full_memory_escape_is_confirmed_on_the_rebuilt_fast_state():
    """The full method confirms an escape on the fast memory rebuilt from its history
    (memory and momentum at the checkpoint, after 12 000 steps of a first segment):
    the confirmed time equals the fast method's (same fine step, kernel error 1e-10)."""
    times = []
    for memory in (FULL, FAST):
        solver = Solver(validation(1.1), SolverOptions(step=0.005, memory=memory, tolerance=1e-10))
        settled = solver.run(solver.initial_state(), 60.0, HarmonicDrive(0.3, OMEGA))
        escape = solver.run(settled.state, 100.0, HarmonicDrive(0.6, OMEGA))
        assert escape.status is RunStatus.ESCAPED and "confirmed" in escape.message
        times.append(escape.t_escape)
    assert 60.0 < times[0] < 160.0
    assert times[0] == pytest.approx(times[1], rel=1e-6)


def test_short_segments_equal_the_run_loop_bit_for_bit():
    """A segment of one kernel call takes the short path (``oscillator_kernels.SEGMENT``'s compiled entry
    point, the state and trajectory filled without validation); with a progress callback the
    same segments go through the run loop and numba's dispatch. Both give the same numbers, bit
    for bit, with a held force that changes every segment, recorded or not, and a sampled force."""
    solver = Solver(get_preset("experiment-h45").oscillator, SolverOptions(step=1 / 20000 / 20))
    drive = HarmonicDrive(10.0, 2 * math.pi * 350.0)
    states = [solver.initial_state(), solver.initial_state()]
    for k in range(300):
        kwargs = dict(drive=drive, constant_force=3.0 * math.sin(0.05 * k), record_every=None if k % 3 else 2)
        if k % 7 == 0:
            kwargs["node_force"] = 0.5 * np.cos(0.3 * np.arange(21) + k)
        short = solver.run(states[0], 20 * solver.options.step, **kwargs)
        loop = solver.run(states[1], 20 * solver.options.step, progress=lambda steps: None, **kwargs)
        for name in ("time", "displacement", "velocity"):
            assert np.array_equal(getattr(short, name), getattr(loop, name)), (k, name)
        assert short.bead_force == loop.bead_force and short.steps == loop.steps == 20
        for name in ("time", "phase", "x", "v", "p", "v0", "step"):
            assert getattr(short.state, name) == getattr(loop.state, name), (k, name)
        assert np.array_equal(short.state.memory, loop.state.memory)
        states = [short.state, loop.state]


def test_a_state_the_solver_made_is_immutable_and_stays_as_it_was():
    solver = Solver(validation(1.3), SolverOptions(step=0.01))
    first = solver.run(solver.initial_state(), 1.0, HarmonicDrive(0.3, OMEGA)).state
    kept = (first.x, first.v, first.p, first.time, first.memory.copy())
    with pytest.raises(AttributeError):
        first.x = 0.0
    with pytest.raises(ValueError):
        first.memory[0] = 1.0
    later = solver.run(first, 1.0, HarmonicDrive(0.5, OMEGA), record_every=None).state
    assert later.memory is not first.memory and not later.memory.flags.writeable
    assert (first.x, first.v, first.p, first.time) == kept[:4] and np.array_equal(first.memory, kept[4])
    again = solver.run(first, 1.0, HarmonicDrive(0.5, OMEGA), record_every=None).state  # not the last one made
    assert again.x == later.x and np.array_equal(again.memory, later.memory)


def test_a_state_with_a_memory_of_another_shape_is_refused():
    solver = Solver(validation(1.3), SolverOptions(step=0.01))
    state = solver.initial_state()
    for memory in (np.zeros(state.memory.size + 1), np.zeros((1, state.memory.size))):
        wrong = SolverState(method=state.method, time=0.0, phase=0.0, x=0.0, v=0.0, p=0.0, v0=0.0,
                            memory=memory, step=state.step, signature=state.signature)
        with pytest.raises(ParameterError, match="state.*memory of shape"):
            solver.run(wrong, 0.1)


def test_direct_kernel_call_falls_back_to_numba_dispatch():
    """``oscillator_kernels.CompiledEntry`` keeps the dispatcher when the arguments are not of its signature (it
    tries again on the next call), and for good when the dispatcher has no compiled overloads or
    an entry point that disagrees with it (numba's internals changed); the results are the
    dispatcher's."""
    float_sig = (oscillator_kernels.types.float64, oscillator_kernels.types.float64)

    def plain(a, b):
        return a + b

    direct = oscillator_kernels.CompiledEntry(plain, float_sig)
    assert direct.call(1.0, 2.0) == 3.0 and direct.call is plain  # no .overloads: plain for good

    class Disagreeing:
        overloads = {float_sig: SimpleNamespace(entry_point=lambda a, b: a - b)}

        def __call__(self, a, b):
            return a + b

    dispatcher = Disagreeing()
    direct = oscillator_kernels.CompiledEntry(dispatcher, float_sig)
    assert direct.call(1.0, 2.0) == 3.0 and direct.call is dispatcher

    @oscillator_kernels.njit
    def add(a, b):
        return a + b

    direct = oscillator_kernels.CompiledEntry(add, float_sig)
    assert direct.call(1, 2) == 3 and direct.call == direct._first  # compiled for ints only: retried
    assert direct.call(1.0, 2.5) == 3.5 and direct.call != direct._first
    assert direct.call(1, 2) == 3.0  # the float64 overload, converting other scalars to its types
    if all(hasattr(compiled, "entry_point") for compiled in add.overloads.values()):
        assert direct.call is not add  # this numba has the entry point: dispatch is skipped


@pytest.mark.parametrize("force", [math.nan, math.inf, "1.0 N", None])
def test_bad_held_force_names_itself(force):
    solver = Solver(validation(1.3), SolverOptions(step=0.01))
    state = solver.run(solver.initial_state(), 0.1, constant_force=0.2).state
    with pytest.raises(ParameterError, match="constant_force"):
        solver.run(state, 0.1, constant_force=force)
    same = solver.run(state, 0.1, constant_force=np.float64(0.2))  # not a float: converted, as 0.2
    assert same.state.x == solver.run(state, 0.1, constant_force=0.2).state.x


def test_escape_message_names_the_refinement_used_and_the_one_asked_for():
    """The confirmation runs at step / r with r = escape_refinement, fewer when the run's step is
    shorter than escape_refinement memory lags (r = floor(h / min_lag)): a segment of 0.7 steps
    (h = 0.0035 against min_lag = 0.005 / 4) confirms at step / 2, and says which it asked for."""
    solver = Solver(validation(1.1), SolverOptions(step=0.005, escape_refinement=4))
    full = solver.run(solver.initial_state(), 100.0, HarmonicDrive(0.6, OMEGA))
    assert full.status is RunStatus.ESCAPED
    assert full.message == ("escape confirmed with step / 4: escape_refinement 4, at most the step over "
                            "the memory kernel's minimum lag")
    state = solver.initial_state()
    for _ in range(100_000):
        short = solver.run(state, 0.0035, HarmonicDrive(0.6, OMEGA))
        if short.status is not RunStatus.COMPLETED:
            break
        state = short.state
    assert short.status is RunStatus.ESCAPED
    assert short.message.startswith("escape confirmed with step / 2: escape_refinement 4")
