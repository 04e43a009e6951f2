"""Both FMUs with several Galerkin modes (``modes`` parameter), built into tmp_path and run in fmpy.

References: ``ModalSystemSolver`` called directly with the outputs projected
here by the formulas of docs/model.md section 3 (written out, not the FMU's
projection), the single-mode ``Solver`` with the single-mode formulas, and
the closed-form frequency response of the linear modes.
"""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest
from test_fmu import HOST_SOURCE, redo_after_rollback

from granbeam.fmu_model import HarmonicDrive, ParameterError, RunStatus, Solver, SolverOptions, get_preset
from granbeam.fmu_model.fmu import build_fmu
from granbeam.fmu_model.fmu.reference_check import REAL_OUTPUTS, check_fmu, default_values, max_deviation, run_fmpy
from granbeam.fmu_model.fmu.snapshot import Snapshot
from granbeam.fmu_model.modes import ModalSystemSolver, beam_modal_system

pytestmark = pytest.mark.integration

exec(HOST_SOURCE)  # Host, the fmpy FMU2Slave with a recording logger (tests/test_fmu.py)

DT = 5e-5  # s: 20 kHz communication
SAME_CALLS = 1e-9  # FMU vs the same native calls: only round-off may differ
F0 = 2.0  # N at 350 Hz: the experiment preset's drive
FREQUENCY = 350.0  # Hz
XI = 0.06  # m: off-centre drive, so the antisymmetric mode 2 is driven (Phi_2(xi) = 0.99)
N_MODES = 3


@pytest.fixture(scope="module", params=["python", "native"])
def runtime(request):
    return request.param


@pytest.fixture(scope="module")
def modes_fmu(tmp_path_factory, runtime):
    return build_fmu(tmp_path_factory.mktemp(f"fmu_modes_{runtime}") / "Modes.fmu",
                     {"modes": N_MODES, "drive_position": XI}, runtime=runtime)


@pytest.fixture(scope="module")
def modes_description(modes_fmu):
    from fmpy import read_model_description

    return read_model_description(str(modes_fmu))


def beam(drive_position=XI, **load):
    system = get_preset("experiment-h45").beam_system
    return replace(system, drive_position=drive_position, load=replace(system.load, **load))


def modal_reference(system, n_modes, steps, forces, force_amplitude=F0):
    """Outputs after each step from ModalSystemSolver, projected by docs/model.md section 3."""
    solver = ModalSystemSolver(beam_modal_system(system, n_modes), SolverOptions(step=get_preset("experiment-h45").step))
    drive = HarmonicDrive(force_amplitude, 2 * math.pi * FREQUENCY)
    length, half = system.beam.length, system.beam.thickness / 2
    n = np.arange(1, n_modes + 1)
    phi = np.sin(n * math.pi * system.drive_position / length)
    midspan = np.sin(n * math.pi / 2)
    strain = np.array([-half * (n * math.pi / length) ** 2 * np.sin(n * math.pi * x / length)
                       for x in system.gauge_positions])
    state, rows = solver.initial_state(), []
    for step, force in zip(steps, forces):
        trajectory = solver.run(state, step, drive=drive, constant_force=force, record_every=None)
        assert trajectory.status is RunStatus.COMPLETED
        state = trajectory.state
        u, v, b = solver.displacement(state), solver.velocity(state), trajectory.bead_force
        rows.append([midspan @ u, midspan @ v, u[0], *(strain @ u), -(phi @ b) / (phi @ phi)])
    rows = np.array(rows)
    return {name: rows[:, i] for i, name in enumerate(REAL_OUTPUTS)}, state


def test_three_modes_equal_the_modal_solver_called_directly(modes_fmu):
    """Same ModalSystemSolver.run calls (varied steps, F_d held per step): round-off only."""
    steps = [DT] * 20 + [1e-3, 1.3e-5, 2.5e-4] + [DT] * 20
    forces = [0.5 * math.sin(0.3 * k) for k in range(len(steps))]
    got = run_fmpy(modes_fmu, {"source.F0": F0}, steps, forces)
    reference, state = modal_reference(beam(), N_MODES, steps, forces)
    assert state.memory.shape[0] == N_MODES
    assert max_deviation(got, reference) <= SAME_CALLS
    # the higher modes matter in every physical output here (not a one-mode run in disguise)
    single = modal_reference(beam(), 1, steps, forces)[0]
    for name in ("midspan.deflection", "strain[1]", "strain[3]", "bead_force"):
        assert np.max(np.abs(reference[name] - single[name])) > 0.02 * np.max(np.abs(reference[name])), name


def test_check_uses_the_build_defaults_and_passes(modes_fmu):
    report = check_fmu(modes_fmu, duration=1e-3)
    assert report.ok, report


def test_three_mode_state_round_trip(modes_fmu, modes_description, runtime):
    host = Host(modes_fmu, modes_description)  # noqa: F821 (HOST_SOURCE)
    other = Host(modes_fmu, modes_description, name="other")  # noqa: F821
    try:
        first, again, thawed, blob = redo_after_rollback(host, other)
    finally:
        host.close()
        other.close()
    assert np.array_equal(first, again)
    assert np.array_equal(first, thawed)
    if runtime == "native":
        return  # the native state bytes are the C model's (tests/test_native_model.py)
    snapshot = Snapshot.from_bytes(bytes(blob))  # every mode's memory and state is in the bytes
    solver_state = snapshot.solver_state
    assert snapshot.values["modes"] == N_MODES
    assert solver_state.memory.shape[0] == N_MODES and solver_state.memory.shape[1] > 10
    assert solver_state.x.shape == solver_state.v.shape == (N_MODES,)
    assert np.all(solver_state.memory != 0.0)
    # and it is the state of the direct solver after the same 7 steps
    _, direct = modal_reference(beam(), N_MODES, [DT] * 7, [0.1 * k for k in range(7)])
    assert direct.signature == solver_state.signature
    assert np.max(np.abs(direct.memory - solver_state.memory)) <= SAME_CALLS * np.max(np.abs(direct.memory))


def test_state_saved_before_modes_existed_resumes_as_one_mode(modes_fmu, modes_description, runtime):
    """A serialized state whose variables lack ``modes`` (an FMU built before the FMU had several modes)
    continues, in this 3-mode build, as the single mode it was (pythonfmu states only)."""
    if runtime != "python":
        pytest.skip("the pythonfmu FMU's state format; the native FMU had no earlier format")
    import io

    host = Host(modes_fmu, modes_description)  # noqa: F821 (HOST_SOURCE)
    other = Host(modes_fmu, modes_description, name="other")  # noqa: F821
    try:
        host.start({"modes": 1, "source.F0": F0})
        for _ in range(7):
            host.step()
        blob = bytes(host.fmu.serializeFMUstate(host.fmu.getFMUstate()))
        t0 = host.t
        first = []
        for _ in range(5):
            host.step()
            first.append(host.outputs())
        with np.load(io.BytesIO(blob)) as archive:
            header, solver = json.loads(str(archive["header"])), archive["solver"]
        del header["values"]["modes"]
        buffer = io.BytesIO()
        np.savez(buffer, header=np.array(json.dumps(header)), solver=solver)
        other.start()  # modes = 3 from the build
        other.fmu.setFMUstate(other.fmu.deSerializeFMUstate(buffer.getvalue()))
        other.t = t0
        resumed = []
        for _ in range(5):
            other.step()
            resumed.append(other.outputs())
    finally:
        host.close()
        other.close()
    assert np.array_equal(np.array(first), np.array(resumed))


def test_modes_one_is_the_single_mode_fmu(modes_fmu, runtime):
    """modes = 1 on the 3-mode build: the single-mode Solver on BeamSystem.modal() and the
    single-mode outputs (u Phi(L/2), -(T_h/2)(pi/L)^2 sin(pi x/L) u, -B/Phi(xi)), bit for bit
    in the pythonfmu FMU (the same calls), to round-off (1e-10 of the peak) in C."""
    steps, forces = [DT] * 30, [0.3 * math.cos(0.2 * k) for k in range(30)]
    got = run_fmpy(modes_fmu, {"modes": 1, "source.F0": F0}, steps, forces)
    system = beam()
    solver = Solver(system.modal(), SolverOptions(step=get_preset("experiment-h45").step))
    drive = system.modal_drive(F0, FREQUENCY)
    state, rows = solver.initial_state(), []
    for step, force in zip(steps, forces):
        trajectory = solver.run(state, step, drive=drive, constant_force=force * system.drive_factor,
                                record_every=None)
        state = trajectory.state
        u, v = solver.displacement(state), solver.velocity(state)
        rows.append([u * system.midspan_factor, v * system.midspan_factor, u,
                     *(f * u for f in system.strain_factors()), -trajectory.bead_force / system.drive_factor])
    rows = np.array(rows)
    for i, name in enumerate(REAL_OUTPUTS):
        if runtime == "python":
            assert np.array_equal(got[name], rows[:, i]), name
        else:
            assert np.max(np.abs(got[name] - rows[:, i])) <= 1e-10 * np.max(np.abs(rows[:, i])), name
    # the same as a 1-mode ModalSystemSolver up to the summation order of the cubic (test_modes)
    one = modal_reference(system, 1, steps, forces)[0]
    assert max_deviation(got, one) <= 1e-11


def _fit(t, signal, omega):
    """Complex amplitude z of signal = Im(z exp(i omega t)) by least squares."""
    (s, c), *_ = np.linalg.lstsq(np.c_[np.sin(omega * t), np.cos(omega * t)], signal, rcond=None)
    return s + 1j * c


def test_off_centre_drive_puts_the_gauges_out_of_phase(modes_fmu):
    """Linear beads (k_N = 0), 2 N at 350 Hz at xi = 60 mm. Steady state of each gauge:
    eps_g = sum_n f_n(x_g) phi_n F0 / (k_n - m w^2 + i c w + beta_1 (i w)^q) (closed form).
    One mode keeps the three gauges in phase with ratio sin(pi x/L); three modes do not."""
    omega = 2 * math.pi * FREQUENCY
    dt, count = 5e-4, 200  # 0.1 s: the bead damping has removed the start-up transient by then
    linear = {"load.cubic_stiffness": 0.0, "source.F0": F0}
    t = np.arange(1, count + 1) * dt
    window = t > t[-1] - 20 / FREQUENCY
    phases = {}
    for n_modes in (1, N_MODES):
        got = run_fmpy(modes_fmu, {**linear, "modes": n_modes}, [dt] * count)
        amplitudes = np.array([_fit(t[window], got[f"strain[{g}]"][window], omega) for g in (1, 2, 3)])
        phases[n_modes] = np.angle(amplitudes)
        system = beam_modal_system(beam(cubic_stiffness=0.0), n_modes)
        response = system.drive_factors * F0 / (system.modal_stiffness - system.modal_mass * omega**2
                                                + 1j * omega * system.modal_damping
                                                + system.fractional_coefficient * (1j * omega) ** system.order)
        length, half = 0.22, beam().beam.thickness / 2
        n = np.arange(1, n_modes + 1)
        expected = np.array([-half * (n * math.pi / length) ** 2 * np.sin(n * math.pi * x / length) @ response
                             for x in beam().gauge_positions])
        # trapezoidal O((omega_3 h)^2) amplitude and phase error: 4e-6 measured; 1e-4 leaves room
        assert np.max(np.abs(amplitudes - expected) / np.abs(expected)) < 1e-4, n_modes
        if n_modes == 1:
            ratio = amplitudes / amplitudes[1]
            assert ratio.real == pytest.approx(np.sin(np.pi * np.array(beam().gauge_positions) / length),
                                               rel=1e-6)
    assert np.ptp(phases[1]) < 1e-6  # one mode: one shape, all gauges in phase
    # three modes: gauge 1 lags gauge 3 by 1.6 rad (mode 2 is antisymmetric, below resonance)
    assert phases[N_MODES][0] - phases[N_MODES][2] > 1.0


def test_transient_ratio_of_outer_to_centre_gauge_changes_sign(modes_fmu):
    """With the beads' cubic: the start-up from rest at 20 kHz. One mode: strain[1]/strain[2]
    = sin(pi x_1/L)/sin(pi/2) at every step; three modes: it changes sign."""
    steps = [DT] * 400
    ratios = {}
    for n_modes in (1, N_MODES):
        got = run_fmpy(modes_fmu, {"source.F0": F0, "modes": n_modes}, steps)
        centre = got["strain[2]"]
        large = np.abs(centre) > 0.2 * np.max(np.abs(centre))
        ratios[n_modes] = got["strain[1]"][large] / centre[large]
    assert ratios[1] == pytest.approx(math.sin(math.pi * 0.095 / 0.22), rel=1e-12)
    assert ratios[N_MODES].min() < -0.5 and ratios[N_MODES].max() > 1.5


def test_three_mode_escape_discards_with_finite_outputs(modes_fmu, modes_description):
    """A held 10 N (above the largest softening restoring force at the drive) also
    throws the three-mode beam out of the well: discard, ``escaped``, finite outputs."""
    from fmpy.fmi1 import FMICallException

    host = Host(modes_fmu, modes_description)  # noqa: F821 (HOST_SOURCE)
    try:
        host.start()
        for _ in range(200):
            try:
                host.step(force=10.0)
            except FMICallException as error:
                assert "discard" in str(error)
                break
        assert host.fmu.getBoolean([host.refs["escaped"]]) == [True]
        assert np.all(np.isfinite(host.outputs()))
        # the first mode is past its one-mode saddle (escape is judged on mode 1's scale)
        saddle = beam().modal().saddle_amplitude
        assert abs(host.get("modal.displacement")) > saddle
        assert any("escaped" in m for _, _, m in host.messages)
    finally:
        host.close()


BAD_SCRIPT = """
import json
exec({host!r})
from fmpy import read_model_description
from fmpy.fmi1 import FMICallException
path = {path!r}
description = read_model_description(path)
report = {{}}
host = Host(path, description)
host.fmu.setupExperiment(startTime=0.0)
host.fmu.enterInitializationMode()
for value in (0, 9):
    try:
        host.fmu.setInteger([host.refs["modes"]], [value])
        report[str(value)] = "ok"
    except FMICallException as error:
        report[str(value)] = str(error)
        if "error" in str(error):  # the native FMU is then in the error state: start again
            host.fmu.reset()
            host.fmu.setupExperiment(startTime=0.0)
            host.fmu.enterInitializationMode()
report["modes_after"] = host.fmu.getInteger([host.refs["modes"]])[0]
host.fmu.setInteger([host.refs["mode"]], [2])
try:
    host.fmu.exitInitializationMode()
    report["mode 2"] = "ok"
except FMICallException as error:
    report["mode 2"] = str(error)
report["messages"] = host.messages
host.fmu.freeInstance()
again = Host(path, description, "again")
again.start({{"source.F0": 2.0}})
again.step()
report["again"] = again.get("midspan.deflection")
again.close()
print(json.dumps(report))
"""


def test_bad_mode_counts_are_refused_with_name_and_range(modes_fmu, runtime):
    """Refused with fmi2Fatal by the pythonfmu FMU (its wrapper has no fmi2Error), fmi2Error natively."""
    import subprocess
    import sys

    done = subprocess.run([sys.executable, "-c", BAD_SCRIPT.format(host=HOST_SOURCE, path=str(modes_fmu))],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    report = json.loads(done.stdout.strip().splitlines()[-1])
    status = "fatal" if runtime == "python" else "error"
    assert status in report["0"] and status in report["9"] and status in report["mode 2"]
    text = " | ".join(m for _, _, m in report["messages"])
    assert "modes = 0 is out of range: allowed an integer 1 .. 5" in text
    assert "modes = 9 is out of range: allowed an integer 1 .. 5" in text
    assert "modes = 3 is out of range: allowed 1 when mode = 2" in text
    assert report["modes_after"] == N_MODES  # the refused values were not taken
    assert report["again"] != 0.0  # the host goes on
    with pytest.raises(ParameterError, match="modes = 6 is out of range"):
        build_fmu(modes_fmu.parent / "bad.fmu", {"modes": 6})
    with pytest.raises(ParameterError, match="modes = 2 is out of range: allowed 1 when mode = 3"):
        build_fmu(modes_fmu.parent / "bad.fmu", {"modes": 2, "mode": 3})


def test_cli_builds_and_checks_a_three_mode_fmu(tmp_path, capsys, runtime):
    from granbeam.analysis.cli import main

    out = tmp_path / "cli.fmu"
    assert main(["fmu", "build", "--runtime", runtime, "--out", str(out), "--set", "modes=3",
                 "--set", "drive_position=0.06"]) == 0
    assert main(["fmu", "check", str(out), "--json"]) == 0  # against a 3-mode native run
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert report["ok"] and report["max_deviation"] <= SAME_CALLS
    with pytest.raises(SystemExit) as exit_info:
        main(["fmu", "build", "--out", str(tmp_path / "bad.fmu"), "--set", "modes=0"])
    assert exit_info.value.code == 2
    assert "modes = 0 is out of range: allowed an integer 1 .. 5" in capsys.readouterr().err
    assert default_values()["modes"] == 1  # the interface's default: one mode
