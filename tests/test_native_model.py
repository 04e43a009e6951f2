"""The native beam model (fmu_model/fmu/native/beam_*.c) against the Python solver it mirrors.

The C sources are compiled with the system compiler into tmp_path and driven through
ctypes, one ``gb_do_step`` per communication step, beside the Python reference: one
``Solver.run`` per step with the drive held (``fmu_model.fmu.model.BeamModel``, what the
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

from fmu_model.errors import ParameterError
from fmu_model.fmu.interface import OUTPUTS, VARIABLES, Kind, Role, start_values
from fmu_model.fmu.model import NO_RECORDING, BeamModel
from fmu_model.fmu.validation import check_value
from fmu_model.memory import sum_of_exponentials
from fmu_model.presets import experiment_h45
from fmu_model.solver import RunStatus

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
        self.model = BeamModel.from_values(self.values)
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
    """FMU values of the default scene's beam at order q (shaker_bridge.beam_model.plant_model,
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
                   "source.frequency": scene["program"]["frequency"]})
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
# a static force (N) on the beam: it makes the symmetry-breaking pitchfork imperfect, so the
# orbit takes the upper branch for a reason larger than rounding (with F_d = 0 the branch is
# grown from the asymmetry left of the start from rest, and rounding differences grow with it
# to 2e-10; with the bias they stay at 1e-12)
ROUTE_BIAS = 0.005
# the scene's levels (made for q = 1.1, one mode) scaled to each order's thresholds, found by
# continuation in 0.004 steps of A = F0 / 16.77 N (one mode: q = 1.05 breaks symmetry at
# A ~ 0.42 and doubles at 0.448, q = 1.5 at 0.42 and 0.444, q = 1.95 at 0.39 and 0.420;
# three modes double a little earlier); (q, modes) -> factor
ROUTE_SCALE = {(1.05, 1): 0.995, (1.5, 1): 0.99, (1.95, 1): 0.933,
               (1.05, 3): 0.975, (1.5, 3): 0.972, (1.95, 3): 0.92}


def route_program(q: float, modes: int, dt: float) -> tuple[list[dict], list[int]]:
    """source.F0 (N) of each communication step and the step each level ends: the route-to-chaos
    program of the default scene (V at the generator x the exciter's N/V), its first levels
    reached by ramps, so the orbit follows the stable branch instead of a transient at the saddle."""
    scene = tomllib.loads(SCENE.read_text())
    program, gain = scene["program"], scene["exciter"]["force_constant"]
    steps, ends, last = [], [], 0.0
    for amplitude, hold in list(zip(program["amplitudes"], program["holds"]))[:ROUTE_LEVELS]:
        target = amplitude * gain * ROUTE_SCALE[q, modes]
        count = round(hold / dt)
        ramp = int(ROUTE_RAMP * count)
        steps += [{"source.F0": last + (target - last) * (k + 1) / ramp} for k in range(ramp)]
        steps += [{"source.F0": target}] * (count - ramp)
        ends.append(len(steps))
        last = target
    return steps, ends


def regime(reference: PythonBeam, periods: int = 12) -> tuple[float, int]:
    """(mean of x, period) of the reference's orbit now, from a copy of its state run on for
    ``periods`` forcing periods sampled at every internal step (x = modal amplitude / saddle)."""
    model = reference.model
    frequency = reference.values["source.frequency"]
    trajectory = model.solver.run(reference.state, periods / frequency,
                                  drive=model.drive(reference.values["source.F0"], frequency),
                                  constant_force=model.held_force(reference.values["F_d"]), record_every=1)
    x = np.atleast_2d(trajectory.displacement.T).T[:, 0] / model.solver.scaled.length_scale
    per = x.size // periods
    maxima = np.array([x[i * per:(i + 1) * per].max() for i in range(periods)])
    period = next((p for p in (1, 2, 4) if np.max(np.abs(maxima[p:] - maxima[:-p])) < 2e-3), 0)
    return float(x.mean()), period


@pytest.mark.parametrize("modes", [1, 3])
@pytest.mark.parametrize("q", [1.05, 1.5, 1.95])
def test_route_to_period_doubling_equals_python_solver(lib, q, modes):
    values = {**scene_values(q, modes), "F_d": ROUTE_BIAS}
    program, ends = route_program(q, modes, ROUTE_COMMUNICATION_STEP)
    native, reference = NativeBeam(lib, values), PythonBeam(values)
    assert native.initialize() == GB_OK, native.messages
    got, ref, regimes = [], [], []
    t = 0.0
    try:
        for k, inputs in enumerate(program):
            native.set("source.F0", inputs["source.F0"])
            reference.values["source.F0"] = inputs["source.F0"]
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
    assert max(worst.values()) < EQUALITY, worst
