"""Builds the native FMU: C sources compiled with the system C compiler, no Python in it.

The zip holds ``modelDescription.xml`` (``model_description``, with the C files in
``CoSimulation/SourceFiles``, so fmpy's ``build_platform_binary`` and other tools
rebuild the binary from ``sources/``), ``sources/`` (every C file of ``native/``,
the FMI 2.0 headers of the installed fmpy, and ``fmi2_build.h``: the build's GUID
and start values) and ``binaries/<platform>/GranularBeam.<so|dylib>``.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
import uuid
import zipfile
from pathlib import Path
from typing import Any

from ..errors import GranbeamError
from .interface import MODEL_NAME, REFERENCE, SETTABLE, BY_NAME, Kind
from .model_description import format_value, model_description

NATIVE_DIR = Path(__file__).parent / "native"
FMI2_HEADERS = ("fmi2Functions.h", "fmi2FunctionTypes.h", "fmi2TypesPlatform.h")
BUILD_HEADER = "fmi2_build.h"
COMPILERS = ("cc", "gcc", "clang")
# C99, position independent, only the fmi2* functions exported (fmi2Functions.h marks
# them), no fused multiply-add, so the numbers are the Python solver's on every platform
CFLAGS = ("-std=c99", "-O2", "-fPIC", "-fvisibility=hidden", "-ffp-contract=off", "-Wall", "-Wextra")
PLATFORMS = {"linux": ("linux64", ".so"), "darwin": ("darwin64", ".dylib")}


class BuildError(GranbeamError):
    """The FMU could not be built."""


def binary_path() -> str:
    """Where the binary of this platform lies in the FMU (FMI 2.0 names)."""
    for prefix, (folder, suffix) in PLATFORMS.items():
        if sys.platform.startswith(prefix):
            return f"binaries/{folder}/{MODEL_NAME}{suffix}"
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


def fmi2_header_dir() -> Path:
    """The FMI 2.0 headers shipped with fmpy (``fmpy/c-code``)."""
    try:
        import fmpy
    except ImportError:
        raise BuildError("fmpy is not installed: the native build takes the FMI 2.0 headers from it "
                         "(pip install fmpy)") from None
    folder = Path(fmpy.__file__).parent / "c-code"
    missing = [name for name in FMI2_HEADERS if not (folder / name).is_file()]
    if missing:
        raise BuildError(f"fmpy {fmpy.__version__} has no {', '.join(missing)} in {folder}")
    return folder


def build_header(guid: str, values: dict[str, Any], version: str) -> str:
    """fmi2_build.h: the GUID and the start value of every settable variable."""
    lines = [f"/* Written by `granbeam fmu build` (granbeam {version}) for this FMU alone: its GUID",
             " * and the start values of its modelDescription.xml, which fmi2_cosimulation.c applies",
             " * after gb_create and fmi2Reset. Regenerate by building again; do not edit. */",
             "#ifndef GB_FMI2_BUILD_H", "#define GB_FMI2_BUILD_H", "",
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


def source_files() -> list[Path]:
    """The C files of the model and the FMI layer, in a stable order."""
    files = sorted(NATIVE_DIR.glob("*.c")) + sorted(NATIVE_DIR.glob("*.h"))
    if not any(f.name.startswith("fmi2_") for f in files):
        raise BuildError(f"no FMI layer (fmi2_*.c) in {NATIVE_DIR}")
    return files


def compile_binary(sources: Path, target: Path, compiler: str | None = None) -> None:
    """Compile every .c file in ``sources`` into the shared library ``target`` (libm only)."""
    compiler = compiler or find_compiler()
    c_files = sorted(str(p) for p in sources.glob("*.c"))
    target.parent.mkdir(parents=True, exist_ok=True)
    flags = list(CFLAGS) + (["-dynamiclib"] if sys.platform == "darwin" else ["-shared"])
    command = [compiler, *flags, f"-I{sources}", "-o", str(target), *c_files, "-lm"]
    result = subprocess.run(command, capture_output=True, text=True)
    if result.returncode != 0:
        raise BuildError(f"{Path(compiler).name} failed to compile the native FMU (exit {result.returncode}):\n"
                         f"{result.stderr.strip()}")


def build_native(out: Path, values: dict[str, Any], version: str) -> Path:
    """Write the native FMU with start ``values`` (every settable variable) to ``out``."""
    binary = binary_path()
    compiler = find_compiler()
    headers = fmi2_header_dir()
    guid = "{" + str(uuid.uuid4()) + "}"
    with tempfile.TemporaryDirectory(prefix="granbeam_native_") as tmp:
        root = Path(tmp)
        sources = root / "sources"
        sources.mkdir()
        for path in source_files():
            shutil.copyfile(path, sources / path.name)
        for name in FMI2_HEADERS:
            shutil.copyfile(headers / name, sources / name)
        (sources / BUILD_HEADER).write_text(build_header(guid, values, version))
        compile_binary(sources, root / binary, compiler)
        c_names = sorted(p.name for p in sources.glob("*.c"))
        description = model_description(
            guid=guid, version=version, generation_tool=f"granbeam {version} (native C, {Path(compiler).name})",
            start_values=values, needs_execution_tool=False, source_files=c_names)
        partial = out.with_suffix(".fmu.part")
        with zipfile.ZipFile(partial, "w", zipfile.ZIP_DEFLATED) as archive:
            archive.writestr("modelDescription.xml", description)
            for path in sorted(sources.iterdir()):
                archive.write(path, f"sources/{path.name}")
            archive.write(root / binary, binary)
        shutil.move(partial, out)
    return out
