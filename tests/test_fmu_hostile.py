"""`granbeam fmu check` on crafted FMUs: each refused with exit 2 and one line, in bounded
time and memory, nothing extracted outside its folder, and a crashing binary contained in
the checking child.

Every crafted FMU is made here from a real one built by `granbeam fmu build` (the zip
rewritten member by member), or from a stub shared library compiled here with the
system C compiler; each command runs in a child under an address-space limit
(tests/hostile_run.py) and its peak resident memory is measured.
"""

from __future__ import annotations

import math
import shutil
import struct
import subprocess
import zipfile
import zlib
from pathlib import Path

import pytest

from hostile_run import assert_refused, run_bounded

# A refused FMU is refused from the zip's directory and the XML's first bytes: the command
# imports fmpy and numpy (about 0.1 GB resident, measured); 0.6 GB is far below the 4 GB a
# bomb would inflate to and far above what the check itself holds.
MAX_RSS = 600 * 2**20
FMI2_FUNCTIONS = (
    "fmi2GetTypesPlatform", "fmi2GetVersion", "fmi2SetDebugLogging", "fmi2Instantiate", "fmi2FreeInstance",
    "fmi2SetupExperiment", "fmi2EnterInitializationMode", "fmi2ExitInitializationMode", "fmi2Terminate",
    "fmi2Reset", "fmi2GetReal", "fmi2GetInteger", "fmi2GetBoolean", "fmi2GetString", "fmi2SetReal",
    "fmi2SetInteger", "fmi2SetBoolean", "fmi2SetString", "fmi2GetFMUstate", "fmi2SetFMUstate",
    "fmi2FreeFMUstate", "fmi2SerializedFMUstateSize", "fmi2SerializeFMUstate", "fmi2DeSerializeFMUstate",
    "fmi2GetDirectionalDerivative", "fmi2SetRealInputDerivatives", "fmi2GetRealOutputDerivatives",
    "fmi2DoStep", "fmi2CancelStep", "fmi2GetStatus", "fmi2GetRealStatus", "fmi2GetIntegerStatus",
    "fmi2GetBooleanStatus", "fmi2GetStringStatus",
)


@pytest.fixture(scope="module")
def good_fmu(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("good")
    done = run_bounded(["fmu", "build", "--out", "good.fmu"], folder, timeout=300)
    assert done.status == 0, done.stderr
    return folder / "good.fmu"


def _members(path: Path) -> list[tuple[zipfile.ZipInfo, bytes]]:
    with zipfile.ZipFile(path) as archive:
        return [(info, archive.read(info)) for info in archive.infolist()]


def _binary_name(members) -> str:
    return next(info.filename for info, _ in members if info.filename.startswith("binaries/linux64/"))


def _rewrite(good: Path, out: Path, replace: dict[str, bytes] | None = None, extra: dict[str, bytes] | None = None) -> Path:
    with zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as archive:
        for info, data in _members(good):
            archive.writestr(info.filename, (replace or {}).get(info.filename, data))
        for name, data in (extra or {}).items():
            archive.writestr(name, data)
    return out


def _check(path: Path, *needles: str) -> str:
    done = run_bounded(["fmu", "check", path.name], path.parent, timeout=120)
    line = assert_refused(done, *needles)
    assert done.peak_rss < MAX_RSS, done.peak_rss
    return line


def test_member_climbing_out_is_refused_before_extraction(good_fmu, tmp_path):
    fmu = _rewrite(good_fmu, tmp_path / "climb.fmu", extra={"../../escaped.txt": b"out of the folder"})
    _check(fmu, "'..'", "refused")
    assert not (tmp_path.parent / "escaped.txt").exists() and not (tmp_path / "escaped.txt").exists()


def test_entity_expansion_bomb_is_refused(good_fmu, tmp_path):
    # billion laughs: 10 levels of 10 references, 1e10 'lol's if a parser expanded them
    entities = "".join(f'<!ENTITY l{i} "{("&l%d;" % (i - 1)) * 10 if i else "lol"}">' for i in range(10))
    xml = f'<?xml version="1.0"?><!DOCTYPE fmiModelDescription [{entities}]>' \
          '<fmiModelDescription fmiVersion="2.0" modelName="&l9;"/>'
    fmu = _rewrite(good_fmu, tmp_path / "laughs.fmu", replace={"modelDescription.xml": xml.encode()})
    _check(fmu, "DOCTYPE", "refused")


def test_a_declaration_hidden_in_utf16_is_refused(good_fmu, tmp_path):
    """The same bomb encoded in UTF-16, where '<!ENTITY' does not show in the raw bytes: refused
    as not UTF-8 (FMI requires UTF-8) before any parser sees it."""
    entities = "".join(f'<!ENTITY l{i} "{("&l%d;" % (i - 1)) * 10 if i else "lol"}">' for i in range(10))
    xml = f'<?xml version="1.0" encoding="UTF-16"?><!DOCTYPE fmiModelDescription [{entities}]>' \
          '<fmiModelDescription fmiVersion="2.0" modelName="&l9;"/>'
    fmu = _rewrite(good_fmu, tmp_path / "laughs16.fmu", replace={"modelDescription.xml": xml.encode("utf-16")})
    _check(fmu, "not UTF-8", "refused")


def test_external_entity_is_refused(good_fmu, tmp_path):
    secret = tmp_path / "secret.txt"
    secret.write_text("do not read me")
    original = dict((i.filename, d) for i, d in _members(good_fmu))["modelDescription.xml"].decode()
    body = original.split("?>", 1)[1]
    xml = (f'<?xml version="1.0"?><!DOCTYPE x [<!ENTITY leak SYSTEM "file://{secret}">]>'
           + body.replace('description="', 'description="&leak;', 1))
    fmu = _rewrite(good_fmu, tmp_path / "xxe.fmu", replace={"modelDescription.xml": xml.encode()})
    line = _check(fmu, "ENTITY")
    assert "do not read me" not in line


def test_binary_that_is_not_elf_is_refused(good_fmu, tmp_path):
    binary = _binary_name(_members(good_fmu))
    fmu = _rewrite(good_fmu, tmp_path / "text.fmu", replace={binary: b"#!/bin/sh\necho not a library\n"})
    _check(fmu, "not an ELF shared library")


def _stub_library(tmp_path: Path, functions, instantiate_body: str) -> bytes:
    compiler = shutil.which("cc") or shutil.which("gcc")
    if compiler is None:
        pytest.skip("no C compiler")
    lines = ["#include <stddef.h>"]
    for name in functions:
        if name in ("fmi2GetTypesPlatform", "fmi2GetVersion"):
            lines.append(f'const char *{name}(void) {{ return "{"default" if "Types" in name else "2.0"}"; }}')
        elif name == "fmi2Instantiate":
            lines.append(f"void *{name}(void) {{ {instantiate_body} }}")
        else:
            lines.append(f"int {name}(void) {{ return 0; }}")
    source = tmp_path / "stub.c"
    source.write_text("\n".join(lines) + "\n")
    library = tmp_path / "stub.so"
    subprocess.run([compiler, "-shared", "-fPIC", "-o", str(library), str(source)], check=True)
    return library.read_bytes()


def test_binary_lacking_an_fmi_function_is_refused(good_fmu, tmp_path):
    members = _members(good_fmu)
    stub = _stub_library(tmp_path, [f for f in FMI2_FUNCTIONS if f != "fmi2DoStep"], "return NULL;")
    fmu = _rewrite(good_fmu, tmp_path / "partial.fmu", replace={_binary_name(members): stub})
    _check(fmu, "lacks an FMI function", "fmi2DoStep")


def test_crashing_binary_is_contained_in_the_child(good_fmu, tmp_path):
    members = _members(good_fmu)
    stub = _stub_library(tmp_path, FMI2_FUNCTIONS, "*(volatile int *)0 = 1; return NULL;")
    fmu = _rewrite(good_fmu, tmp_path / "crash.fmu", replace={_binary_name(members): stub})
    _check(fmu, "crashed the checking process", "SIGSEGV", "unharmed")


class _ZerosDeflater:
    """Deflates 16 MiB blocks of zeros by repeating one block compressed once with a full
    flush (byte-aligned, no reference back): the stream a deflater would write, without
    deflating 4 GiB in the test."""

    chunk = bytes(2**24)

    def __init__(self) -> None:
        deflater = zlib.compressobj(9, zlib.DEFLATED, -15)
        self.block = deflater.compress(self.chunk) + deflater.flush(zlib.Z_FULL_FLUSH)

    def compress(self, data: bytes) -> bytes:
        assert data == self.chunk
        return self.block

    def flush(self) -> bytes:
        return b"\x03\x00"  # the final, empty, fixed-Huffman block


def test_zip_bomb_is_refused_from_the_directory(good_fmu, tmp_path):
    """One real 4 GiB member of zeros, deflated into about 4 MB (its CRC and sizes true):
    refused from the zip's directory, nothing inflated (the peak RSS stays at the imports')."""
    out = tmp_path / "bomb.fmu"
    size = 4 * 2**30
    _rewrite(good_fmu, out)
    deflater = _ZerosDeflater()
    with zipfile.ZipFile(out, "a", zipfile.ZIP_DEFLATED) as archive:
        info = zipfile.ZipInfo("resources/zeros.bin")
        info.compress_type = zipfile.ZIP_DEFLATED
        with archive.open(info, "w", force_zip64=True) as member:
            member._compressor = deflater  # zipfile's writer keeps the CRC and sizes
            for _ in range(size // len(deflater.chunk)):
                member.write(deflater.chunk)
    assert out.stat().st_size < 8 * 2**20  # a few MB on disk
    with zipfile.ZipFile(out) as archive, archive.open("resources/zeros.bin") as member:
        assert member.read(2**20) == bytes(2**20)  # a real deflate stream of zeros
    _check(out, "inflates to 4294967296 bytes")


def test_member_lying_about_its_size_is_stopped_while_streaming(good_fmu, tmp_path):
    """A member whose directory entry says 100 bytes but whose data inflates to 64 MiB:
    the extraction stops at the declared size (the child reports it as damage)."""
    out = tmp_path / "liar.fmu"
    payload = zlib.compressobj(9, zlib.DEFLATED, -15)
    data = payload.compress(bytes(64 * 2**20)) + payload.flush()
    _rewrite(good_fmu, out, extra={"resources/liar.bin": b"x" * 100})
    blob = bytearray(out.read_bytes())
    with zipfile.ZipFile(out) as archive:
        info = archive.getinfo("resources/liar.bin")
    # swap the member's compressed data for the 64 MiB stream, keeping its declared file size:
    # rebuild the archive by hand from the local header on
    start = info.header_offset
    name_length, extra_length = struct.unpack("<HH", blob[start + 26:start + 30])
    data_start = start + 30 + name_length + extra_length
    tail = blob[data_start + info.compress_size:]
    grown = len(data) - info.compress_size
    new = blob[:data_start] + data + tail
    struct.pack_into("<I", new, start + 18, len(data))  # local header: compressed size
    # central directory: that entry's compressed size, and the offset of the directory itself
    end = new.rfind(b"PK\x05\x06")
    directory_offset = struct.unpack("<I", new[end + 16:end + 20])[0] + grown
    struct.pack_into("<I", new, end + 16, directory_offset)
    position = directory_offset
    while True:
        position = new.find(b"PK\x01\x02", position)
        length = struct.unpack("<H", new[position + 28:position + 30])[0]
        if new[position + 46:position + 46 + length] == b"resources/liar.bin":
            struct.pack_into("<I", new, position + 20, len(data))
            break
        position += 4
    out.write_bytes(bytes(new))
    _check(out, "liar.bin")


# -- the pythonfmu FMU held to the native FMU's state machine and bounded work ---------------

class _RawSlave:
    """The pythonfmu FMU in fmpy's low-level FMU2Slave, instantiated and nothing more, with a
    logger that keeps every message."""

    def __init__(self, path: Path, folder: Path) -> None:
        from fmpy import calloc, extract, free, read_model_description
        from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                               fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)

        self.description = read_model_description(str(path))
        self.refs = {v.name: v.valueReference for v in self.description.modelVariables}
        self.messages: list[tuple[int, str]] = []
        callbacks = fmi2CallbackFunctions()
        callbacks.logger = fmi2CallbackLoggerTYPE(
            lambda env, name, status, category, message: self.messages.append((status, message.decode())))
        callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        self.callbacks = callbacks
        self.fmu = FMU2Slave(guid=self.description.guid, unzipDirectory=extract(str(path), str(folder)),
                             modelIdentifier=self.description.coSimulation.modelIdentifier, instanceName="hostile")
        self.fmu.instantiate(callbacks=callbacks)

    def refused(self, call, *args) -> str:
        """``call`` must fail with a status of fmi2Error or worse (the wrapper's fmi2Fatal) and a
        message; returns the message."""
        from fmpy.fmi1 import FMICallException

        before = len(self.messages)
        with pytest.raises(FMICallException) as caught:
            call(*args)
        assert caught.value.status >= 3, caught.value.status  # fmi2Error = 3, fmi2Fatal = 4
        logged = [m for _, m in self.messages[before:]]
        assert logged, "no message logged"
        return " ".join(logged)

    def close(self) -> None:
        self.fmu.freeInstance()


@pytest.fixture(scope="module")
def python_fmu(default_fmu) -> Path:
    return default_fmu("python")


@pytest.fixture()
def raw(python_fmu, tmp_path):
    slave = _RawSlave(python_fmu, tmp_path / "unzipped")
    yield slave
    slave.close()


def test_pythonfmu_refuses_calls_out_of_the_state_machine(raw):
    message = raw.refused(raw.fmu.terminate)
    assert "fmi2Terminate is not allowed when the FMU is instantiated" in message
    message = raw.refused(raw.fmu.exitInitializationMode)
    assert "fmi2ExitInitializationMode is not allowed" in message
    message = raw.refused(raw.fmu.doStep, 0.0, 5e-5)
    assert "fmi2DoStep is not allowed when the FMU is instantiated" in message
    # the refusals left the instance usable: the ordinary sequence goes through
    raw.fmu.setupExperiment(None, 0.0)
    raw.fmu.enterInitializationMode()
    raw.refused(raw.fmu.enterInitializationMode)  # twice
    raw.fmu.exitInitializationMode()
    raw.fmu.doStep(0.0, 5e-5)
    raw.fmu.terminate()
    raw.refused(raw.fmu.doStep, 5e-5, 5e-5)  # after terminate
    raw.refused(raw.fmu.setReal, [raw.refs["F_d"]], [1.0])


def test_pythonfmu_refuses_a_nan_input_with_an_error(raw):
    raw.fmu.setupExperiment(None, 0.0)
    raw.fmu.enterInitializationMode()
    raw.fmu.exitInitializationMode()
    message = raw.refused(raw.fmu.setReal, [raw.refs["F_d"]], [float("nan")])
    assert "F_d" in message and "finite" in message
    raw.fmu.doStep(0.0, 5e-5)  # the previous value kept, the instance goes on


def test_pythonfmu_bounds_the_work_of_one_step(raw):
    """doStep(t, 1e12) (4e17 internal steps: years of work) and a step past the declared stop
    time are refused before the solver runs, each with its message; the instance goes on."""
    raw.fmu.setupExperiment(None, 0.0, stopTime=10.0)
    raw.fmu.enterInitializationMode()
    raw.fmu.exitInitializationMode()
    raw.fmu.doStep(0.0, 5e-5)
    message = raw.refused(raw.fmu.doStep, 5e-5, 1e12)
    assert "stop time 10.0" in message
    message = raw.refused(raw.fmu.doStep, 5e-5, 9.0)  # inside the stop time, past the per-call budget
    assert "internal steps" in message and "split the step" in message
    raw.fmu.doStep(5e-5, 5e-5)  # the instance goes on
    assert math.isfinite(raw.fmu.getReal([raw.refs["midspan.deflection"]])[0])


def test_scene_plant_fmu_gets_the_same_archive_checks(good_fmu, tmp_path):
    """`granbeam run` with a scene whose plant.fmu holds a member climbing out: refused by the
    same archive checks before the FMU is extracted or loaded, and no log is left."""
    _rewrite(good_fmu, tmp_path / "climb.fmu", extra={"../../escaped.txt": b"out of the folder"})
    text = (Path(__file__).resolve().parents[1] / "scenes" / "ideal-chain.toml").read_text()
    scene = tmp_path / "fmu-scene.toml"
    scene.write_text(text.replace('preset = "experiment-h45"', 'kind = "fmu"\nfmu = "climb.fmu"\npreset = "experiment-h45"', 1))
    done = run_bounded(["run", str(scene), "--out", "x.mcap"], tmp_path, timeout=120)
    assert_refused(done, "'..'", "refused")
    assert not (tmp_path.parent / "escaped.txt").exists()
    assert not (tmp_path / "x.mcap").exists()
