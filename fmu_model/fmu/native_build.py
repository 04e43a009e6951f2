"""Builds the native FMU, FMI 2.0 or FMI 3.0: C sources compiled with the system C compiler, no Python in it.

The zip holds ``modelDescription.xml`` (``model_description``), ``documentation/index.html``
(``documentation``), ``sources/`` and the binary of this platform:

- FMI 2.0: ``binaries/<linux64|darwin64>/GranularBeam.<so|dylib>``; the modelDescription's
  ``CoSimulation/SourceFiles`` names ``granbeam_fmi2.c``, so fmpy's ``build_platform_binary``
  and other tools rebuild the binary from ``sources/``;
- FMI 3.0: ``binaries/<x86_64-linux|...>/GranularBeam.<so|dylib>`` and
  ``sources/buildDescription.xml`` naming ``granbeam_fmi3.c``.

``sources/`` holds the model (``beam_*``), the layer of that FMI version, its one-file
translation unit ``granbeam_fmi<N>.c`` (the only file to compile: it includes the others,
so that only the fmi* entry points have external linkage), the official FMI headers of
that version kept in ``native/fmi2`` and ``native/fmi3`` with their licence, and
``fmi<N>_build.h`` (the build's GUID or instantiation token, and start values).
"""

from __future__ import annotations

import os
import platform
import shutil
import subprocess
import sys
import tempfile
import uuid
import zipfile
from pathlib import Path
from typing import Any

from ..errors import GranbeamError
from .documentation import documentation_html
from .interface import MODEL_NAME, REFERENCE, SETTABLE, BY_NAME, Kind
from .model_description import build_description_fmi3, format_value, model_description, model_description_fmi3

NATIVE_DIR = Path(__file__).parent / "native"
FMI_VERSIONS = (2, 3)
HEADERS = {2: ("fmi2Functions.h", "fmi2FunctionTypes.h", "fmi2TypesPlatform.h"),
           3: ("fmi3Functions.h", "fmi3FunctionTypes.h", "fmi3PlatformTypes.h")}
FMI2_HEADERS = HEADERS[2]
HEADER_LICENCE = "FMI-headers-LICENSE.txt"  # name in sources/ of native/fmi<N>/LICENSE.txt
MODEL_FILES = ("beam_internal.h", "beam_model.h", "beam_kernels.c", "beam_memory.c", "beam_model.c",
               "beam_solver.c", "beam_system.c", "fmi_shared.h")
LAYER = {2: "fmi2_cosimulation.c", 3: "fmi3_cosimulation.c"}
UNIT = {2: "granbeam_fmi2.c", 3: "granbeam_fmi3.c"}  # the one file compiled
BUILD_HEADER = {2: "fmi2_build.h", 3: "fmi3_build.h"}
COMPILERS = ("cc", "gcc", "clang")
# C99, position independent, only the fmi* functions exported (the unit gives everything
# else internal linkage; the headers mark the entry points visible), no fused multiply-add,
# so the numbers are the Python solver's on every platform
CFLAGS = ("-std=c99", "-O2", "-fPIC", "-fvisibility=hidden", "-ffp-contract=off", "-Wall", "-Wextra")
PLATFORMS = {"linux": ("linux64", "linux", ".so"), "darwin": ("darwin64", "darwin", ".dylib")}
FMI3_MACHINES = {"x86_64": "x86_64", "amd64": "x86_64", "aarch64": "aarch64", "arm64": "aarch64"}


class BuildError(GranbeamError):
    """The FMU could not be built."""


def binary_path(fmi: int = 2) -> str:
    """Where the binary of this platform lies in the FMU (FMI 2.0 or FMI 3.0 folder names)."""
    for prefix, (folder2, system, suffix) in PLATFORMS.items():
        if sys.platform.startswith(prefix):
            if fmi == 2:
                return f"binaries/{folder2}/{MODEL_NAME}{suffix}"
            machine = FMI3_MACHINES.get(platform.machine().lower())
            if machine is None:
                raise BuildError(f"the FMI 3.0 platform tuple of machine {platform.machine()} is not known here: "
                                 "compile sources/ for it (docs/fmu.md)")
            return f"binaries/{machine}-{system}/{MODEL_NAME}{suffix}"
    raise BuildError(f"the native FMU is compiled here for Linux and macOS only, not {sys.platform}: build it "
                     "on one of those, or compile its sources/ with the platform's compiler (docs/fmu.md)")


def find_compiler() -> str:
    """The C compiler: $CC, else the first of cc, gcc, clang on PATH."""
    named = os.environ.get("CC")
    if named:
        path = shutil.which(named)
        if path is None:
            raise BuildError(f"C compiler CC={named} not found: install it or set CC to a C99 compiler")
        return path
    for name in COMPILERS:
        path = shutil.which(name)
        if path is not None:
            return path
    raise BuildError("no C compiler found (cc, gcc or clang on PATH, or CC): install one, e.g. "
                     "apt-get install gcc, or build with --runtime python")


def build_header(guid: str, values: dict[str, Any], version: str, fmi: int = 2) -> str:
    """fmi<N>_build.h: the GUID (FMI 3.0: instantiation token) and the start value of every settable variable."""
    guard = f"GB_FMI{fmi}_BUILD_H"
    lines = [f"/* Written by `granbeam fmu build` (granbeam {version}) for this FMU alone: its GUID",
             f" * and the start values of its modelDescription.xml, which {LAYER[fmi]} applies",
             " * after creating the model and after a reset. Regenerate by building again; do not edit. */",
             f"#ifndef {guard}", f"#define {guard}", "",
             f'#define GB_BUILD_GUID "{guid}"', "",
             "static const unsigned int gb_build_vr[] = {"]
    lines += [f"    {REFERENCE[name]},  /* {name} */" for name in SETTABLE]
    lines += ["};", "", "/* Integer and Boolean values as doubles (exact) */",
              "static const double gb_build_value[] = {"]
    for name in SETTABLE:
        kind = BY_NAME[name].kind
        value = values[name]
        text = format_value(kind, value) if kind is Kind.REAL else str(int(value))
        lines.append(f"    {text},  /* {name} */")
    lines += ["};", "", "#endif", ""]
    return "\n".join(lines)


def source_files(fmi: int = 2) -> list[Path]:
    """The files of sources/ that come from native/: the model, the layer, the unit, the headers."""
    files = [NATIVE_DIR / name for name in (*MODEL_FILES, LAYER[fmi], UNIT[fmi])]
    files += [NATIVE_DIR / f"fmi{fmi}" / name for name in HEADERS[fmi]]
    missing = [str(p) for p in files if not p.is_file()]
    if missing:
        raise BuildError(f"the native FMU's sources are incomplete: no {', '.join(missing)}")
    return files


def compile_binary(sources: Path, target: Path, compiler: str | None = None, fmi: int = 2) -> None:
    """Compile the unit of ``sources`` (it includes the other files) into the shared library ``target`` (libm only)."""
    compiler = compiler or find_compiler()
    target.parent.mkdir(parents=True, exist_ok=True)
    flags = list(CFLAGS) + (["-dynamiclib"] if sys.platform == "darwin" else ["-shared"])
    command = [compiler, *flags, f"-I{sources}", "-o", str(target), str(sources / UNIT[fmi]), "-lm"]
    result = subprocess.run(command, capture_output=True, text=True)
    if result.returncode != 0:
        raise BuildError(f"{Path(compiler).name} failed to compile the native FMU (exit {result.returncode}):\n"
                         f"{result.stderr.strip()}")


def build_native(out: Path, values: dict[str, Any], version: str, fmi: int = 2) -> Path:
    """Write the native FMU of FMI version ``fmi`` (2 or 3) with start ``values`` (every settable variable) to ``out``."""
    if fmi not in FMI_VERSIONS:
        raise BuildError(f"--fmi = {fmi} is out of range: allowed 2 or 3")
    binary = binary_path(fmi)
    compiler = find_compiler()
    guid = "{" + str(uuid.uuid4()) + "}"
    with tempfile.TemporaryDirectory(prefix="granbeam_native_") as tmp:
        root = Path(tmp)
        sources = root / "sources"
        sources.mkdir()
        for path in source_files(fmi):
            shutil.copyfile(path, sources / path.name)
        shutil.copyfile(NATIVE_DIR / f"fmi{fmi}" / "LICENSE.txt", sources / HEADER_LICENCE)
        (sources / BUILD_HEADER[fmi]).write_text(build_header(guid, values, version, fmi))
        if fmi == 3:
            (sources / "buildDescription.xml").write_bytes(build_description_fmi3([UNIT[3]]))
        compile_binary(sources, root / binary, compiler, fmi)
        tool = f"granbeam {version} (native C, {Path(compiler).name})"
        if fmi == 2:
            description = model_description(guid=guid, version=version, generation_tool=tool, start_values=values,
                                            needs_execution_tool=False, source_files=[UNIT[2]])
        else:
            description = model_description_fmi3(token=guid, version=version, generation_tool=tool,
                                                 start_values=values)
        partial = out.with_suffix(".fmu.part")
        with zipfile.ZipFile(partial, "w", zipfile.ZIP_DEFLATED) as archive:
            archive.writestr("modelDescription.xml", description)
            archive.writestr("documentation/index.html", documentation_html(values, f"{fmi}.0"))
            for path in sorted(sources.iterdir()):
                archive.write(path, f"sources/{path.name}")
            archive.write(root / binary, binary)
        shutil.move(partial, out)
    return out
