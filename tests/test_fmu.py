"""Both FMUs (``--runtime python`` and ``native``), built into tmp_path and run by real importers
(fmpy, libcosim); tests of the pythonfmu wrapper's own traps run on that runtime only.

References: the native fast solver called directly (``reference_check.native_outputs``,
the same ``Solver.run`` calls the FMU promises to make, so agreement is to
round-off), one native run over the whole span, a full-memory solve, the closed
form of the linear oscillator, and the momentum balance of the scheme.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
import textwrap
import zipfile
from xml.etree import ElementTree

import numpy as np
import pytest

from granbeam.fmu_model import MemoryMethod, Solver, SolverOptions, get_preset
from granbeam.fmu_model.fmu import build_fmu
from granbeam.fmu_model.fmu.reference_check import (
    REAL_OUTPUTS,
    default_values,
    max_deviation,
    native_outputs,
    run_fmpy,
)
from granbeam.fmu_model.fmu.interface import BY_NAME, OUTPUTS, VARIABLES
from granbeam.fmu_model.fmu.fmu_computation import FmuComputation

pytestmark = pytest.mark.integration

DT = 5e-5  # s: 20 kHz communication
SAME_CALLS = 1e-9  # FMU vs the same native calls: only round-off may differ
F0 = 2.0  # N: the experiment preset's drive, periodic response at 350 Hz


@pytest.fixture(scope="session", params=["python", "native"])
def runtime(request):
    return request.param


@pytest.fixture(scope="session")
def fmu_path(default_fmu, runtime):
    return default_fmu(runtime)


def pythonfmu_only(runtime):
    if runtime != "python":
        pytest.skip("the pythonfmu wrapper's behaviour; the native FMU's is in tests/test_fmu_native.py")


@pytest.fixture(scope="session")
def description(fmu_path):
    from fmpy import read_model_description

    return read_model_description(str(fmu_path))


@pytest.fixture(scope="session")
def refs(description):
    return {v.name: v.valueReference for v in description.modelVariables}


HOST_SOURCE = '''
import shutil
import numpy as np
from fmpy import calloc, extract, free
from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                       fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)

DT = 5e-5
OUTPUT_NAMES = ("midspan.deflection", "midspan.velocity", "modal.displacement", "strain[1]", "strain[2]",
                "strain[3]", "bead_force")


class Host:
    """One fmpy FMU2Slave whose logger records every message (fmpy and numpy only)."""

    def __init__(self, path, description, name="beam", logging_on=False):
        self.messages = []
        self.refs = {v.name: v.valueReference for v in description.modelVariables}
        self.types = {v.name: v.type for v in description.modelVariables}
        self.unzipped = extract(str(path))
        self.fmu = FMU2Slave(guid=description.guid, unzipDirectory=self.unzipped,
                             modelIdentifier=description.coSimulation.modelIdentifier, instanceName=name)
        callbacks = fmi2CallbackFunctions()
        callbacks.logger = fmi2CallbackLoggerTYPE(self._logger)
        callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        self._callbacks = callbacks
        self.fmu.instantiate(loggingOn=logging_on, callbacks=callbacks)
        self.t = 0.0

    def _logger(self, environment, instance, status, category, message):
        self.messages.append((status, (category or b"").decode(), message.decode()))

    def start(self, values=None):
        self.fmu.setupExperiment(startTime=0.0)
        self.fmu.enterInitializationMode()
        for name, value in (values or {}).items():
            setter = {"Real": self.fmu.setReal, "Integer": self.fmu.setInteger,
                      "Boolean": self.fmu.setBoolean}[self.types[name]]
            setter([self.refs[name]], [value])
        self.fmu.exitInitializationMode()
        self.t = 0.0

    def step(self, dt=DT, force=None):
        if force is not None:
            self.fmu.setReal([self.refs["F_d"]], [force])
        self.fmu.doStep(self.t, dt)
        self.t += dt

    def outputs(self):
        return np.array(self.fmu.getReal([self.refs[n] for n in OUTPUT_NAMES]))

    def get(self, name):
        return self.fmu.getReal([self.refs[name]])[0]

    def close(self):
        try:
            self.fmu.terminate()
        except Exception:  # terminate after a failed call may be refused; free anyway
            pass
        self.fmu.freeInstance()
        shutil.rmtree(self.unzipped, ignore_errors=True)
'''
exec(HOST_SOURCE)  # Host: also run by the host processes below, which must not import granbeam first
assert OUTPUT_NAMES == REAL_OUTPUTS  # noqa: F821 (defined by HOST_SOURCE)


# -- the model description -----------------------------------------------------
def test_model_description_validates_with_units_dependencies_and_default_experiment(fmu_path):
    from fmpy.validation import validate_fmu

    assert validate_fmu(str(fmu_path)) == []
    root = ElementTree.fromstring(zipfile.ZipFile(fmu_path).read("modelDescription.xml"))
    cs = root.find("CoSimulation").attrib
    assert cs["canGetAndSetFMUstate"] == "true" and cs["canSerializeFMUstate"] == "true"
    assert cs["canHandleVariableCommunicationStepSize"] == "true"
    units = {u.get("name") for u in root.find("UnitDefinitions")}
    elements = root.find("ModelVariables").findall("ScalarVariable")
    assert [e.get("name") for e in elements] == [v.name for v in VARIABLES]
    for element in elements:
        variable = BY_NAME[element.get("name")]
        assert element.get("description"), variable.name
        if variable.unit is not None:
            assert element.find("Real").get("unit") == variable.unit in units
    # outputs have no direct feedthrough from F_d (held over the step)
    outputs = root.find("ModelStructure/Outputs").findall("Unknown")
    assert len(outputs) == len(OUTPUTS) and all(u.get("dependencies") == "" for u in outputs)
    experiment = root.find("DefaultExperiment").attrib
    assert float(experiment["stopTime"]) == pytest.approx(0.2) and float(experiment["stepSize"]) == DT
    # q and the step set the memory: fixed; the drive is tunable
    assert BY_NAME["load.order"].role.variability == "fixed"
    assert BY_NAME["solver.internal_step"].role.variability == "fixed"
    assert BY_NAME["source.F0"].role.variability == "tunable"


# -- results against native references --------------------------------------------
def test_simulate_fmu_equals_native_solver(fmu_path):
    from fmpy import simulate_fmu

    steps = 60
    result = simulate_fmu(str(fmu_path), start_values={"source.F0": F0}, stop_time=steps * DT,
                          step_size=DT, output_interval=DT, output=list(REAL_OUTPUTS))
    reference = native_outputs(default_values({"source.F0": F0}), [DT] * steps)
    assert result["time"][1:] == pytest.approx(np.arange(1, steps + 1) * DT, rel=1e-12)
    got = {name: result[name][1:] for name in REAL_OUTPUTS}
    assert max_deviation(got, reference) <= SAME_CALLS
    assert np.max(np.abs(reference["midspan.deflection"])) > 1e-7  # the drive moved the beam


def modal_displacements(fmu_path, description, internal_step, steps):
    """modal.displacement after each of ``steps`` doSteps of DT with the sine source at F0."""
    host = Host(fmu_path, description)
    try:
        host.start({"source.F0": F0, "solver.internal_step": internal_step})
        rows = []
        for _ in range(steps):
            host.step()
            rows.append(host.get("modal.displacement"))
    finally:
        host.close()
    return np.array(rows)


def test_low_level_api_equals_one_native_run(fmu_path, description):
    """Comm step = 20 internal steps exactly: the FMU's 40 doSteps and one native
    run over the whole span take the same steps, so they agree to round-off."""
    preset = get_preset("experiment-h45")
    h = DT / 20
    rows = modal_displacements(fmu_path, description, h, 40)
    solver = Solver(preset.oscillator, SolverOptions(step=h))
    drive = preset.beam_system.modal_drive(F0, 350.0)
    trajectory = solver.run(solver.initial_state(), 40 * DT, drive=drive, record_every=20)
    u = trajectory.displacement
    assert np.max(np.abs(rows - u)) <= SAME_CALLS * np.max(np.abs(u))


def test_agrees_with_full_memory_solve(fmu_path, description):
    """The full (exact-history) memory with the same step: the difference is the
    sum-of-exponentials error, relative 1e-10 on the kernel; 1e-7 leaves room for
    its accumulation over 200 steps of a lightly damped response."""
    preset = get_preset("experiment-h45")
    h = DT / 20
    rows = modal_displacements(fmu_path, description, h, 10)
    full = Solver(preset.oscillator, SolverOptions(step=h, memory=MemoryMethod.FULL))
    drive = preset.beam_system.modal_drive(F0, 350.0)
    u = full.run(full.initial_state(), 200 * h, drive=drive, record_every=20).displacement
    assert np.max(np.abs(rows - u)) <= 1e-7 * np.max(np.abs(u))


def test_linear_beam_step_response_matches_closed_form(fmu_path, description):
    """k_N = 0 and beta_0 = 0: m U'' + c U' + k U = F_d sin(pi xi/L), a damped step
    response; the outputs follow docs/model.md section 3 (w(L/2) = U, strain
    -(T_h/2)(pi/L)^2 sin(pi x/L) U). The trapezoidal rule's phase error over
    200 steps of omega_0 h = 0.005 is about 200 * 0.005^3 / 12 = 2e-6 rad: 1e-5."""
    force = 3.0
    # the internal source off (its default plays 2 N at 350 Hz): the response to F_d alone
    values = {"load.cubic_stiffness": 0.0, "load.viscous_coefficient": 0.0, "source.F0": 0.0}
    host = Host(fmu_path, description)
    try:
        host.start(values)
        rows = []
        for _ in range(10):
            host.step(force=force)
            rows.append(host.outputs())
    finally:
        host.close()
    rows = np.array(rows)
    system = FmuComputation.from_values(default_values(values)).system
    modal = system.modal()
    m, c, k = modal.modal_mass, modal.modal_damping, modal.modal_stiffness
    f1 = force * math.sin(math.pi * system.drive_position / system.beam.length)
    t = np.arange(1, 11) * DT
    w0, zeta = math.sqrt(k / m), c / (2 * math.sqrt(k * m))
    wd = w0 * math.sqrt(1 - zeta**2)
    u = f1 / k * (1 - np.exp(-zeta * w0 * t) * (np.cos(wd * t) + zeta * w0 / wd * np.sin(wd * t)))
    column = {name: rows[:, i] for i, name in enumerate(REAL_OUTPUTS)}
    assert column["midspan.deflection"] == pytest.approx(u, rel=1e-5, abs=1e-5 * np.max(u))
    half, length = system.beam.thickness / 2, system.beam.length
    for i, x in enumerate(system.gauge_positions):
        strain = -half * (math.pi / length) ** 2 * math.sin(math.pi * x / length) * u
        assert column[f"strain[{i + 1}]"] == pytest.approx(strain, rel=1e-5, abs=1e-5 * np.max(np.abs(strain)))
    # beta_0 = 0: the bead force is p' - v' of two separately rounded sums
    assert np.max(np.abs(column["bead_force"])) <= 1e-9 * force


def test_bead_force_closes_the_momentum_balance(fmu_path, description):
    """One internal step per doStep: the scheme's momentum balance over the step,
    m dU'/h = F - mean(c U' + k U + gamma_1 U^3) + F_beads (trapezoidal means),
    gives the beads' modal force independently of the output conversion."""
    values = {"source.F0": F0}
    model = FmuComputation.from_values(default_values(values))
    h = model.solver.options.step
    host = Host(fmu_path, description)
    try:
        host.start(values)
        rows = [np.zeros(len(REAL_OUTPUTS))]
        for _ in range(300):
            host.step(dt=h)
            rows.append(host.outputs())
    finally:
        host.close()
    rows = np.array(rows)
    col = {name: rows[:, i] for i, name in enumerate(REAL_OUTPUTS)}
    modal = model.system.modal()
    xi = model.system.drive_factor
    u, v = col["modal.displacement"], col["midspan.velocity"] / model.system.midspan_factor
    t = np.arange(rows.shape[0]) * h
    drive = F0 * xi * np.sin(2 * np.pi * 350.0 * t)
    elastic = modal.modal_damping * v + modal.modal_stiffness * u + modal.cubic_stiffness * u**3
    mean = lambda a: 0.5 * (a[1:] + a[:-1])  # noqa: E731
    beads_modal = modal.modal_mass * np.diff(v) / h - mean(drive) + mean(elastic)  # = -(resisting force)
    got = col["bead_force"][1:] * xi
    scale = np.max(np.abs(beads_modal))
    assert scale > 0.01  # the beads resist noticeably
    # the balance is exact in the scheme (trapezoidal x and p); the difference
    # m dU'/h of nearly equal velocities loses about 1e-13 of the inertia term
    assert np.max(np.abs(got - beads_modal)) <= 1e-8 * scale


# -- variable steps ------------------------------------------------------------------
def test_master_changing_the_step_agrees_with_native(fmu_path):
    h = default_values()["solver.internal_step"]
    steps = [DT] * 5 + [1e-3] + [1.3e-5] * 4 + [0.7 * h, h / 3] + [2.5e-4] * 3 + [DT] * 5
    forces = [0.3 * math.cos(0.2 * k) for k in range(len(steps))]
    got = run_fmpy(fmu_path, {"source.F0": F0}, steps, forces)
    reference = native_outputs(default_values({"source.F0": F0}), steps, forces)
    assert max_deviation(got, reference) <= SAME_CALLS


def test_step_below_min_step_is_discarded_with_a_message(fmu_path, description):
    from fmpy.fmi1 import FMICallException

    host = Host(fmu_path, description)
    try:
        host.start()
        saved = host.fmu.getFMUstate()
        min_step = host.get("solver.min_step")
        assert min_step == pytest.approx(default_values()["solver.internal_step"] / 4)
        with pytest.raises(FMICallException, match="discard"):
            host.fmu.doStep(0.0, 0.5 * min_step)
        assert any("communicationStepSize" in m and "solver.min_step" in m for _, _, m in host.messages)
        for bad in (0.0, -DT, math.nan):
            host.fmu.setFMUstate(saved)  # the native FMU is in stepFailed after a discard, as FMI 2.0 has it
            with pytest.raises(FMICallException, match="discard"):
                host.fmu.doStep(0.0, bad)
        host.fmu.setFMUstate(saved)
        host.fmu.freeFMUstate(saved)
        host.step()  # a valid step still goes through
    finally:
        host.close()


# -- state ---------------------------------------------------------------------------
def redo_after_rollback(host, other):
    """Run ``host`` 7 steps, save and serialize its state, run 5 more, roll back and
    redo them; thaw the bytes into the fresh instance ``other`` and run the same 5.
    Returns the three output histories and the serialized bytes."""
    host.start({"source.F0": F0})
    for k in range(7):
        host.step(force=0.1 * k)
    saved = host.fmu.getFMUstate()
    blob = host.fmu.serializeFMUstate(saved)
    t0 = host.t

    def five(instance):
        outputs = []
        for k in range(5):
            instance.step(force=-0.2 * k)
            outputs.append(instance.outputs())
        return np.array(outputs)

    first = five(host)
    host.fmu.setFMUstate(saved)
    host.t = t0
    again = five(host)
    other.start()
    other.fmu.setFMUstate(other.fmu.deSerializeFMUstate(blob))
    other.t = t0
    thawed = five(other)
    host.fmu.freeFMUstate(saved)
    return first, again, thawed, blob


def test_rollback_and_serialized_state_redo_steps_exactly(fmu_path, description):
    host = Host(fmu_path, description)
    other = Host(fmu_path, description, name="other")
    try:
        first, again, thawed, blob = redo_after_rollback(host, other)
    finally:
        host.close()
        other.close()
    assert np.array_equal(first, again)
    # a fresh instance continues bit for bit from the serialized state
    assert np.array_equal(first, thawed)
    assert len(blob) > 8 * FmuComputation.from_values(default_values()).solver.memory_terms


def test_reset_starts_again_from_rest(fmu_path, description):
    host = Host(fmu_path, description)
    try:
        host.start({"source.F0": F0})
        first = []
        for _ in range(10):
            host.step()
            first.append(host.outputs())
        host.fmu.reset()
        host.start({"source.F0": F0})
        again = []
        for _ in range(10):
            host.step()
            again.append(host.outputs())
        assert np.array_equal(np.array(first), np.array(again))
    finally:
        host.close()


def test_two_instances_in_one_process_stay_independent(fmu_path, description):
    a, b = Host(fmu_path, description, "a"), Host(fmu_path, description, "b")
    try:
        a.start({"source.F0": F0})
        b.start({"source.F0": 0.5, "load.order": 1.3})
        rows_a, rows_b = [], []
        for k in range(20):
            a.step()
            b.step(force=0.2 * math.sin(k))
            rows_a.append(a.outputs())
            rows_b.append(b.outputs())
    finally:
        a.close()
        b.close()
    ref_a = native_outputs(default_values({"source.F0": F0}), [DT] * 20)
    forces = [0.2 * math.sin(k) for k in range(20)]
    ref_b = native_outputs(default_values({"source.F0": 0.5, "load.order": 1.3}), [DT] * 20, forces)
    for rows, ref in ((rows_a, ref_a), (rows_b, ref_b)):
        rows = np.array(rows)
        assert max_deviation({n: rows[:, i] for i, n in enumerate(REAL_OUTPUTS)}, ref) <= SAME_CALLS


def test_two_builds_in_one_process_keep_their_own_defaults(fmu_path, description, tmp_path, runtime):
    """Each build has its own slave module name: the wrapper caches modules by name."""
    pythonfmu_only(runtime)
    from fmpy import read_model_description

    second = build_fmu(tmp_path / "Second.fmu", {"source.F0": 1.25, "drive_position": 0.1}, runtime="python")
    second_description = read_model_description(str(second))
    a, b = Host(fmu_path, description, "a"), Host(second, second_description, "b")
    try:
        # the interface's default source drives the beam (2 N, the experiment preset's drive)
        assert a.get("source.F0") == 2.0 and b.get("source.F0") == 1.25
        assert a.get("drive_position") == 0.110 and b.get("drive_position") == 0.1
    finally:
        a.close()
        b.close()


# -- bad input and escape ---------------------------------------------------------------
HOST_SCRIPT = """
import json, sys
exec({host!r})
from fmpy import read_model_description
from fmpy.fmi1 import FMICallException
path = {path!r}
description = read_model_description(path)
report = {{}}
host = Host(path, description, logging_on=False)
host.fmu.setupExperiment(startTime=0.0)
host.fmu.enterInitializationMode()
for name, value in (("load.order", 2.5), ("beam.length", float("nan")), ("source.F0", -1.0)):
    try:
        host.fmu.setReal([host.refs[name]], [value])
        report[name] = "ok"
    except FMICallException as error:
        report[name] = str(error)
host.fmu.exitInitializationMode()
host.step()
report["order_after"] = host.get("load.order")
report["messages"] = host.messages
host.close()
again = Host(path, description)
again.start({{"source.F0": 2.0}})
again.step()
report["second_instance"] = again.get("midspan.deflection")
again.close()
print(json.dumps(report))
"""


def test_bad_parameter_is_named_in_the_log_and_the_host_survives(fmu_path, runtime):
    """Run in a separate host process that loads the FMU without importing
    granbeam first; it must log, refuse, go on and exit cleanly."""
    pythonfmu_only(runtime)
    script = HOST_SCRIPT.format(host=HOST_SOURCE, path=str(fmu_path))
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    report = json.loads(done.stdout.strip().splitlines()[-1])
    for name in ("load.order", "beam.length", "source.F0"):
        assert "fatal" in report[name]  # pythonfmu's fmi2SetReal has no fmi2Error
    text = " | ".join(m for _, _, m in report["messages"])
    assert "load.order = 2.5 is out of range: allowed 1.0 < load.order < 2.0" in text
    assert "beam.length = nan is out of range: allowed a finite real number" in text
    assert "source.F0 = -1.0 is out of range: allowed >= 0" in text
    assert all(status == 3 for status, _, _ in report["messages"])  # logged although logging is off
    assert report["order_after"] == 1.493  # the bad value was not taken
    assert report["second_instance"] != 0.0


def test_fixed_parameter_cannot_change_after_initialization(fmu_path, description, runtime):
    pythonfmu_only(runtime)
    from fmpy.fmi1 import FMICallException

    host = Host(fmu_path, description, logging_on=True)
    try:
        host.start()
        with pytest.raises(FMICallException, match="fatal"):
            host.fmu.setReal([host.refs["load.order"]], [1.3])
        assert any("load.order" in m and "fixed parameters change only with fmi2Reset" in m
                   for _, _, m in host.messages)
        host.fmu.setReal([host.refs["source.F0"]], [1.0])  # tunable
        host.step()
        with pytest.raises(FMICallException, match="fatal"):  # not a Real variable
            host.fmu.getReal([host.refs["escaped"]])
        with pytest.raises(FMICallException, match="fatal"):  # no such variable
            host.fmu.getReal([10_000])
        assert any("valueReference = [10000]" in m for _, _, m in host.messages)
        host.step()  # the instance goes on
    finally:
        host.close()


def test_unreadable_serialized_state_is_refused_and_the_instance_goes_on(fmu_path, description, runtime):
    pythonfmu_only(runtime)
    from fmpy.fmi1 import FMICallException

    host = Host(fmu_path, description)
    try:
        host.start({"source.F0": F0})
        host.step()
        before = host.outputs()
        garbage = host.fmu.deSerializeFMUstate(b"not a granbeam state")
        with pytest.raises(FMICallException, match="fatal"):
            host.fmu.setFMUstate(garbage)
        assert any("FMU state = " in m and "fmi2SerializeFMUstate" in m for _, _, m in host.messages)
        assert np.array_equal(host.outputs(), before)  # nothing was replaced
        host.step()
    finally:
        host.close()


def test_escape_discards_and_sets_escaped(fmu_path, description, runtime):
    """A held 10 N is above the largest softening restoring force at the drive
    (about 6.4 N): the beam leaves the well within a fraction of a period."""
    from fmpy.fmi1 import FMICallException

    host = Host(fmu_path, description)
    flag = host.refs["escaped"]
    try:
        host.start()
        discarded = False
        for _ in range(100):
            try:
                host.step(force=10.0)
            except FMICallException as error:
                assert "discard" in str(error)
                discarded = True
                break
        assert discarded
        assert host.fmu.getBoolean([flag]) == [True]
        assert np.all(np.isfinite(host.outputs()))
        saddle = FmuComputation.from_values(default_values()).system.modal().saddle_amplitude
        assert abs(host.get("modal.displacement")) > saddle
        assert any("escaped" in m for _, _, m in host.messages)
        # stays stopped: the native FMU is in the FMI state stepFailed, where doStep is an error
        with pytest.raises(FMICallException, match="discard" if runtime == "python" else "error"):
            host.fmu.doStep(host.t, DT)
    finally:
        host.close()


# -- libcosim ---------------------------------------------------------------------------
def _cosim_execution(fmu_path, names):
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimSlave import CosimLocalSlave

    log_output_level(CosimLogLevel.ERROR)
    execution = CosimExecution.from_step_size(step_size=round(DT * 1e9))
    slaves = {name: execution.add_local_slave(CosimLocalSlave(fmu_path=str(fmu_path), instance_name=name))
              for name in names}
    refs = {v.name.decode(): v.reference for v in execution.slave_variables(slaves[names[0]])}
    return execution, slaves, refs


def test_libcosim_input_set_each_step_agrees_with_fmpy(fmu_path):
    from libcosimpy.CosimManipulator import CosimManipulator
    from libcosimpy.CosimObserver import CosimObserver

    execution, slaves, refs = _cosim_execution(fmu_path, ["beam"])
    manipulator = CosimManipulator.create_override()
    execution.add_manipulator(manipulator)
    observer = CosimObserver.create_last_value()
    execution.add_observer(observer)
    beam = slaves["beam"]
    execution.real_initial_value(beam, refs["source.F0"], F0)
    forces = [0.5 * math.sin(0.3 * k) for k in range(30)]
    rows = []
    for force in forces:
        manipulator.slave_real_values(beam, [refs["F_d"]], [force])
        assert execution.step()
        rows.append(observer.last_real_values(beam, [refs[n] for n in REAL_OUTPUTS]))
    rows = np.array(rows)
    got = {n: rows[:, i] for i, n in enumerate(REAL_OUTPUTS)}
    fmpy_result = run_fmpy(fmu_path, {"source.F0": F0}, [DT] * 30, forces)
    assert max_deviation(got, fmpy_result) <= SAME_CALLS
    reference = native_outputs(default_values({"source.F0": F0}), [DT] * 30, forces)
    assert max_deviation(got, reference) <= SAME_CALLS


def test_libcosim_input_connected_to_another_slave(fmu_path, description):
    """Beam a (sine source on) feeds its bead force into beam b's F_d. libcosim's
    fixed-step algorithm steps both, then passes outputs to inputs; the same
    schedule through fmpy is the reference."""
    from libcosimpy.CosimObserver import CosimObserver

    execution, slaves, refs = _cosim_execution(fmu_path, ["a", "b"])
    execution.real_initial_value(slaves["a"], refs["source.F0"], F0)
    assert execution.connect_real_variables(slaves["a"], refs["bead_force"], slaves["b"], refs["F_d"]) == 0
    observer = CosimObserver.create_last_value()
    execution.add_observer(observer)
    rows = []
    for _ in range(20):
        assert execution.step()
        rows.append(observer.last_real_values(slaves["b"], [refs["modal.displacement"]])[0])
    a, b = Host(fmu_path, description, "a"), Host(fmu_path, description, "b")
    try:
        a.start({"source.F0": F0})
        b.start()
        expected = []
        for _ in range(20):
            force = a.get("bead_force")
            a.step()
            b.step(force=force)
            expected.append(b.get("modal.displacement"))
    finally:
        a.close()
        b.close()
    expected = np.array(expected)
    assert np.max(np.abs(expected)) > 0.0
    assert np.max(np.abs(np.array(rows) - expected)) <= SAME_CALLS * np.max(np.abs(expected))


def test_libcosim_execution_stops_at_the_escape(fmu_path):
    """The escape's fmi2Discard ends the libcosim execution (step() returns false)."""
    execution, slaves, refs = _cosim_execution(fmu_path, ["beam"])
    execution.real_initial_value(slaves["beam"], refs["F_d"], 10.0)
    results = [execution.step() for _ in range(200)]
    assert False in results
    stop = results.index(False)
    assert 5 < stop and not any(results[stop:])  # ran, then stayed stopped


# -- process-level traps -------------------------------------------------------------------
CACHE_SCRIPT = """
import json, sys
exec({host!r})
from fmpy import read_model_description
description = read_model_description({path!r})
hosts = []
for name in ("first", "second", "third"):
    host = Host({path!r}, description, name)
    host.start({{"source.F0": 2.0}})
    host.step()
    hosts.append(host)
from granbeam.fmu_model import oscillator_kernels
KERNELS = (oscillator_kernels.run_fast, oscillator_kernels.run_fast_segment, oscillator_kernels.harmonic_samples)
stats = {{"misses": sum(sum(d.stats.cache_misses.values()) for d in KERNELS),
          "hits": sum(sum(d.stats.cache_hits.values()) for d in KERNELS),
          "values": [h.get("midspan.deflection") for h in hosts]}}
for host in hosts:
    host.close()
print(json.dumps(stats))
"""


def test_instances_load_cached_kernels_and_the_host_exits_cleanly(fmu_path, runtime):
    """A fresh host process (no granbeam imported beforehand) with three instances:
    the kernels come from numba's cache (the build warmed it), the three
    instances agree, and the process exits with status 0 (no abort at exit)."""
    pythonfmu_only(runtime)
    script = CACHE_SCRIPT.format(host=HOST_SOURCE, path=str(fmu_path))
    for _ in range(3):  # the exit trap is a race: one run may miss it, three rarely do
        done = subprocess.run([sys.executable, "-c", textwrap.dedent(script)], capture_output=True,
                              text=True, timeout=180)
        assert done.returncode == 0, done.stderr[-2000:]
        stats = json.loads(done.stdout.strip().splitlines()[-1])
        assert stats["misses"] == 0 and stats["hits"] >= 1  # doStep's one kernel: run_fast_segment
        assert len(set(stats["values"])) == 1 and stats["values"][0] != 0.0


C_HOST_SOURCE = r"""/* A minimal non-Python FMI 2.0 co-simulation master: loads libpython globally
   (the pythonfmu wrapper expects its symbols), then the FMU's binary. */
#include <dlfcn.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

typedef void *fmi2Component;
typedef struct {
    void (*logger)(void *, const char *, int, const char *, const char *, ...);
    void *(*allocateMemory)(size_t, size_t);
    void (*freeMemory)(void *);
    void (*stepFinished)(void *, int);
    void *componentEnvironment;
} fmi2CallbackFunctions;

static void logger(void *env, const char *name, int status, const char *category, const char *message, ...) {
    fprintf(stderr, "[%s %d %s] %s\n", name, status, category ? category : "", message);
}

#define LOAD(ret, name, args) ret (*name) args = (ret (*) args)dlsym(lib, #name); if (!name) { fprintf(stderr, "no %s\n", #name); return 3; }

int main(int argc, char **argv) {
    if (argc != 8) { fprintf(stderr, "usage: host libpython fmu.so resources-uri guid vr_F0 vr_out steps\n"); return 2; }
    if (!dlopen(argv[1], RTLD_NOW | RTLD_GLOBAL)) { fprintf(stderr, "%s\n", dlerror()); return 3; }
    void *lib = dlopen(argv[2], RTLD_NOW | RTLD_LOCAL);
    if (!lib) { fprintf(stderr, "%s\n", dlerror()); return 3; }
    LOAD(fmi2Component, fmi2Instantiate, (const char *, int, const char *, const char *, const fmi2CallbackFunctions *, int, int))
    LOAD(int, fmi2SetupExperiment, (fmi2Component, int, double, double, int, double))
    LOAD(int, fmi2EnterInitializationMode, (fmi2Component))
    LOAD(int, fmi2ExitInitializationMode, (fmi2Component))
    LOAD(int, fmi2SetReal, (fmi2Component, const unsigned *, size_t, const double *))
    LOAD(int, fmi2GetReal, (fmi2Component, const unsigned *, size_t, double *))
    LOAD(int, fmi2DoStep, (fmi2Component, double, double, int))
    LOAD(int, fmi2Terminate, (fmi2Component))
    LOAD(void, fmi2FreeInstance, (fmi2Component))
    fmi2CallbackFunctions callbacks = {logger, calloc, free, NULL, NULL};
    unsigned vr_f0 = (unsigned)atoi(argv[5]), vr_out = (unsigned)atoi(argv[6]);
    int steps = atoi(argv[7]);
    for (int i = 0; i < 2; i++) {
        char name[16];
        snprintf(name, sizeof name, "c%d", i);
        fmi2Component c = fmi2Instantiate(name, 1, argv[4], argv[3], &callbacks, 0, 0);
        if (!c) { fprintf(stderr, "instantiate failed\n"); return 4; }
        double f0 = 2.0, out = 0.0, t = 0.0, dt = 5e-5;
        if (fmi2SetupExperiment(c, 0, 0.0, 0.0, 0, 0.0) || fmi2EnterInitializationMode(c)
            || fmi2SetReal(c, &vr_f0, 1, &f0) || fmi2ExitInitializationMode(c)) return 5;
        for (int k = 0; k < steps; k++, t += dt)
            if (fmi2DoStep(c, t, dt, 1)) return 6;
        if (fmi2GetReal(c, &vr_out, 1, &out)) return 7;
        printf("%.17g\n", out);
        fmi2Terminate(c);
        fmi2FreeInstance(c);
    }
    dlclose(lib);
    return 0;
}
"""


def test_non_python_host_runs_two_instances_and_exits_cleanly(fmu_path, description, refs, tmp_path):
    """A C master (no Python of its own: the wrapper starts the interpreter on its
    thread and finalizes it at exit, numba loaded) gets the native result twice
    and exits with status 0."""
    import sysconfig

    compiler = shutil.which("gcc") or shutil.which("cc")
    if compiler is None:
        pytest.skip("no C compiler to build the C master")
    libpython = os.path.join(sysconfig.get_config_var("LIBDIR"), sysconfig.get_config_var("LDLIBRARY"))
    if not os.path.isfile(libpython):
        pytest.skip("this Python has no shared libpython for a C master to load")
    source = tmp_path / "host.c"
    source.write_text(C_HOST_SOURCE)
    subprocess.run([compiler, "-O1", "-o", str(tmp_path / "host"), str(source), "-ldl"], check=True,
                   timeout=120)
    unzipped = tmp_path / "unzipped"
    zipfile.ZipFile(fmu_path).extractall(unzipped)
    import granbeam.fmu_model

    site = sysconfig.get_paths()["purelib"]
    project = os.path.dirname(os.path.dirname(granbeam.fmu_model.__file__))
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([site, project]))
    steps = 40
    done = subprocess.run([str(tmp_path / "host"), libpython,
                           str(unzipped / "binaries" / "linux64" / "GranularBeam.so"),
                           (unzipped / "resources").as_uri(), description.guid, str(refs["source.F0"]),
                           str(refs["midspan.deflection"]), str(steps)],
                          capture_output=True, text=True, timeout=300, env=env)
    assert done.returncode == 0, done.stderr[-2000:]
    values = [float(line) for line in done.stdout.split()]
    reference = native_outputs(default_values({"source.F0": F0}), [DT] * steps)["midspan.deflection"][-1]
    assert len(values) == 2
    assert values == pytest.approx([reference] * 2, rel=SAME_CALLS)


MISSING_SCRIPT = """
exec({host!r})
from fmpy import read_model_description
description = read_model_description({path!r})
try:
    Host({path!r}, description)
    print("instantiated")
except Exception as error:
    print("refused:", error)
"""


def test_importing_python_without_granbeam_gets_a_clear_error(fmu_path, tmp_path, runtime):
    """The FMU imports the installed granbeam: a Python without it (here: site
    processing off, so the editable install is not on the path) is told so."""
    pythonfmu_only(runtime)
    import sysconfig

    script = MISSING_SCRIPT.format(host=HOST_SOURCE, path=str(fmu_path))
    env = dict(os.environ, PYTHONPATH=sysconfig.get_paths()["purelib"])
    done = subprocess.run([sys.executable, "-S", "-c", script], capture_output=True, text=True, timeout=120,
                          env=env, cwd=tmp_path)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "refused:" in done.stdout
    assert "the granbeam package (fmu_model) cannot be imported in" in done.stderr
    assert "install granbeam" in done.stderr


# -- the command line -----------------------------------------------------------------------
def test_cli_builds_and_checks(tmp_path, capsys, runtime):
    from granbeam.analysis.cli import main

    out = tmp_path / "cli.fmu"
    assert main(["fmu", "build", "--runtime", runtime, "--out", str(out), "--set", "source.F0=1.5"]) == 0
    assert main(["fmu", "check", str(out), "--json"]) == 0
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert report["ok"] and report["problems"] == [] and report["max_deviation"] <= SAME_CALLS
    with pytest.raises(SystemExit) as exit_info:
        main(["fmu", "build", "--out", str(tmp_path / "bad.fmu"), "--set", "load.order=2.5"])
    assert exit_info.value.code == 2
    assert "load.order = 2.5 is out of range" in capsys.readouterr().err
