"""The native beam model (fmu_model/fmu/native/beam_*.c) against the Python solver it mirrors.

The C sources are compiled with the system compiler into tmp_path and driven through
ctypes, one ``gb_do_step`` per communication step, beside the Python reference: one
``Solver.run`` per step with the drive held (``granbeam.fmu_model.fmu.fmu_computation.FmuComputation``, what the
pythonfmu FMU does). The two are the same algorithm with different rounding (numba's
fastmath sums, numpy's exp), so the outputs agree to rounding times the trajectory's
sensitivity: 1e-10 of each output's peak holds along stable orbits, as on the route to
chaos below, not inside chaos.
"""

from __future__ import annotations

import ctypes
import math
import shutil
import subprocess
import tomllib
from pathlib import Path

import numpy as np
import pytest

from granbeam.fmu_model.errors import ParameterError
from granbeam.fmu_model.fmu.interface import OUTPUTS, VARIABLES, Kind, Role, start_values
from granbeam.fmu_model.fmu.fmu_computation import NO_RECORDING, FmuComputation
from granbeam.fmu_model.fmu.validation import check_value
from granbeam.fmu_model.memory import sum_of_exponentials
from granbeam.fmu_model.presets import experiment_h45
from granbeam.fmu_model.solver import RunStatus

ROOT = Path(__file__).resolve().parents[1]
NATIVE = ROOT / "fmu_model" / "fmu" / "native"
SCENE = ROOT / "shaker_bridge" / "default_scene.toml"
SOURCES = sorted(NATIVE.glob("beam_*.c"))
CC = shutil.which("cc") or shutil.which("gcc")
VR = {v.name: i for i, v in enumerate(VARIABLES)}
REAL_OUTPUTS = tuple(name for name in OUTPUTS if VARIABLES[VR[name]].kind is Kind.REAL)
EQUALITY = 1e-10  # of each output's peak (the bound)

GB_OK, GB_WARNING, GB_DISCARD, GB_ERROR, GB_ESCAPED, GB_STEP_TOO_LARGE = range(6)
LOG = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_char_p)

pytestmark = pytest.mark.skipif(CC is None, reason="no C compiler")


class Soe(ctypes.Structure):
    """struct gb_soe of beam_internal.h."""

    _fields_ = [("size", ctypes.c_int), ("beta", ctypes.c_double), ("min_lag", ctypes.c_double),
                ("horizon", ctypes.c_double), ("tolerance", ctypes.c_double),
                ("exponents", ctypes.POINTER(ctypes.c_double)), ("weights", ctypes.POINTER(ctypes.c_double))]


def compile_library(out: Path, flags=("-O2",)) -> Path:
    subprocess.run([CC, "-std=c99", *flags, "-Wall", "-Wextra", "-pedantic", "-Werror", "-fPIC", "-shared",
                    "-o", str(out), *map(str, SOURCES), "-lm"], check=True)
    return out


def load(path: Path) -> ctypes.CDLL:
    lib = ctypes.CDLL(str(path))
    p, u, d, i = ctypes.c_void_p, ctypes.c_uint, ctypes.c_double, ctypes.c_int
    signatures = {
        "gb_create": (p, [LOG, p]), "gb_free": (None, [p]), "gb_reset": (None, [p]),
        "gb_last_message": (ctypes.c_char_p, [p]), "gb_variable_name": (ctypes.c_char_p, [u]),
        "gb_variable_kind": (i, [u]),
        "gb_set_real": (i, [p, u, d]), "gb_set_integer": (i, [p, u, i]), "gb_set_boolean": (i, [p, u, i]),
        "gb_get_real": (i, [p, u, ctypes.POINTER(d)]), "gb_get_integer": (i, [p, u, ctypes.POINTER(i)]),
        "gb_get_boolean": (i, [p, u, ctypes.POINTER(i)]),
        "gb_setup_experiment": (i, [p, d]), "gb_initialize": (i, [p]), "gb_initialized": (i, [p]),
        "gb_do_step": (i, [p, d, d]), "gb_time": (d, [p]), "gb_stopped": (i, [p]),
        "gb_get_state": (i, [p, ctypes.POINTER(p)]), "gb_set_state": (i, [p, p]), "gb_state_free": (None, [p]),
        "gb_serialized_size": (ctypes.c_size_t, [p]),
        "gb_serialize": (i, [p, p, ctypes.c_char_p, ctypes.c_size_t]),
        "gb_deserialize": (i, [p, ctypes.c_char_p, ctypes.c_size_t, ctypes.POINTER(p)]),
        "gb_soe_build": (i, [ctypes.POINTER(Soe), d, d, d, d, ctypes.c_char_p, ctypes.c_size_t]),
        "gb_soe_free": (None, [ctypes.POINTER(Soe)]),
    }
    for name, (restype, argtypes) in signatures.items():
        function = getattr(lib, name)
        function.restype, function.argtypes = restype, argtypes
    return lib


@pytest.fixture(scope="module")
def lib(tmp_path_factory):
    return load(compile_library(tmp_path_factory.mktemp("native") / "libbeam.so"))


class NativeBeam:
    """One gb_model through ctypes; ``messages`` collects (status, category, message)."""

    def __init__(self, lib, values: dict | None = None):
        self.lib = lib
        self.messages: list[tuple[int, str, str]] = []
        self._callback = LOG(lambda user, status, category, message:
                             self.messages.append((status, category.decode(), message.decode())))
        self.model = lib.gb_create(self._callback, None)
        assert self.model
        for name, value in (values or {}).items():
            if VARIABLES[VR[name]].role in (Role.FIXED, Role.TUNABLE, Role.INPUT):
                assert self.set(name, value) == GB_OK, self.messages[-1]

    def set(self, name: str, value) -> int:
        kind = VARIABLES[VR[name]].kind
        setter = {Kind.REAL: self.lib.gb_set_real, Kind.INTEGER: self.lib.gb_set_integer,
                  Kind.BOOLEAN: self.lib.gb_set_boolean}[kind]
        return setter(self.model, VR[name], value)

    def get(self, name: str):
        kind = VARIABLES[VR[name]].kind
        box = ctypes.c_double() if kind is Kind.REAL else ctypes.c_int()
        getter = {Kind.REAL: self.lib.gb_get_real, Kind.INTEGER: self.lib.gb_get_integer,
                  Kind.BOOLEAN: self.lib.gb_get_boolean}[kind]
        assert getter(self.model, VR[name], ctypes.byref(box)) == GB_OK
        return bool(box.value) if kind is Kind.BOOLEAN else box.value

    def initialize(self) -> int:
        return self.lib.gb_initialize(self.model)

    def step(self, t: float, dt: float) -> int:
        return self.lib.gb_do_step(self.model, t, dt)

    def outputs(self) -> list[float]:
        return [self.get(name) for name in REAL_OUTPUTS]

    @property
    def message(self) -> str:
        return self.lib.gb_last_message(self.model).decode()

    def get_state(self, state=None) -> ctypes.c_void_p:
        handle = ctypes.c_void_p(state)
        assert self.lib.gb_get_state(self.model, ctypes.byref(handle)) == GB_OK
        return handle.value

    def serialize(self, state) -> bytes:
        size = self.lib.gb_serialized_size(state)
        buffer = ctypes.create_string_buffer(size)
        assert self.lib.gb_serialize(self.model, state, buffer, size) == GB_OK
        return buffer.raw

    def deserialize(self, data: bytes):
        handle = ctypes.c_void_p()
        status = self.lib.gb_deserialize(self.model, data, len(data), ctypes.byref(handle))
        return status, handle.value

    def close(self) -> None:
        self.lib.gb_free(self.model)
        self.model = None


class PythonBeam:
    """The reference: what the pythonfmu slave's doStep does, one Solver.run a step."""

    def __init__(self, values: dict):
        self.values = dict(values)
        self.model = FmuComputation.from_values(self.values)
        self.state = self.model.solver.initial_state()
        self.status = RunStatus.COMPLETED

    def step(self, dt: float) -> list[float]:
        model = self.model
        trajectory = model.solver.run(self.state, dt,
                                      drive=model.drive(self.values["source.F0"], self.values["source.frequency"]),
                                      constant_force=model.held_force(self.values["F_d"]), record_every=NO_RECORDING)
        self.status = trajectory.status
        if trajectory.status is not RunStatus.STEP_TOO_LARGE:
            self.state = trajectory.state
            self.outputs = model.outputs(trajectory.state, trajectory.bead_force)
        return [self.outputs[name] for name in REAL_OUTPUTS]


def scene_values(q: float, modes: int) -> dict:
    """FMU values of the default scene's beam at order q (granbeam.shaker_bridge.scene_beam.plant_model,
    fmu_plant._parameters): the preset's mass, stiffness and saddle, the scene's scaled damping
    zeta and bead coefficient b, c = 2 zeta m omega_0, beta_0 = 2 b m omega_0^(2-q) / L."""
    scene = tomllib.loads(SCENE.read_text())
    plant = scene["plant"]
    system = experiment_h45().beam_system.with_order(q)
    oscillator = system.modal()
    m, omega0 = oscillator.modal_mass, oscillator.natural_frequency
    values = start_values()
    values.update({"load.order": q, "modes": modes, "damping.modal": 2.0 * plant["damping_ratio"] * m * omega0,
                   "load.viscous_coefficient": 2.0 * plant["fractional"] * m * omega0 ** (2.0 - q)
                   / system.beam.length,
                   "solver.internal_step": plant["step"], "solver.tolerance": plant["tolerance"],
                   "source.frequency": scene["program"]["frequency"],
                   "source.F0": 0.0})  # the rig's FMU plant drives through F_d alone (fmu_plant)
    return values


def deviations(got: np.ndarray, ref: np.ndarray) -> dict[str, float]:
    """max |got - ref| / max |ref| of each output."""
    peak = np.max(np.abs(ref), axis=0)
    worst = np.max(np.abs(got - ref), axis=0) / np.where(peak > 0.0, peak, 1.0)
    return dict(zip(REAL_OUTPUTS, worst.tolist()))


def run_both(lib, values: dict, dt: float, inputs: list[dict], stop_at_escape: bool = True):
    """Step the native model and the reference through ``inputs`` (values set before each
    step); returns (native rows, reference rows, native statuses, reference)."""
    native, reference = NativeBeam(lib, values), PythonBeam(values)
    assert native.initialize() == GB_OK, native.messages
    got, ref, statuses = [], [], []
    t = 0.0
    try:
        for step_inputs in inputs:
            for name, value in step_inputs.items():
                assert native.set(name, value) == GB_OK
                reference.values[name] = value
            statuses.append(native.step(t, dt))
            ref.append(reference.step(dt))
            got.append(native.outputs())
            t += dt
            if reference.status is not RunStatus.COMPLETED and stop_at_escape:
                break
        escaped = native.get("escaped")
    finally:
        native.close()
    return np.array(got), np.array(ref), statuses, reference, escaped


# -- the variable table ------------------------------------------------------------------


def test_variable_table_and_start_values_are_interface_py(lib):
    native = NativeBeam(lib)
    try:
        assert lib.gb_variable_name(len(VARIABLES)) is None
        for i, variable in enumerate(VARIABLES):
            assert lib.gb_variable_name(i).decode() == variable.name
            assert lib.gb_variable_kind(i) == {Kind.REAL: 0, Kind.INTEGER: 1, Kind.BOOLEAN: 2}[variable.kind]
            if variable.start is not None:
                assert native.get(variable.name) == variable.start, variable.name
        values = start_values()
        assert native.get("solver.min_step") == values["solver.internal_step"] / values["solver.escape_refinement"]
    finally:
        native.close()


# -- the memory kernel: same nodes, same refinement ----------------------------------------


@pytest.mark.parametrize("beta, min_lag, horizon, tolerance", [
    (0.95, 0.005 / 4, 0.005 * 1e8, 1e-10),      # q = 1.05, the FMU's defaults in scaled time
    (0.507, 0.005 / 4, 0.005 * 1e8, 1e-10),     # q = 1.493 (experiment-h45)
    (0.05, 0.001, 0.001 * 1e6, 1e-6),           # q = 1.95, a short horizon, loose tolerance
    (0.5, 1e-4, 1e-4 * 1e15, 1e-14),            # the tightest tolerance over the longest horizon
])
def test_sum_of_exponentials_is_memory_py_to_rounding(lib, beta, min_lag, horizon, tolerance):
    reference = sum_of_exponentials(beta, min_lag, horizon, tolerance)
    soe = Soe()
    message = ctypes.create_string_buffer(512)
    assert lib.gb_soe_build(ctypes.byref(soe), beta, min_lag, horizon, tolerance, message, 512) == 0, message.value
    try:
        assert soe.size == reference.size  # the same refinement of the node spacing was accepted
        exponents = np.ctypeslib.as_array(soe.exponents, (soe.size,))
        weights = np.ctypeslib.as_array(soe.weights, (soe.size,))
        np.testing.assert_allclose(exponents, reference.exponents, rtol=1e-13, atol=0.0)
        np.testing.assert_allclose(weights, reference.weights, rtol=1e-13, atol=0.0)
    finally:
        lib.gb_soe_free(ctypes.byref(soe))


# -- equality with the Python solver ----------------------------------------------------------

ROUTE_COMMUNICATION_STEP = 5e-4  # s: 2 kHz, 200 internal steps a segment
ROUTE_LEVELS = 3  # period-1, symmetry broken, period-2 (the scene's 4th and 5th levels are period-4 and chaos)
ROUTE_RAMP = 0.3  # of each hold: the amplitude goes linearly from the last level to the next
# F_d (N) over the program: a static force and a subharmonic (f/2) one. Each makes a
# bifurcation imperfect, so the orbit takes a branch for a reason larger than rounding: the
# static force picks the upper branch at symmetry breaking, the subharmonic the phase of the
# period-2 orbit at period doubling. Without them the branch grows from the asymmetry and
# aperiodicity that rounding leaves, and so do the rounding differences: to 2e-10 and 8e-11
# of peak; with them they stay near 1e-12.
ROUTE_BIAS = 0.005
ROUTE_SUBHARMONIC = 0.005
# the scene's levels (made for q = 1.1, one mode) scaled to each order's thresholds, found by
# continuation in 0.004 steps of A = F0 / 16.77 N (one mode: q = 1.05 breaks symmetry at
# A ~ 0.42 and doubles at 0.448, q = 1.5 at 0.42 and 0.444, q = 1.95 at 0.39 and 0.420;
# three modes double a little earlier); (q, modes) -> factor
ROUTE_SCALE = {(1.05, 1): 0.995, (1.5, 1): 0.99, (1.95, 1): 0.933,
               (1.05, 3): 0.975, (1.5, 3): 0.972, (1.95, 3): 0.92}


def route_program(q: float, modes: int, dt: float) -> tuple[list[dict], list[int]]:
    """source.F0 and F_d (N) of each communication step, and the step each level ends: the
    route-to-chaos program of the default scene (V at the generator x the exciter's N/V), its first
    levels reached by ramps, so the orbit follows the stable branch instead of a transient at the
    saddle; F_d the bias and subharmonic above, at each step's midpoint."""
    scene = tomllib.loads(SCENE.read_text())
    program, gain = scene["program"], scene["exciter"]["force_constant"]
    amplitudes, ends, last = [], [], 0.0
    for amplitude, hold in list(zip(program["amplitudes"], program["holds"]))[:ROUTE_LEVELS]:
        target = amplitude * gain * ROUTE_SCALE[q, modes]
        count = round(hold / dt)
        ramp = int(ROUTE_RAMP * count)
        amplitudes += [last + (target - last) * (k + 1) / ramp for k in range(ramp)] + [target] * (count - ramp)
        ends.append(len(amplitudes))
        last = target
    half = math.pi * program["frequency"] * dt
    steps = [{"source.F0": a, "F_d": ROUTE_BIAS + ROUTE_SUBHARMONIC * math.sin(half * (k + 0.5))}
             for k, a in enumerate(amplitudes)]
    return steps, ends


def regime(reference: PythonBeam, periods: int = 24) -> tuple[float, int]:
    """(mean of x, period) of the reference's orbit now, from a copy of its state run on for
    ``periods`` forcing periods with F_d = the bias, sampled at every internal step, judged on
    the last half (x = modal amplitude / saddle)."""
    model = reference.model
    frequency = reference.values["source.frequency"]
    trajectory = model.solver.run(reference.state, periods / frequency,
                                  drive=model.drive(reference.values["source.F0"], frequency),
                                  constant_force=model.held_force(ROUTE_BIAS), record_every=1)
    x = np.atleast_2d(trajectory.displacement.T).T[:, 0] / model.solver.scaled.length_scale
    per = x.size // periods
    maxima = np.array([x[i * per:(i + 1) * per].max() for i in range(periods // 2, periods)])
    period = next((p for p in (1, 2, 4) if np.max(np.abs(maxima[p:] - maxima[:-p])) < 2e-3), 0)
    return float(x[x.size // 2:].mean()), period


@pytest.mark.parametrize("modes", [1, 3])
@pytest.mark.parametrize("q", [1.05, 1.5, 1.95])
def test_route_to_period_doubling_equals_python_solver(lib, q, modes):
    values = scene_values(q, modes)
    program, ends = route_program(q, modes, ROUTE_COMMUNICATION_STEP)
    native, reference = NativeBeam(lib, values), PythonBeam(values)
    assert native.initialize() == GB_OK, native.messages
    got, ref, regimes = [], [], []
    t = 0.0
    try:
        for k, inputs in enumerate(program):
            for name, value in inputs.items():
                assert native.set(name, value) == GB_OK
                reference.values[name] = value
            assert native.step(t, ROUTE_COMMUNICATION_STEP) == GB_OK, native.messages[-1:]
            ref.append(reference.step(ROUTE_COMMUNICATION_STEP))
            assert reference.status is RunStatus.COMPLETED
            got.append(native.outputs())
            t += ROUTE_COMMUNICATION_STEP
            if k + 1 in ends:
                regimes.append(regime(reference))
    finally:
        native.close()
    (mean_1, period_1), (mean_2, period_2), (mean_3, period_3) = regimes
    # the drive crosses symmetry breaking (the mean of x: the bias's offset, then the upper
    # branch) and period doubling
    assert abs(mean_1) < 0.02 and period_1 == 1
    assert mean_2 > 0.1 and period_2 == 1
    assert mean_3 > 0.1 and period_3 == 2
    worst = deviations(np.array(got), np.array(ref))
    print(f"route q = {q}, modes = {modes}: {len(got)} steps, largest deviation {max(worst.values()):.2e} of peak "
          f"({max(worst, key=worst.get)})")  # shown with pytest -s
    assert max(worst.values()) < EQUALITY, worst


def rig_force(steps: int, dt: float, amplitude: float, frequency: float) -> list[float]:
    """F_d of each step as the rig's FMU plant holds it: the mean of the sine's samples at the
    step's ends, its amplitude ramped from 0 over the first half."""
    t = np.arange(steps + 1) * dt
    envelope = np.minimum(1.0, t / (0.5 * steps * dt))
    force = amplitude * envelope * np.sin(2.0 * math.pi * frequency * t)
    return list(0.5 * (force[:-1] + force[1:]))


@pytest.mark.parametrize("modes", [1, 3])
def test_held_input_at_20_khz_equals_python_solver(lib, modes):
    values = scene_values(1.5, modes)
    dt = 5e-5  # the scene's DAQ interval: 20 internal steps a segment
    forces = rig_force(2000, dt, 6.0, values["source.frequency"])
    got, ref, statuses, _, _ = run_both(lib, values, dt, [{"F_d": f} for f in forces])
    assert statuses == [GB_OK] * len(forces)
    worst = deviations(got, ref)
    print(f"held F_d at 20 kHz, modes = {modes}: largest deviation {max(worst.values()):.2e} of peak")
    assert max(worst.values()) < EQUALITY, worst


@pytest.mark.parametrize("refinement", [4, 2])  # 2: too few for the shrunk step, not confirmed
@pytest.mark.parametrize("modes", [1, 3])
def test_escape_is_the_python_escape(lib, modes, refinement):
    values = {**start_values(), "modes": modes, "source.F0": 20.0, "solver.escape_refinement": refinement}
    dt = 5e-5
    native, reference = NativeBeam(lib, values), PythonBeam(values)
    assert native.initialize() == GB_OK
    got, ref, t = [], [], 0.0
    try:
        for _ in range(200):
            status = native.step(t, dt)
            model = reference.model
            trajectory = model.solver.run(reference.state, dt, drive=model.drive(20.0, values["source.frequency"]),
                                          record_every=NO_RECORDING)
            reference.state = trajectory.state
            ref.append([model.outputs(trajectory.state, trajectory.bead_force)[n] for n in REAL_OUTPUTS])
            got.append(native.outputs())
            t += dt
            if trajectory.status is not RunStatus.COMPLETED:
                break
            assert status == GB_OK
        assert trajectory.status is RunStatus.ESCAPED and status == GB_ESCAPED
        assert native.get("escaped") is True and lib.gb_stopped(native.model) == 1
        assert native.messages[-1][:2] == (GB_DISCARD, "logStatusDiscard")
        t_escape = f"{trajectory.t_escape:.9g}"
        assert native.messages[-1][2] == (f"the beam escaped from the potential well at t = {t_escape} s "
                                          f"({trajectory.message})")
        assert lib.gb_time(native.model) == pytest.approx(t)
        worst = deviations(np.array(got), np.array(ref))
        assert max(worst.values()) < EQUALITY, worst  # the escaped state's outputs too
        before = native.outputs()
        assert native.step(t, dt) == GB_DISCARD  # the run stays stopped
        assert "refused" in native.message and native.outputs() == before
    finally:
        native.close()


def test_refused_steps_change_nothing(lib):
    values = {**start_values(), "source.F0": 5.0}
    dt = 5e-5
    native, reference = NativeBeam(lib, values), PythonBeam(values)
    assert native.initialize() == GB_OK
    try:
        min_step = native.get("solver.min_step")
        assert min_step == values["solver.internal_step"] / values["solver.escape_refinement"]
        assert native.step(0.0, dt) == GB_OK
        reference.step(dt)
        state = native.outputs()
        assert native.step(dt, 0.5 * min_step) == GB_DISCARD
        assert native.message.startswith(f"doStep at t = {dt!r}: communicationStepSize = {0.5 * min_step!r} is "
                                         f"out of range: allowed >= solver.min_step = {min_step:.6g} s")
        assert native.step(3 * dt, dt) == GB_DISCARD
        assert "currentCommunicationPoint = 0.00015" in native.message and "the FMU's time 5e-05" in native.message
        assert native.step(dt, math.nan) == GB_DISCARD
        assert native.outputs() == state and lib.gb_time(native.model) == dt
        assert native.step(dt, min_step) == GB_OK  # the smallest step is taken
        got = native.outputs()
        ref = reference.step(min_step)
        assert max(deviations(np.array([got]), np.array([ref])).values()) < 1e-12
    finally:
        native.close()


def test_rolled_back_and_serialized_states_redo_steps_bit_for_bit(lib):
    values = {**scene_values(1.5, 3), "source.F0": 6.0}
    dt = 5e-5
    first, second = NativeBeam(lib, values), NativeBeam(lib)  # the second keeps the start values
    assert first.initialize() == GB_OK
    state = restored = None
    try:
        t = 0.0
        for _ in range(50):
            assert first.step(t, dt) == GB_OK
            t += dt
        state = first.get_state()
        saved_time = t
        redo = []
        for _ in range(30):
            assert first.step(t, dt) == GB_OK
            redo.append(first.outputs())
            t += dt
        assert lib.gb_set_state(first.model, state) == GB_OK
        assert lib.gb_time(first.model) == saved_time
        again = []
        for k in range(30):
            assert first.step(saved_time + k * dt, dt) == GB_OK
            again.append(first.outputs())
        assert again == redo  # bit for bit
        data = first.serialize(state)
        assert first.serialize(state) == data
        status, restored = second.deserialize(data)
        assert status == GB_OK, second.messages
        assert lib.gb_set_state(second.model, restored) == GB_OK
        assert second.get("modes") == 3 and second.get("source.F0") == 6.0
        elsewhere = []
        for k in range(30):
            assert second.step(saved_time + k * dt, dt) == GB_OK
            elsewhere.append(second.outputs())
        assert elsewhere == redo
        # a state copied over an existing one
        assert first.get_state(state) == state
    finally:
        lib.gb_state_free(state)
        lib.gb_state_free(restored)
        first.close()
        second.close()


def _fnv(data: bytes) -> bytes:
    value = 1469598103934665603
    for byte in data:
        value = ((value ^ byte) * 1099511628211) % 2**64
    return value.to_bytes(8, "little")


def _resealed(data: bytes, offset: int, replacement: bytes) -> bytes:
    body = data[:offset] + replacement + data[offset + len(replacement):-8]
    return body + _fnv(body)


def test_damaged_foreign_or_other_version_bytes_are_refused(lib):
    native = NativeBeam(lib, {**start_values(), "source.F0": 5.0})
    assert native.initialize() == GB_OK
    state = native.get_state()
    try:
        data = native.serialize(state)
        assert _resealed(data, 0, b"") == data  # the layout: checksum = fnv-1a 64 of the rest
        values_at = 8 + 4 * 7 + 8
        tolerance_at = values_at + 8 * VR["solver.tolerance"]
        cases = {
            "damaged": data[:100] + bytes([data[100] ^ 1]) + data[101:],
            "truncated": data[:-9],
            "version": _resealed(data, 8, (2).to_bytes(4, "little")),
            # the parameters rebuild another memory than the one the state holds
            "parameters": _resealed(data, tolerance_at, np.float64(1e-6).tobytes()),
        }
        for case, bytes_ in cases.items():
            status, handle = native.deserialize(bytes_)
            assert status == GB_ERROR and handle is None, case
            assert native.message.startswith("FMU state = "), native.message
        assert "solver" in native.message and "memory these parameters build" in native.message
        assert native.step(0.0, 5e-5) == GB_OK  # the instance goes on
    finally:
        lib.gb_state_free(state)
        native.close()


BAD_VALUES = [("beam.length", -0.2), ("beam.width", 0.0), ("beam.density", math.nan),
              ("load.order", 2.0), ("load.order", 1.0), ("load.linear_stiffness", -1.0),
              ("load.cubic_stiffness", math.inf), ("load.viscous_coefficient", -47.0), ("damping.modal", -1.0),
              ("damping.kelvin_voigt", -1e-3), ("mode", 0), ("modes", 6), ("modes", 0), ("drive_position", -0.1),
              ("gauge_positions[2]", -1e-3), ("solver.internal_step", 0.0), ("solver.tolerance", 1e-16),
              ("solver.tolerance", 0.1), ("solver.escape_refinement", 65), ("solver.escape_refinement", 0),
              ("solver.memory_horizon_steps", 5.0), ("source.F0", -1.0), ("source.frequency", -350.0),
              ("F_d", math.nan)]


@pytest.mark.parametrize("name, value", BAD_VALUES)
def test_bad_value_is_refused_with_the_python_message(lib, name, value):
    native = NativeBeam(lib)
    try:
        before = native.get(name)
        assert native.set(name, value) == GB_ERROR
        with pytest.raises(ParameterError) as python:
            check_value(name, value, start_values())
        assert native.message == str(python.value)
        assert native.messages[-1][:2] == (GB_ERROR, "logStatusError")
        assert native.get(name) == before
        assert native.initialize() == GB_OK  # the instance goes on
    finally:
        native.close()


def test_modeldescription_bounds_are_the_model_ranges(lib):
    """Every min/max of the interface (the modelDescription's, inclusive as in FMI) is the range
    the C model and the Python check take: the bound is accepted, the next double outside it is
    refused by both. Open bounds (1 < q < 2, > 0) are the nearest doubles inside them, so the
    C's strict comparisons and the XML's inclusive ones agree to the last bit."""
    lib.gb_check_real.restype, lib.gb_check_real.argtypes = ctypes.c_int, [ctypes.c_void_p, ctypes.c_uint,
                                                                           ctypes.c_double]
    lib.gb_check_integer.restype, lib.gb_check_integer.argtypes = ctypes.c_int, [ctypes.c_void_p, ctypes.c_uint,
                                                                                 ctypes.c_int]
    native = NativeBeam(lib)
    bounded = [v for v in VARIABLES if v.minimum is not None or v.maximum is not None]
    try:
        assert {v.name for v in bounded} >= {"load.order", "beam.length", "source.frequency", "modes"}
        for variable in bounded:
            check = lib.gb_check_real if variable.kind is Kind.REAL else lib.gb_check_integer
            for bound, outward in ((variable.minimum, -math.inf), (variable.maximum, math.inf)):
                if bound is None:
                    continue
                if variable.kind is Kind.REAL:
                    outside = math.nextafter(bound, outward)
                else:
                    outside = bound + (1 if outward > 0 else -1)
                assert check(native.model, VR[variable.name], bound) == GB_OK, (variable.name, bound)
                check_value(variable.name, bound, start_values())
                assert check(native.model, VR[variable.name], outside) == GB_ERROR, (variable.name, outside)
                with pytest.raises(ParameterError):
                    check_value(variable.name, outside, start_values())
        unbounded = {v.name for v in VARIABLES if v.role in (Role.FIXED, Role.TUNABLE) and v.kind is Kind.REAL
                     and v.minimum is None and v.maximum is None}
        assert unbounded == {"load.cubic_stiffness"}  # any finite value (softening or hardening)
        assert native.get("beam.length") == 0.22  # a check writes nothing
    finally:
        native.close()


def test_read_only_fixed_and_mistyped_variables_are_refused(lib):
    native = NativeBeam(lib)
    try:
        assert native.set("midspan.deflection", 1.0) == GB_ERROR
        assert "midspan.deflection = 1.0 is out of range: allowed nothing" in native.message
        assert native.set("solver.min_step", 1e-6) == GB_ERROR
        assert lib.gb_set_integer(native.model, VR["beam.length"], 1) == GB_ERROR
        assert "valueReference = 0" in native.message and "Integer" in native.message
        assert lib.gb_set_real(native.model, len(VARIABLES), 1.0) == GB_ERROR
        assert native.initialize() == GB_OK
        assert native.set("load.order", 1.2) == GB_ERROR
        assert native.message == ("load.order = 1.2 is out of range: allowed the value set before initialization "
                                  "(1.493); fixed parameters change only with fmi2Reset")
        assert native.set("source.F0", 2.0) == GB_OK and native.set("F_d", -1.0) == GB_OK  # tunable, input
    finally:
        native.close()


@pytest.mark.parametrize("changes", [
    {"drive_position": 0.3}, {"gauge_positions[3]": 0.25}, {"mode": 2, "modes": 3},
    {"mode": 2},  # the drive at midspan sits on the node of mode 2
])
def test_initialization_errors_are_the_python_ones_and_can_be_corrected(lib, changes):
    native = NativeBeam(lib, changes)
    try:
        assert native.initialize() == GB_ERROR
        with pytest.raises(ParameterError) as python:
            FmuComputation.from_values({**start_values(), **changes})
        assert native.message == str(python.value)
        assert lib.gb_initialized(native.model) == 0
        for name in changes:
            assert native.set(name, start_values()[name]) == GB_OK
        assert native.initialize() == GB_OK
    finally:
        native.close()


def test_two_instances_are_independent_and_reset_starts_again(lib):
    dt = 5e-5
    a_values = {**start_values(), "source.F0": 5.0}
    b_values = {**scene_values(1.95, 3), "source.F0": 3.0}

    def alone(values):
        got, _, _, _, _ = run_both(lib, values, dt, [{}] * 40)
        return got.tolist()

    a, b = NativeBeam(lib, a_values), NativeBeam(lib, b_values)
    try:
        assert a.initialize() == GB_OK and b.initialize() == GB_OK
        rows_a, rows_b = [], []
        for k in range(40):
            assert a.step(k * dt, dt) == GB_OK
            assert b.step(k * dt, dt) == GB_OK
            rows_a.append(a.outputs())
            rows_b.append(b.outputs())
        assert rows_a == alone(a_values) and rows_b == alone(b_values)
        lib.gb_reset(a.model)
        # reset restores the table's start values: the source at its default 2 N (interface.py)
        assert lib.gb_initialized(a.model) == 0 and a.get("source.F0") == start_values()["source.F0"] == 2.0
        assert a.get("midspan.deflection") == 0.0
        for name, value in a_values.items():
            if VARIABLES[VR[name]].role in (Role.FIXED, Role.TUNABLE, Role.INPUT):
                assert a.set(name, value) == GB_OK
        assert a.initialize() == GB_OK
        again = []
        for k in range(40):
            assert a.step(k * dt, dt) == GB_OK
            again.append(a.outputs())
        assert again == rows_a
    finally:
        a.close()
        b.close()


DRIVER = r"""
/* test-only driver of beam_model.h: every path that allocates or frees */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "beam_model.h"

static int messages = 0;
static void logger(void *user, gb_status status, const char *category, const char *message)
{
    (void)user; (void)status; (void)category; (void)message;
    ++messages;
}

#define CHECK(x) do { if (!(x)) { fprintf(stderr, "failed: %s (line %d)\n", #x, __LINE__); return 1; } } while (0)

static int run(int modes, double force, int steps)
{
    gb_model *a = gb_create(logger, NULL), *b = gb_create(NULL, NULL);
    CHECK(a && b);
    CHECK(gb_set_real(a, GB_VR_LOAD_ORDER, 2.5) == GB_ERROR);
    CHECK(gb_set_real(a, GB_VR_MIDSPAN_DEFLECTION, 1.0) == GB_ERROR);
    CHECK(gb_set_integer(a, GB_VR_MODES, modes) == GB_OK);
    CHECK(gb_set_integer(a, GB_VR_MODE, 2) == GB_OK);
    CHECK(gb_initialize(a) == GB_ERROR);   /* the drive on a node, or modes > 1 with mode 2 */
    CHECK(gb_set_integer(a, GB_VR_MODE, 1) == GB_OK);
    CHECK(gb_set_real(a, GB_VR_SOURCE_F0, force) == GB_OK);
    CHECK(gb_set_real(a, GB_VR_SOLVER_MEMORY_HORIZON_STEPS, 1e5) == GB_OK);  /* a quicker build */
    CHECK(gb_setup_experiment(a, 0.0) == GB_OK);
    CHECK(gb_initialize(a) == GB_OK);
    CHECK(gb_initialize(a) == GB_OK);      /* again: the first memory is released */
    gb_state *saved = NULL, *copy = NULL, *read = NULL;
    double t = 0.0, dt = 5e-5;
    CHECK(gb_do_step(a, t, 1e-9) == GB_DISCARD);
    for (int k = 0; k < steps; ++k) {
        if (k == 10) {
            CHECK(gb_get_state(a, &saved) == GB_OK);
            CHECK(gb_get_state(a, &saved) == GB_OK);  /* overwritten in place */
        }
        gb_status status = gb_do_step(a, t, dt);
        t += dt;
        if (status != GB_OK) break;
    }
    CHECK(gb_get_state(a, &copy) == GB_OK);
    size_t size = gb_serialized_size(copy);
    unsigned char *bytes = malloc(size);
    CHECK(bytes && gb_serialize(a, copy, bytes, size) == GB_OK);
    CHECK(gb_deserialize(b, bytes, size, &read) == GB_OK);
    CHECK(gb_set_state(b, read) == GB_OK);
    bytes[size / 2] ^= 1;
    gb_state *bad = NULL;
    CHECK(gb_deserialize(b, bytes, size, &bad) == GB_ERROR && bad == NULL);
    CHECK(gb_set_state(a, saved) == GB_OK);
    CHECK(gb_do_step(a, gb_time(a), dt) != GB_ERROR);
    gb_reset(b);
    CHECK(gb_set_state(b, saved) == GB_OK);  /* rebuilds the model from the state's parameters */
    free(bytes);
    gb_state_free(saved);
    gb_state_free(copy);
    gb_state_free(read);
    gb_state_free(NULL);
    gb_free(a);
    gb_free(b);
    gb_free(NULL);
    return 0;
}

int main(void)
{
    for (int repeat = 0; repeat < 1; ++repeat) {
        if (run(1, 5.0, 60) || run(3, 5.0, 60) || run(1, 20.0, 200) || run(3, 20.0, 200)) return 1;
    }
    printf("ok %d messages\n", messages);
    return 0;
}
"""


def _driver(tmp_path: Path, flags: list[str]) -> Path:
    source = tmp_path / "driver.c"
    source.write_text(DRIVER)
    binary = tmp_path / ("driver" + "".join(f.replace("=", "_").replace(",", "_") for f in flags))
    subprocess.run([CC, "-std=c99", "-g", "-O1", *flags, "-Wall", "-Werror", f"-I{NATIVE}", "-o", str(binary),
                    str(source), *map(str, SOURCES), "-lm"], check=True)
    return binary


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("valgrind") is None, reason="no valgrind")
def test_every_allocation_is_freed_under_valgrind(tmp_path):
    binary = _driver(tmp_path, [])
    result = subprocess.run(["valgrind", "--error-exitcode=3", "--leak-check=full", "--show-leak-kinds=all",
                             "--errors-for-leak-kinds=all", str(binary)], capture_output=True, text=True, env={})
    assert result.returncode == 0, result.stderr[-3000:]
    assert result.stdout.startswith("ok ")
    assert "ERROR SUMMARY: 0 errors" in result.stderr and "All heap blocks were freed" in result.stderr


@pytest.mark.slow
def test_sanitizers_find_nothing(tmp_path):
    flags = ["-fsanitize=address,undefined", "-fno-sanitize-recover=all"]
    try:
        binary = _driver(tmp_path, flags)
    except subprocess.CalledProcessError:
        pytest.skip("the compiler cannot build with -fsanitize=address,undefined")
    result = subprocess.run([str(binary)], capture_output=True, text=True, env={"ASAN_OPTIONS": "detect_leaks=1"})
    assert result.returncode == 0, result.stderr[-3000:]
    assert result.stdout.startswith("ok ")


@pytest.mark.parametrize("changes", [
    {"mode": 3, "source.F0": 0.0, "F_d": 3.0},             # a higher mode (drive factor -1: F_d only,
                                                            # the Python drive refuses a negative amplitude)
    {"damping.measured": False, "damping.kelvin_voigt": 1e7},  # Kelvin-Voigt damping projected per mode
    {"load.cubic_stiffness": 1.6e15},                       # hardening: no saddle, no escape level
    {"load.cubic_stiffness": 0.0},                          # linear: unit length scale
    {"modes": 2, "drive_position": 0.07, "gauge_positions[1]": 0.03},
    {"modes": 5, "drive_position": 0.08, "damping.measured": False, "damping.kelvin_voigt": 1e7},
    {"load.order": 1.01, "solver.tolerance": 1e-12, "solver.memory_horizon_steps": 1e6},
    {"load.order": 1.99, "solver.tolerance": 1e-6, "solver.escape_refinement": 8},
])
def test_parameter_variants_equal_python_solver(lib, changes):
    values = {**start_values(), "source.F0": 4.0, "F_d": 0.5, **changes}
    got, ref, statuses, reference, _ = run_both(lib, values, 5e-5, [{}] * 300)
    last = {RunStatus.COMPLETED: GB_OK, RunStatus.ESCAPED: GB_ESCAPED}[reference.status]  # q = 1.01 escapes
    assert statuses == [GB_OK] * (len(statuses) - 1) + [last]
    worst = deviations(got, ref)
    assert max(worst.values()) < EQUALITY, worst


def test_segments_longer_than_a_chunk_equal_python_solver(lib):
    """Communication steps of 8192+ internal steps: chunks and checkpoints, then an escape
    whose confirmation runs at step / 4 over the rest of a long segment."""
    values = {**scene_values(1.5, 1), "F_d": 0.005}
    inputs = [{"source.F0": 6.3}, {"source.F0": 6.3}, {"source.F0": 7.7}]
    got, ref, statuses, reference, escaped = run_both(lib, values, 0.05, inputs)
    assert statuses == [GB_OK, GB_OK, GB_ESCAPED] and reference.status is RunStatus.ESCAPED and escaped
    worst = deviations(got, ref)
    assert max(worst.values()) < EQUALITY, worst


def test_vector_clones_give_the_bits_of_plain_c(lib, tmp_path):
    """beam_kernels.c picks 256-bit memory loops at load time where GCC and glibc allow it; the
    partial sums are the same, so a build without them gives the same bits."""
    plain = load(compile_library(tmp_path / "plain.so", flags=("-O2", "-DGB_NO_CLONES")))
    for modes in (1, 3):
        rows = []
        for library in (lib, plain):
            native = NativeBeam(library, {**start_values(), "modes": modes, "source.F0": 6.0})
            try:
                assert native.initialize() == GB_OK
                out = []
                for k in range(400):
                    assert native.step(k * 5e-5, 5e-5) == GB_OK
                    out.append(native.outputs())
                rows.append(out)
            finally:
                native.close()
        assert rows[0] == rows[1]


def test_states_carry_their_parameters_and_initialization(lib):
    """A state made before initialization sets an initialized instance back to uninitialized
    with its values; a state of other parameters rebuilds an initialized instance's model."""
    before, other = NativeBeam(lib, {"modes": 3, "source.F0": 2.0}), NativeBeam(lib)
    made = NativeBeam(lib, {**start_values(), "load.order": 1.8, "source.F0": 6.0})
    states = []
    try:
        states.append(before.get_state())
        assert other.initialize() == GB_OK and made.initialize() == GB_OK
        for k in range(20):
            assert made.step(k * 5e-5, 5e-5) == GB_OK
        states.append(made.get_state())
        status, uninitialized = other.deserialize(other.serialize(states[0]))
        assert status == GB_OK
        states.append(uninitialized)
        assert lib.gb_set_state(other.model, uninitialized) == GB_OK
        assert lib.gb_initialized(other.model) == 0 and other.get("modes") == 3
        assert other.initialize() == GB_OK  # modes = 3 now
        assert lib.gb_set_state(other.model, states[1]) == GB_OK  # rebuilt for load.order = 1.8
        assert other.get("load.order") == 1.8 and other.get("modes") == 1
        for k in range(20, 40):
            assert made.step(k * 5e-5, 5e-5) == GB_OK and other.step(k * 5e-5, 5e-5) == GB_OK
            assert other.outputs() == made.outputs()
    finally:
        for state in states:
            lib.gb_state_free(state)
        for native in (before, other, made):
            native.close()
