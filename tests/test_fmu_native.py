"""The native FMU (``granbeam fmu build``, C model + FMI 2.0 layer), built into tmp_path and run
by real importers: fmpy (simulate_fmu and FMU2Slave), libcosim, the C master of
tests/c_master (no Python in its process, empty environment, and under valgrind), and fmpy
in a fresh virtual environment without granbeam.

References: the Python fast solver called directly (``reference_check.native_outputs``: the same
solver calls the FMU promises, so agreement is to round-off) and the pythonfmu FMU of
the same build values through the same importer (FMU against FMU, 1e-10 of each
output's peak). tests/test_native_model.py holds the C model itself against the solver.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path
from xml.etree import ElementTree

import numpy as np
import pytest

from granbeam.fmu_model.fmu import build_fmu
from granbeam.fmu_model.fmu.reference_check import REAL_OUTPUTS, default_values, max_deviation, native_outputs, run_fmpy
from granbeam.fmu_model.fmu.host import FmuCallError, FmuHost
from granbeam.fmu_model.fmu.interface import VARIABLES
from granbeam.fmu_model.fmu.native_build import FMI2_HEADERS, HEADER_LICENCE, UNIT, BuildError, source_files

pytestmark = pytest.mark.integration

DT = 5e-5  # s: 20 kHz communication
SAME_CALLS = 1e-10  # FMU vs the same solver calls (C against numba): round-off only
F0 = 2.0  # N at 350 Hz: periodic response of the experiment preset
MASTER_SOURCE = Path(__file__).parent / "c_master" / "granbeam_master.c"
ALLOWED_LIBRARIES = {"libc.so.6", "libm.so.6"}


@pytest.fixture(scope="module")
def native_fmu(default_fmu):
    return default_fmu("native")


@pytest.fixture(scope="module")
def unzipped(native_fmu, tmp_path_factory):
    folder = tmp_path_factory.mktemp("native_unzipped")
    with zipfile.ZipFile(native_fmu) as archive:
        archive.extractall(folder)
    return folder


@pytest.fixture(scope="module")
def guid(unzipped):
    return ElementTree.parse(unzipped / "modelDescription.xml").getroot().get("guid")


@pytest.fixture(scope="module")
def master(unzipped, tmp_path_factory):
    """The C master, compiled with the system compiler against the FMU's own sources/ headers."""
    compiler = shutil.which("cc") or shutil.which("gcc")
    if compiler is None:
        pytest.skip("no C compiler")
    exe = tmp_path_factory.mktemp("master") / "granbeam_master"
    subprocess.run([compiler, "-std=c99", "-O2", "-Wall", "-Werror", f"-I{unzipped / 'sources'}", "-o", str(exe),
                    str(MASTER_SOURCE), "-ldl", "-lm"], check=True)
    return exe


def library(unzipped) -> Path:
    return unzipped / "binaries" / "linux64" / "GranularBeam.so"


def forces(count: int, amplitude: float = F0, dt: float = DT) -> list[float]:
    return [amplitude * np.sin(2 * np.pi * 350.0 * k * dt) for k in range(count)]


# -- what the FMU holds ----------------------------------------------------------------------
def test_zip_holds_sources_headers_documentation_and_a_linux64_binary(native_fmu):
    archive = zipfile.ZipFile(native_fmu)
    names = set(archive.namelist())
    assert {f"sources/{p.name}" for p in source_files(2)} <= names
    assert {f"sources/{n}" for n in FMI2_HEADERS} <= names
    assert {"sources/fmi2_build.h", f"sources/{HEADER_LICENCE}", "documentation/index.html",
            "binaries/linux64/GranularBeam.so"} <= names
    assert not any(n.startswith("resources/") or n.endswith(".py") for n in names)
    assert "2-Clause BSD License" in archive.read(f"sources/{HEADER_LICENCE}").decode()
    root = ElementTree.fromstring(archive.read("modelDescription.xml"))
    listed = [f.get("name") for f in root.find("CoSimulation/SourceFiles")]
    assert listed == [UNIT[2]]  # the one translation unit; it includes the rest
    assert root.find("CoSimulation").get("needsExecutionTool") == "false"
    page = archive.read("documentation/index.html").decode()
    for name in (v.name for v in VARIABLES):
        assert f"<code>{name}</code>" in page
    assert "Driving it from rest" in page and "1.0000000000000002 .. 1.9999999999999998" in page


def test_binary_needs_only_libc_and_libm_and_has_no_python_symbol(unzipped):
    so = library(unzipped)
    needed = subprocess.run(["readelf", "-d", str(so)], capture_output=True, text=True, check=True).stdout
    libraries = {line.split("[")[1].rstrip("]") for line in needed.splitlines() if "(NEEDED)" in line}
    assert libraries == ALLOWED_LIBRARIES
    symbols = subprocess.run(["nm", "-D", str(so)], capture_output=True, text=True, check=True).stdout.split("\n")
    names = [line.split()[-1] for line in symbols if line.strip()]
    assert not [n for n in names if n.startswith(("Py", "_Py", "PyInit"))]
    exported = [line.split()[-1] for line in symbols if " T " in line]
    assert exported and all(n.startswith("fmi2") for n in exported)  # nothing of the model leaks out


def test_both_runtimes_offer_the_same_interface(native_fmu, tmp_path):
    """Same variables, references, units, ranges, roles, starts, experiment and capabilities."""
    python_fmu = build_fmu(tmp_path / "Python.fmu", runtime="python")

    def interface(path):
        root = ElementTree.fromstring(zipfile.ZipFile(path).read("modelDescription.xml"))
        cosim = dict(root.find("CoSimulation").attrib)
        cosim.pop("needsExecutionTool")
        variables = [(dict(v.attrib), [(c.tag, dict(c.attrib)) for c in v]) for v in root.iter("ScalarVariable")]
        structure = ElementTree.tostring(root.find("ModelStructure"))
        units = ElementTree.tostring(root.find("UnitDefinitions"))
        return cosim, variables, structure, units, dict(root.find("DefaultExperiment").attrib)

    assert interface(native_fmu) == interface(python_fmu)
    cosim = interface(native_fmu)[0]
    assert cosim["canGetAndSetFMUstate"] == cosim["canSerializeFMUstate"] == "true"
    assert cosim["canHandleVariableCommunicationStepSize"] == "true"
    assert [v[0]["name"] for v in interface(native_fmu)[1]] == [v.name for v in VARIABLES]


def test_validates_in_fmpy(native_fmu):
    from fmpy.validation import validate_fmu

    assert validate_fmu(str(native_fmu)) == []


def test_fmpy_rebuilds_the_binary_from_sources(native_fmu, tmp_path):
    """fmpy's build_platform_binary (CMake over the SourceFiles of the modelDescription)
    compiles sources/ as they are; the rebuilt FMU gives the same outputs bit for bit."""
    from fmpy import extract
    from fmpy.build import build_platform_binary

    if shutil.which("cmake") is None:
        pytest.skip("no cmake")
    folder = Path(extract(str(native_fmu), unzipdir=str(tmp_path / "rebuild")))
    binary = folder / "binaries" / "linux64" / "GranularBeam.so"
    binary.unlink()
    (tmp_path / "cmake-build").mkdir()
    build_platform_binary(folder, build_dir=tmp_path / "cmake-build")
    assert binary.is_file()
    rebuilt = tmp_path / "Rebuilt.fmu"
    with zipfile.ZipFile(rebuilt, "w") as archive:
        for path in sorted(folder.rglob("*")):
            if path.is_file():
                archive.write(path, path.relative_to(folder).as_posix())
    steps, drive = [DT] * 40, forces(40)
    a = run_fmpy(native_fmu, {}, steps, drive)
    b = run_fmpy(rebuilt, {}, steps, drive)
    assert max_deviation(b, a) <= SAME_CALLS


def test_sources_cross_compile_for_win64(unzipped, tmp_path):
    """sources/ as they are, with mingw-w64 where it is installed: a win64 DLL that exports every
    fmi2 function of the linux64 binary and imports only the C runtime and KERNEL32."""
    compiler = shutil.which("x86_64-w64-mingw32-gcc")
    if compiler is None:
        pytest.skip("no mingw-w64 cross compiler (apt-get install gcc-mingw-w64-x86-64)")
    dll = tmp_path / "GranularBeam.dll"
    sources = unzipped / "sources"
    subprocess.run([compiler, "-std=c99", "-O2", "-ffp-contract=off", "-Wall", "-Wextra", "-Werror", "-shared",
                    f"-I{sources}", "-o", str(dll), str(sources / UNIT[2])], check=True)
    dump = subprocess.run(["x86_64-w64-mingw32-objdump", "-p", str(dll)], capture_output=True, text=True,
                          check=True).stdout
    imports = {line.split(":")[1].strip().lower() for line in dump.splitlines() if "DLL Name:" in line}
    assert imports <= {"kernel32.dll", "msvcrt.dll"}
    linux = subprocess.run(["nm", "-D", "--defined-only", str(library(unzipped))], capture_output=True, text=True,
                           check=True).stdout.split()
    for name in (n for n in linux if n.startswith("fmi2")):
        assert f"] {name}\n" in dump, name


def test_missing_compiler_is_one_clear_error(tmp_path, monkeypatch, capsys):
    from granbeam.analysis.cli import main

    monkeypatch.setenv("CC", "no-such-cc")
    with pytest.raises(BuildError, match="C compiler CC=no-such-cc not found"):
        build_fmu(tmp_path / "x.fmu")
    with monkeypatch.context() as bare:  # no CC and no compiler on PATH
        bare.delenv("CC")
        bare.setenv("PATH", str(tmp_path))
        with pytest.raises(BuildError, match=r"no C compiler found \(cc, gcc or clang on PATH, or CC\)"):
            build_fmu(tmp_path / "x.fmu")
    assert not (tmp_path / "x.fmu").exists()
    with pytest.raises(SystemExit) as exit_info:
        main(["fmu", "build", "--out", str(tmp_path / "x.fmu")])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "no-such-cc" in err and "Traceback" not in err


# -- numbers ------------------------------------------------------------------------------------
def test_simulate_fmu_equals_the_python_solver(native_fmu):
    from fmpy import simulate_fmu

    steps = 60
    result = simulate_fmu(str(native_fmu), start_values={"source.F0": F0}, stop_time=steps * DT, step_size=DT,
                          output_interval=DT, output=list(REAL_OUTPUTS))
    reference = native_outputs(default_values({"source.F0": F0}), [DT] * steps)
    got = {name: result[name][1:] for name in REAL_OUTPUTS}
    assert max_deviation(got, reference) <= SAME_CALLS
    assert np.max(np.abs(reference["midspan.deflection"])) > 1e-7


@pytest.mark.parametrize("n_modes", [1, 3])
def test_fmu2slave_with_varying_steps_equals_the_python_solver(native_fmu, n_modes):
    """Communication steps that change every step (each takes new step weights), F_d set each step."""
    rng = np.random.default_rng(7)
    steps = list(DT * rng.uniform(0.3, 2.0, 80))
    drive = forces(80)
    values = {"modes": n_modes, "drive_position": 0.06}
    got = run_fmpy(native_fmu, values, steps, drive)
    assert max_deviation(got, native_outputs(default_values(values), steps, drive)) <= SAME_CALLS


def scene_values(order: float, n_modes: int, sample_rate: float):
    """The default scene's beam (the route-to-chaos program's scaled damping and bead
    coefficient) at Caputo order ``order`` with ``n_modes`` modes, as FMU values."""
    import dataclasses

    from granbeam.shaker_bridge.fmu_plant import fmu_parameters
    from granbeam.shaker_bridge.scene import default_scene

    scene = default_scene()
    spec = dataclasses.replace(scene.plant, order=order, modes=n_modes, drive_position=0.06 if n_modes > 1 else None)
    return scene, fmu_parameters(spec, sample_rate, scene.gauges)


# a static force and a subharmonic (f/2) one, 5 mN each, make the bifurcations imperfect: the orbit
# takes its branch at symmetry breaking and its phase at period doubling for a reason larger than
# rounding, so the C and Python evaluations take the same one (tests/test_native_model.py)
BIAS = 0.005  # N
SUBHARMONIC = 0.005  # N


def program_forces(scene, sample_rate: float, hold: float) -> np.ndarray:
    """The scene's levels (generator V x 10 N/V), ``hold`` s each, at its frequency, plus the
    bias and the subharmonic."""
    program = scene.program
    level = np.repeat(np.asarray(program.amplitudes) * 10.0, round(hold * sample_rate))
    t = np.arange(level.size) / sample_rate
    omega = 2 * np.pi * program.frequency
    return level * np.sin(omega * t) + BIAS + SUBHARMONIC * np.sin(0.5 * omega * t)


def run_host(path, values, steps_forces, dt):
    """Real outputs after each step until the end or the first refused step (escape)."""
    rows = []
    with FmuHost(path) as host:
        host.start(values)
        for force in steps_forces:
            host.set({"F_d": force})
            try:
                host.step(dt)
            except FmuCallError:
                rows.append(host.real(REAL_OUTPUTS))
                break
            rows.append(host.real(REAL_OUTPUTS))
    table = np.array(rows)
    return {name: table[:, i] for i, name in enumerate(REAL_OUTPUTS)}


@pytest.fixture(scope="module")
def python_fmu(default_fmu):
    return default_fmu("python")


# the program's levels x this: at q = 1.5 and 1.95 the beam (one mode, centre drive) leaves the
# well in the first period at the levels tuned for q = 1.1; at 0.9 of them it stays, at 46-50 um
# of the 50.3 um saddle, so the run is as nonlinear as the well allows
LEVEL_SCALE = {1.05: 1.0, 1.5: 0.9, 1.95: 0.9}
RATE = 10_000.0  # Hz communication
HOLD = 0.05  # s a level
CHAOS_COMPARED = 0.005  # s of the last (chaotic at q near 1.1) level held to 1e-10
CHAOTIC_BOUND = 1e-7  # of peak, over the whole chaotic level: the same orbit, apart by round-off grown


@pytest.mark.parametrize("n_modes", [1, 3])
@pytest.mark.parametrize("order", [1.05, 1.5, 1.95])
def test_native_equals_the_pythonfmu_fmu_over_the_route_program(native_fmu, python_fmu, order, n_modes):
    """Both FMUs in fmpy, the same input history: the default scene's five levels (period-1,
    period-1, period-2, period-4, chaos at q = 1.1), 50 ms each at 10 kHz, with the bias and the
    subharmonic; every output within 1e-10 of its peak over the first four levels and the first
    5 ms of the last.

    Measured: about 1e-12 of the peak everywhere, except q = 1.05 with one mode, where the
    orbit turns chaotic: there the two evaluations' round-off (C against numba) grows as any
    perturbation does at a positive Lyapunov exponent, about 3x every 5 ms, from 2e-11 at the
    end of the period-4 level to 4e-11 after 5 ms of chaos and 9e-9 after 50 ms. Past those
    5 ms the difference measures the chaos, not the FMUs, so the whole level is held to 1e-7 only."""
    scene, values = scene_values(order, n_modes, RATE)
    drive = program_forces(scene, RATE, HOLD) * LEVEL_SCALE[order]
    native = run_host(native_fmu, values, drive, 1.0 / RATE)
    python = run_host(python_fmu, values, drive, 1.0 / RATE)
    assert native["midspan.deflection"].size == python["midspan.deflection"].size == drive.size  # no escape
    compared = round((4 * HOLD + CHAOS_COMPARED) * RATE)
    assert max_deviation({k: v[:compared] for k, v in native.items()},
                         {k: v[:compared] for k, v in python.items()}) <= SAME_CALLS
    assert max_deviation(native, python) <= CHAOTIC_BOUND
    assert np.max(np.abs(python["midspan.deflection"])) > 0.8 * 50.3e-6 * (0.5 if n_modes > 1 else 1.0)


def test_errors_the_fmi_way(native_fmu):
    """Out of range and NaN: fmi2Error and a message with the name, value and range; the
    instance is then in the error state until fmi2Reset (or fmi2SetFMUstate). Out of the
    state machine: fmi2Error. Below the minimum step: fmi2Discard, then stepFailed until
    the state is restored."""
    from fmpy.fmi1 import FMICallException

    with FmuHost(native_fmu, logging_on=False) as host:
        with pytest.raises(FmuCallError) as error:
            host.set({"load.order": 2.5})
        assert error.value.status == 3  # fmi2Error
        assert "load.order = 2.5 is out of range: allowed 1.0 < load.order < 2.0" in str(error.value)
        with pytest.raises(FmuCallError, match="not allowed when the FMU is in the error state"):
            host.set({"load.order": 1.5})
        host.fmu.reset()
        with pytest.raises(FmuCallError, match="solver.tolerance") as error:
            host.set({"solver.tolerance": float("nan")})
        assert error.value.status == 3
        host.fmu.reset()
        with pytest.raises(FMICallException):
            host.fmu.doStep(0.0, DT)  # before initialization
        host.fmu.reset()
        host.start({"source.F0": F0})
        with pytest.raises(FmuCallError, match="F_d") as error:
            host.set({"F_d": float("nan")})
        host.fmu.reset()
        host.start({"source.F0": F0})
        saved = host.fmu.getFMUState()
        with pytest.raises(FmuCallError) as error:
            host.step(1e-9)
        assert error.value.status == 2 and "solver.min_step" in str(error.value)  # fmi2Discard
        host.time = 0.0
        with pytest.raises(FMICallException):
            host.fmu.doStep(0.0, DT)  # stepFailed: no step until the state is restored
        host.fmu.setFMUState(saved)
        host.fmu.freeFMUState(saved)
        host.step(DT)  # the restored instance goes on
        assert host.real(["midspan.deflection"])[0] != 0.0


def test_instances_and_builds_in_one_process_are_independent(native_fmu, tmp_path):
    other = build_fmu(tmp_path / "Other.fmu", {"source.F0": 1.25, "drive_position": 0.1})
    steps = [DT] * 30
    with FmuHost(native_fmu, "a") as a, FmuHost(native_fmu, "b") as b, FmuHost(other, "c") as c:
        a.start({"source.F0": F0})
        b.start({"source.F0": 0.0})  # at rest: no input, the internal source (2 N by default) off
        c.start()
        rows = {name: [] for name in "abc"}
        for _ in steps:
            for name, host in zip("abc", (a, b, c)):
                host.step(DT)
                rows[name].append(host.real(REAL_OUTPUTS))
    for name, values in (("a", {"source.F0": F0}), ("b", {"source.F0": 0.0}),
                         ("c", {"source.F0": 1.25, "drive_position": 0.1})):
        table = np.array(rows[name])
        got = {n: table[:, i] for i, n in enumerate(REAL_OUTPUTS)}
        reference = native_outputs(default_values(values), steps)
        if name == "b":
            assert np.all(table == 0.0)
        else:
            assert max_deviation(got, reference) <= SAME_CALLS


def test_check_passes_for_both_runtimes(native_fmu, python_fmu, capsys):
    from granbeam.analysis.cli import main

    for path, runtime in ((native_fmu, "native"), (python_fmu, "python")):
        assert main(["fmu", "check", str(path), "--json"]) == 0
        report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
        assert report["ok"] and report["rollback_identical"] and report["serialized_identical"]
        assert report["runtime"] == runtime


def test_cli_builds_native_by_default(tmp_path, capsys):
    from granbeam.analysis.cli import main

    out = tmp_path / "cli.fmu"
    assert main(["fmu", "build", "--out", str(out), "--set", "modes=2"]) == 0
    assert "runtime native" in capsys.readouterr().out
    assert "binaries/linux64/GranularBeam.so" in zipfile.ZipFile(out).namelist()


# -- masters without Python ----------------------------------------------------------------------
def test_c_master_runs_with_an_empty_environment_and_passes_its_checks(master, unzipped, guid):
    done = subprocess.run([str(master), "check", str(library(unzipped)), guid], env={}, capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "0 failed" in done.stdout and "FAIL" not in done.stdout


@pytest.mark.parametrize("n_modes", [1, 3])
def test_c_master_outputs_equal_the_python_solver(master, unzipped, guid, n_modes):
    steps = 50
    done = subprocess.run([str(master), "run", str(library(unzipped)), guid, str(steps), repr(DT), repr(F0),
                           str(n_modes)], env={}, capture_output=True, text=True, timeout=120, check=True)
    table = np.array([[float(x) for x in line.split()] for line in done.stdout.splitlines()])
    got = {name: table[:, i] for i, name in enumerate(REAL_OUTPUTS)}
    # the master sets F_d = F0 sin(2 pi 350 t_k) at the start of step k, the internal source off
    reference = native_outputs(default_values({"modes": n_modes, "source.F0": 0.0}), [DT] * steps, forces(steps))
    assert max_deviation(got, reference) <= SAME_CALLS


def rss_kib(text: str, label: str) -> int:
    return int(next(line.split()[1] for line in text.splitlines() if line.startswith(label)))


def test_thousand_instantiate_free_cycles_leave_memory_flat(master, unzipped, guid):
    """RSS after 100 warm-up cycles and after 1000 more (1, 2 and 3 modes in turn, each
    initialized, stepped, its state taken and freed): a leak of 1 KiB a cycle would add 1000 KiB."""
    done = subprocess.run([str(master), "cycles", str(library(unzipped)), guid, "1100"], env={},
                          capture_output=True, text=True, timeout=300, check=True)
    growth = rss_kib(done.stdout, "rss_after_kib") - rss_kib(done.stdout, "rss_warm_kib")
    assert growth < 256, done.stdout


def test_c_master_under_valgrind_has_no_error(master, unzipped, guid):
    valgrind = shutil.which("valgrind")
    if valgrind is None:
        pytest.skip("no valgrind")
    done = subprocess.run([valgrind, "--error-exitcode=9", "--leak-check=full", "--errors-for-leak-kinds=definite",
                           str(master), "check", str(library(unzipped)), guid], env={}, capture_output=True,
                          text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "ERROR SUMMARY: 0 errors" in done.stderr


def test_libcosim_equals_fmpy(native_fmu):
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimManipulator import CosimManipulator
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy.CosimSlave import CosimLocalSlave

    steps = 40
    drive = forces(steps)
    execution = CosimExecution.from_step_size(step_size=round(DT * 1e9))
    beam = execution.add_local_slave(CosimLocalSlave(fmu_path=str(native_fmu), instance_name="beam"))
    refs = {v.name.decode(): v.reference for v in execution.slave_variables(beam)}
    manipulator = CosimManipulator.create_override()
    observer = CosimObserver.create_last_value()
    execution.add_manipulator(manipulator)
    execution.add_observer(observer)
    rows = []
    for force in drive:
        manipulator.slave_real_values(beam, [refs["F_d"]], [force])
        assert execution.step()
        rows.append(observer.last_real_values(beam, [refs[n] for n in REAL_OUTPUTS]))
    table = np.array(rows)
    got = {name: table[:, i] for i, name in enumerate(REAL_OUTPUTS)}
    assert max_deviation(got, run_fmpy(native_fmu, {}, [DT] * steps, drive)) <= SAME_CALLS


FRESH_HOST = """
import json, sys
import numpy as np
from fmpy import simulate_fmu
try:
    import granbeam.fmu_model  # noqa: F401
    raise SystemExit("granbeam is importable here")
except ImportError:
    pass
result = simulate_fmu(sys.argv[1], start_values={"source.F0": 2.0}, stop_time=60 * 5e-5, step_size=5e-5,
                      output_interval=5e-5, output=["midspan.deflection"])
print(json.dumps(list(result["midspan.deflection"][1:])))
"""


@pytest.mark.slow
def test_fmpy_in_a_fresh_venv_without_granbeam(native_fmu, fresh_fmpy_venv, tmp_path):
    """A virtual environment with fmpy (from PyPI, or the pip cache) and nothing of granbeam
    (tests/conftest.py installs it while this file's other tests run)."""
    python = fresh_fmpy_venv
    script = tmp_path / "host.py"
    script.write_text(FRESH_HOST)
    env = {"PATH": os.environ.get("PATH", "/usr/bin:/bin"), "HOME": str(tmp_path)}
    done = subprocess.run([str(python), str(script), str(native_fmu)], cwd=tmp_path, env=env, capture_output=True,
                          text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    got = np.array(json.loads(done.stdout))
    reference = native_outputs(default_values({"source.F0": F0}), [DT] * 60)["midspan.deflection"]
    assert np.max(np.abs(got - reference)) <= SAME_CALLS * np.max(np.abs(reference))


# -- the state machine and hostile calls (tests/c_master/fmi2_hostile.c) -------------------------
HOSTILE_SOURCE = Path(__file__).parent / "c_master" / "fmi2_hostile.c"
CC = shutil.which("cc") or shutil.which("gcc")


def hostile_master(unzipped: Path, out: Path, flags=()) -> Path:
    subprocess.run([CC, "-std=c99", "-g", "-O1", *flags, "-Wall", "-Wextra", "-Werror", f"-I{unzipped / 'sources'}",
                    "-o", str(out), str(HOSTILE_SOURCE), "-ldl", "-lm"], check=True)
    return out


def hostile_checks_pass(done: subprocess.CompletedProcess) -> int:
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    assert "\n0 failed" in done.stdout and "FAIL" not in done.stdout
    return done.stdout.count("PASS ")


@pytest.fixture(scope="module")
def hostile(unzipped, tmp_path_factory):
    if CC is None:
        pytest.skip("no C compiler")
    return hostile_master(unzipped, tmp_path_factory.mktemp("hostile") / "fmi2_hostile")


def test_every_call_in_every_state_and_the_hostile_calls(hostile, unzipped, guid):
    """Each of the 30 co-simulation calls in each of the six states (instantiated, initialization
    mode, step complete, step failed, terminated, error) against the standard's table in
    fmi2_hostile.c; then NaN, infinities, wrong references, NULL arrays, truncated and corrupted
    states, steps past the stop time and calls after an error: each an error status, every readable
    value unchanged, and fmi2SetFMUstate recovers the instance bit for bit."""
    done = subprocess.run([str(hostile), str(library(unzipped)), guid], env={}, capture_output=True, text=True,
                          timeout=300)
    assert hostile_checks_pass(done) > 400
    assert "PASS fmi2SetReal {beam.length = 0.7, load.order = 2.5}: fmi2Error naming load.order" in done.stdout


def test_hostile_master_under_sanitizers(unzipped, guid, tmp_path):
    """The FMU's sources and the hostile master both built with -fsanitize=address,undefined."""
    if CC is None:
        pytest.skip("no C compiler")
    flags = ["-fsanitize=address,undefined", "-fno-sanitize-recover=all"]
    sanitized = tmp_path / "sanitized.so"
    try:
        subprocess.run([CC, "-std=c99", "-g", "-O1", *flags, "-fPIC", "-shared", f"-I{unzipped / 'sources'}", "-o",
                        str(sanitized), str(unzipped / "sources" / UNIT[2]), "-lm"], check=True, capture_output=True)
        binary = hostile_master(unzipped, tmp_path / "fmi2_hostile_asan", flags)
    except subprocess.CalledProcessError:
        pytest.skip("the compiler cannot build with -fsanitize=address,undefined")
    done = subprocess.run([str(binary), str(sanitized), guid], capture_output=True, text=True, timeout=600,
                          env={"ASAN_OPTIONS": "detect_leaks=1"})
    hostile_checks_pass(done)


@pytest.mark.slow
def test_hostile_master_under_valgrind(hostile, unzipped, guid):
    if shutil.which("valgrind") is None:
        pytest.skip("no valgrind")
    done = subprocess.run(["valgrind", "--error-exitcode=9", "--leak-check=full", "--errors-for-leak-kinds=definite",
                           str(hostile), str(library(unzipped)), guid], env={}, capture_output=True, text=True,
                          timeout=900)
    hostile_checks_pass(done)
    assert "ERROR SUMMARY: 0 errors" in done.stderr


def test_sources_link_with_a_function_prefix_and_export_nothing_else(unzipped, tmp_path):
    """FMI2_FUNCTION_PREFIX (the official header's) renames every entry point; the model's
    functions have internal linkage (granbeam_fmi2.c), so no gb_* symbol is global."""
    if CC is None:
        pytest.skip("no C compiler")
    obj = tmp_path / "prefixed.o"
    subprocess.run([CC, "-std=c99", "-O2", "-c", "-Wall", "-Wextra", "-pedantic", "-Werror",
                    "-DFMI2_FUNCTION_PREFIX=GranularBeam_", f"-I{unzipped / 'sources'}", "-o", str(obj),
                    str(unzipped / "sources" / UNIT[2])], check=True)
    table = subprocess.run(["nm", "--defined-only", "-g", str(obj)], capture_output=True, text=True,
                           check=True).stdout.split("\n")
    names = [line.split()[-1] for line in table if line.strip()]
    assert names and all(n.startswith("GranularBeam_fmi2") for n in names), names


def fmutool_check(path: Path) -> subprocess.CompletedProcess:
    pytest.importorskip("fmu_manipulation_toolbox")
    return subprocess.run([sys.executable, "-c", "import sys; from fmu_manipulation_toolbox.cli.fmutool import "
                           "fmutool; sys.argv = ['fmutool', '-input', sys.argv[1], '-check']; fmutool()", str(path)],
                          capture_output=True, text=True, timeout=300)


def test_fmu_manipulation_toolbox_checks_pass(native_fmu):
    """FMU Manipulation Toolbox's -check: the FMI 2.0 XSD and its semantic checks."""
    done = fmutool_check(native_fmu)
    text = done.stdout + done.stderr
    assert done.returncode == 0, text
    assert "compliant with FMI-2.0" in text and "No semantic error against the FMI-2 standard" in text
