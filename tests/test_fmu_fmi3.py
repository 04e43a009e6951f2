"""The FMI 3.0 native FMU (``granbeam fmu build --fmi 3``), built into tmp_path and run by real
importers: fmpy (its FMI 3.0 support: validation, simulate_fmu, FMU3Slave) and the C master
tests/c_master/fmi3_master.c (dlopen, no Python in its process; plainly, under ASan/UBSan and
under valgrind).

Reference: the FMI 2.0 native FMU of the same build values, through the same kind of importer.
Both are the same C model behind two FMI layers, so their outputs agree to the bit on the same
calls; the bound held is the issue's, 1e-12 of each output's peak.
"""

from __future__ import annotations

import shutil
import subprocess
import zipfile
from pathlib import Path
from xml.etree import ElementTree

import numpy as np
import pytest

from granbeam.fmu_model.fmu import build_fmu
from granbeam.fmu_model.fmu.interface import OUTPUTS, VARIABLES, Kind
from granbeam.fmu_model.fmu.model_description import fmi3_variables
from granbeam.fmu_model.fmu.native_build import HEADER_LICENCE, HEADERS, UNIT
from granbeam.fmu_model.fmu.reference_check import max_deviation

pytestmark = pytest.mark.integration

DT = 5e-5  # s: 20 kHz
SAME_MODEL = 1e-12  # of each output's peak: one C model behind both layers (the bound)
MASTER_SOURCE = Path(__file__).parent / "c_master" / "fmi3_master.c"
CC = shutil.which("cc") or shutil.which("gcc")
BINARY = "binaries/x86_64-linux/GranularBeam.so"
REAL_OUTPUTS = [n for n in OUTPUTS if VARIABLES[[v.name for v in VARIABLES].index(n)].kind is Kind.REAL]


@pytest.fixture(scope="module")
def fmu3(tmp_path_factory):
    return build_fmu(tmp_path_factory.mktemp("fmi3") / "GranularBeam3.fmu", fmi=3)


@pytest.fixture(scope="module")
def fmu2(default_fmu):
    return default_fmu("native")


@pytest.fixture(scope="module")
def unzipped(fmu3, tmp_path_factory):
    folder = tmp_path_factory.mktemp("fmi3_unzipped")
    with zipfile.ZipFile(fmu3) as archive:
        archive.extractall(folder)
    return folder


@pytest.fixture(scope="module")
def token(unzipped):
    return ElementTree.parse(unzipped / "modelDescription.xml").getroot().get("instantiationToken")


def compile_master(unzipped: Path, out: Path, flags=()) -> Path:
    subprocess.run([CC, "-std=c99", "-g", "-O1", *flags, "-Wall", "-Wextra", "-Werror",
                    f"-I{unzipped / 'sources'}", "-o", str(out), str(MASTER_SOURCE), "-ldl", "-lm"], check=True)
    return out


@pytest.fixture(scope="module")
def master(unzipped, tmp_path_factory):
    if CC is None:
        pytest.skip("no C compiler")
    return compile_master(unzipped, tmp_path_factory.mktemp("master3") / "fmi3_master")


# -- what the FMU holds ----------------------------------------------------------------------
def test_zip_holds_sources_build_description_documentation_and_an_x86_64_linux_binary(fmu3):
    archive = zipfile.ZipFile(fmu3)
    names = set(archive.namelist())
    assert {BINARY, "documentation/index.html", "sources/buildDescription.xml", f"sources/{UNIT[3]}",
            "sources/fmi3_build.h", f"sources/{HEADER_LICENCE}", "sources/fmi3_cosimulation.c"} <= names
    assert {f"sources/{n}" for n in HEADERS[3]} <= names
    assert not any(n.startswith("binaries/linux64") or "fmi2" in n for n in names)
    build = ElementTree.fromstring(archive.read("sources/buildDescription.xml"))
    assert [e.get("name") for e in build.iter("SourceFile")] == [UNIT[3]]
    root = ElementTree.fromstring(archive.read("modelDescription.xml"))
    assert root.get("fmiVersion") == "3.0"
    cosim = root.find("CoSimulation").attrib
    assert cosim["mightReturnEarlyFromDoStep"] == "true" and cosim["canSerializeFMUState"] == "true"
    assert "FMI 3.0" in archive.read("documentation/index.html").decode()


def test_variables_are_the_fmi2_table_with_arrays(fmu3, fmu2):
    """Every FMI 2.0 variable is in the FMI 3.0 FMU, at the same reference, type, unit, range and start;
    gauge_positions and strain are arrays of 3 at the reference of their first element."""
    from fmpy import read_model_description

    three = {v.name: v for v in read_model_description(str(fmu3)).modelVariables}
    two = {v.name: v for v in read_model_description(str(fmu2)).modelVariables}
    assert three["time"].causality == "independent"
    for reference, variable, names in fmi3_variables():
        name = variable.name.partition("[")[0] if len(names) > 1 else variable.name
        got = three[name]
        assert got.valueReference == reference
        assert [int(d.start) for d in got.dimensions] == ([len(names)] if len(names) > 1 else [])
        first = two[names[0]]
        assert (got.causality, got.variability, got.unit, got.min, got.max) == \
               (first.causality, first.variability, first.unit, first.min, first.max)
        if first.start is not None:
            assert str(got.start).split() == [str(two[n].start) for n in names]
    assert three["gauge_positions"].valueReference == 16 and three["strain"].valueReference == 30
    assert len(three) == len(two) - 4 + 1  # two arrays of 3 in place of 6 scalars, and time


def test_binary_exports_only_fmi3_functions(unzipped):
    symbols = subprocess.run(["nm", "-D", "--defined-only", str(unzipped / BINARY)], capture_output=True,
                             text=True, check=True).stdout.split("\n")
    exported = [line.split()[-1] for line in symbols if " T " in line]
    assert exported and all(n.startswith("fmi3") for n in exported)
    assert {"fmi3DoStep", "fmi3GetFMUState", "fmi3SerializeFMUState", "fmi3InstantiateCoSimulation"} <= set(exported)


def test_sources_compile_alone_with_a_function_prefix(unzipped, tmp_path):
    """sources/ as a source-code FMU: the one unit, FMI3_FUNCTION_PREFIX, and nothing else exported."""
    if CC is None:
        pytest.skip("no C compiler")
    library = tmp_path / "prefixed.so"
    subprocess.run([CC, "-std=c99", "-O2", "-fPIC", "-shared", "-Wall", "-Wextra", "-pedantic", "-Werror",
                    "-DFMI3_FUNCTION_PREFIX=GranularBeam_", f"-I{unzipped / 'sources'}", "-o", str(library),
                    str(unzipped / "sources" / UNIT[3]), "-lm"], check=True)
    symbols = subprocess.run(["nm", "-D", "--defined-only", str(library)], capture_output=True, text=True,
                             check=True).stdout.split("\n")
    exported = [line.split()[-1] for line in symbols if " T " in line]
    assert exported and all(n.startswith("GranularBeam_fmi3") for n in exported)


def test_validates_in_fmpy(fmu3):
    from fmpy.validation import validate_fmu

    assert validate_fmu(str(fmu3)) == []


# -- numbers -------------------------------------------------------------------------------------
def route_program(sample_rate: float, hold: float):
    """The study's route program: the default scene's levels (generator V x 10 N/V) held ``hold`` s
    each at its frequency, at q = 1.05 (tests/test_fmu_native.py: period 1, 2, 4, chaos)."""
    from test_fmu_native import program_forces, scene_values

    scene, values = scene_values(1.05, 1, sample_rate)
    return values, program_forces(scene, sample_rate, hold)


def run_fmpy(path: Path, values: dict, forces: np.ndarray, dt: float, fmi: int) -> dict[str, np.ndarray]:
    """Real outputs after each step through fmpy's FMU2Slave or FMU3Slave, F_d set each step."""
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave
    from fmpy.fmi3 import FMU3Slave

    description = read_model_description(str(path))
    refs = {v.name: v.valueReference for v in description.modelVariables}
    folder = extract(str(path))
    cls = FMU2Slave if fmi == 2 else FMU3Slave
    fmu = cls(guid=description.guid, unzipDirectory=folder, modelIdentifier="GranularBeam",
              instanceName="route") if fmi == 2 else \
        cls(guid=description.instantiationToken, unzipDirectory=folder, modelIdentifier="GranularBeam",
            instanceName="route")
    fmu.instantiate()
    if fmi == 2:
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        set_real, set_int, set_bool = fmu.setReal, fmu.setInteger, fmu.setBoolean
    else:
        fmu.enterInitializationMode(startTime=0.0)
        set_real, set_int, set_bool = fmu.setFloat64, fmu.setInt32, fmu.setBoolean
    by_name = {v.name: v for v in VARIABLES}
    arrays: dict[str, list[float]] = {}
    for name, value in values.items():
        kind = by_name[name].kind
        if fmi == 3 and "[" in name:  # an array element: the array is set whole below
            arrays.setdefault(name.partition("[")[0], []).append(float(value))
        elif kind is Kind.REAL:
            set_real([refs[name]], [float(value)])
        elif kind is Kind.INTEGER:
            set_int([refs[name]], [int(value)])
        else:
            set_bool([refs[name]], [bool(value)])
    for name, elements in arrays.items():
        set_real([refs[name]], elements)  # nValues = len(elements)
    fmu.exitInitializationMode()
    if fmi == 2:
        out_refs = [refs[n] for n in REAL_OUTPUTS]
    else:
        out_refs = [refs[n] for n in ("midspan.deflection", "midspan.velocity", "modal.displacement", "strain",
                                      "bead_force")]
    rows, t = [], 0.0
    for force in forces:
        set_real([refs["F_d"]], [float(force)])
        if fmi == 2:
            fmu.doStep(currentCommunicationPoint=t, communicationStepSize=dt)
            rows.append(fmu.getReal(out_refs))
        else:
            result = fmu.doStep(currentCommunicationPoint=t, communicationStepSize=dt)
            assert not result[1]  # terminateSimulation: no escape on this program
            rows.append(fmu.getFloat64(out_refs, nValues=len(REAL_OUTPUTS)))
        t += dt
    fmu.terminate()
    fmu.freeInstance()
    shutil.rmtree(folder, ignore_errors=True)
    table = np.array(rows)
    return {name: table[:, i] for i, name in enumerate(REAL_OUTPUTS)}


def test_fmi3_outputs_equal_the_fmi2_fmu_on_the_route_program(fmu3, fmu2):
    """The default scene's five levels (period 1, 1, 2, 4 and chaos at q = 1.05), 20 ms each at
    10 kHz, with the bias and subharmonic of the FMI 2.0 route test: every output of the FMI 3.0 FMU
    within 1e-12 of its peak of the FMI 2.0 FMU's (the same C model: measured 0, bit for bit)."""
    rate = 10_000.0
    values, forces = route_program(rate, 0.02)
    two = run_fmpy(fmu2, values, forces, 1.0 / rate, 2)
    three = run_fmpy(fmu3, values, forces, 1.0 / rate, 3)
    assert max_deviation(three, two) <= SAME_MODEL
    assert np.max(np.abs(two["midspan.deflection"])) > 1e-5  # the beam moves (tens of um)


def test_simulate_fmu_reads_the_strain_array(fmu3, fmu2):
    from fmpy import simulate_fmu

    three = simulate_fmu(str(fmu3), start_values={"source.F0": 2.0}, stop_time=40 * DT, step_size=DT,
                         output_interval=DT, output=["midspan.deflection", "strain"])
    two = simulate_fmu(str(fmu2), start_values={"source.F0": 2.0}, stop_time=40 * DT, step_size=DT,
                       output_interval=DT, output=["midspan.deflection", "strain[1]", "strain[2]", "strain[3]"])
    assert np.array_equal(three["midspan.deflection"], two["midspan.deflection"])
    for i in range(3):
        assert np.array_equal(three["strain"][:, i], two[f"strain[{i + 1}]"])
    assert np.max(np.abs(two["strain[2]"])) > 0.0


def test_c_master_outputs_equal_the_fmi2_c_master(master, unzipped, token, fmu2, tmp_path):
    """The FMI 3.0 C master and the FMI 2.0 one (tests/c_master/granbeam_master.c), same drive, 1 and 3 modes."""
    with zipfile.ZipFile(fmu2) as archive:
        archive.extractall(tmp_path / "two")
    guid = ElementTree.parse(tmp_path / "two" / "modelDescription.xml").getroot().get("guid")
    master2 = tmp_path / "granbeam_master"
    subprocess.run([CC, "-std=c99", "-O2", f"-I{tmp_path / 'two' / 'sources'}", "-o", str(master2),
                    str(Path(__file__).parent / "c_master" / "granbeam_master.c"), "-ldl", "-lm"], check=True)
    for modes in ("1", "3"):
        three = subprocess.run([str(master), "run", str(unzipped / BINARY), token, "80", repr(DT), "2.0", modes],
                               env={}, capture_output=True, text=True, timeout=120, check=True).stdout
        two = subprocess.run([str(master2), "run", str(tmp_path / "two" / "binaries/linux64/GranularBeam.so"), guid,
                              "80", repr(DT), "2.0", modes], env={}, capture_output=True, text=True, timeout=120,
                             check=True).stdout
        a = np.array([[float(x) for x in line.split()] for line in three.splitlines()])
        b = np.array([[float(x) for x in line.split()] for line in two.splitlines()])
        assert a.shape == b.shape == (80, 7)
        assert np.max(np.abs(a - b) / np.max(np.abs(b), axis=0)) <= SAME_MODEL


# -- the state machine and hostile calls ----------------------------------------------------------
def checks_pass(done: subprocess.CompletedProcess) -> int:
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    assert "\n0 failed" in done.stdout and "FAIL" not in done.stdout
    return done.stdout.count("PASS ")


def test_every_call_in_every_state_and_the_hostile_calls(master, unzipped, token):
    """fmi3_master hostile: each FMI 3.0 call in each of the six states against the table of
    fmi3_master.c, then the hostile calls, each an error status with nothing changed."""
    done = subprocess.run([str(master), "hostile", str(unzipped / BINARY), token], env={}, capture_output=True,
                          text=True, timeout=300)
    assert checks_pass(done) > 300


def test_hostile_master_under_sanitizers(unzipped, token, tmp_path):
    """The FMU's sources and the master both built with -fsanitize=address,undefined."""
    if CC is None:
        pytest.skip("no C compiler")
    flags = ["-fsanitize=address,undefined", "-fno-sanitize-recover=all"]
    library = tmp_path / "sanitized.so"
    try:
        subprocess.run([CC, "-std=c99", "-g", "-O1", *flags, "-fPIC", "-shared", f"-I{unzipped / 'sources'}",
                        "-o", str(library), str(unzipped / "sources" / UNIT[3]), "-lm"], check=True,
                       capture_output=True)
        binary = compile_master(unzipped, tmp_path / "fmi3_master_asan", flags)
    except subprocess.CalledProcessError:
        pytest.skip("the compiler cannot build with -fsanitize=address,undefined")
    done = subprocess.run([str(binary), "hostile", str(library), token], capture_output=True, text=True,
                          timeout=600, env={"ASAN_OPTIONS": "detect_leaks=1"})
    checks_pass(done)


@pytest.mark.slow
def test_hostile_master_under_valgrind(master, unzipped, token):
    if shutil.which("valgrind") is None:
        pytest.skip("no valgrind")
    done = subprocess.run(["valgrind", "--error-exitcode=9", "--leak-check=full", "--errors-for-leak-kinds=definite",
                           str(master), "hostile", str(unzipped / BINARY), token], env={}, capture_output=True,
                          text=True, timeout=900)
    checks_pass(done)
    assert "ERROR SUMMARY: 0 errors" in done.stderr


def test_cli_builds_fmi3_and_refuses_it_for_pythonfmu(tmp_path, capsys):
    from granbeam.analysis.cli import main

    out = tmp_path / "cli3.fmu"
    assert main(["fmu", "build", "--fmi", "3", "--out", str(out)]) == 0
    assert "FMI 3.0" in capsys.readouterr().out
    assert BINARY in zipfile.ZipFile(out).namelist()
    with pytest.raises(SystemExit) as exit_info:
        main(["fmu", "build", "--fmi", "3", "--runtime", "python", "--out", str(tmp_path / "p.fmu")])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--fmi" in err and "Traceback" not in err
    with pytest.raises(SystemExit) as exit_info:
        main(["fmu", "build", "--fmi", "4", "--out", str(tmp_path / "q.fmu")])
    assert exit_info.value.code == 2
    assert not (tmp_path / "p.fmu").exists() and not (tmp_path / "q.fmu").exists()


def test_fmu_manipulation_toolbox_checks_pass(fmu3):
    """FMU Manipulation Toolbox's -check: the FMI 3.0 XSD and its semantic checks."""
    from test_fmu_native import fmutool_check

    done = fmutool_check(fmu3)
    text = done.stdout + done.stderr
    assert done.returncode == 0, text
    assert "compliant with FMI-3.0" in text and "No semantic error against the FMI-3 standard" in text


def test_check_refuses_the_fmi3_fmu_in_one_line(fmu3, capsys):
    from granbeam.analysis.cli import main

    with pytest.raises(SystemExit) as exit_info:
        main(["fmu", "check", str(fmu3)])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "FMI 3.0" in err and "Traceback" not in err
