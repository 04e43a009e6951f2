"""``granbeam fmu build``: the native FMU (default) or the pythonfmu FMU, one interface.

Both FMUs get the same modelDescription.xml interface (``model_description``, from
``interface``), so a master swaps one for the other. ``Runtime.NATIVE``: the beam in
C, compiled at build time (``native_build``); no Python on the importing machine.
``Runtime.PYTHON``: pythonfmu's wrapper around ``slave.GranularBeamSlave``.

The pythonfmu FMU carries a two-line slave script, not the model: it imports the
installed granbeam package (``fmu_model``), so the importing Python needs
granbeam installed. That keeps one copy of the solver, lets numba reuse its
on-disk cache of the kernels (a bundled copy would be unpacked to a new
temporary folder at every instantiation and recompile), and keeps numba code
out of the slave script, which the wrapper re-executes from a string (its
functions then have no source file and ``cache=True`` fails). Every build
gets its own module name: the wrapper imports the script by name into the
host's ``sys.modules``, so two FMUs with the same name in one process would
share the first one's class.
"""

from __future__ import annotations

import enum
import sys
import tempfile
import uuid
import zipfile
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

from ..errors import ParameterError
from ..output_files import temporary_path
from .interface import MODEL_NAME, REFERENCE
from .fmu_computation import NO_RECORDING, FmuComputation
from .model_description import model_description
from .native_build import BuildError, build_native
from .validation import resolve

__all__ = ["BuildError", "Runtime", "build_fmu", "resolve_defaults"]
TESTED_PYTHONFMU = ("0.7.0",)  # wrapper behaviour the slave relies on (see slave.py)

_SCRIPT = '''"""granbeam co-simulation slave, build {build_id} (written by `granbeam fmu build`).

The model is the installed granbeam package: the Python that imports this FMU
needs granbeam {version} installed. Keep numba code out of this file.
"""
import sys as _sys

try:
    from granbeam.fmu_model.fmu.slave import GranularBeamSlave as _Slave
except ImportError as _error:
    _MESSAGE = ("granbeam FMU: the granbeam package (fmu_model) cannot be imported in "
                + _sys.executable + ": " + str(_error) + "; install granbeam {version} there")
    print(_MESSAGE, file=_sys.stderr)
    raise ImportError(_MESSAGE) from _error


# the wrapper releases a reference to this module's dict per instantiation that
# it never took; the slave gives it back, and these pins keep the dict alive
# should a wrapper release more than that
_PINS = [globals()] * 1024


class {model_name}(_Slave):
    build_defaults = {defaults!r}
    build_version = {version!r}
'''


class Runtime(enum.Enum):
    """What runs the model inside the FMU."""

    NATIVE = "native"  # C, compiled at build time: any FMI 2.0 master, no Python
    PYTHON = "python"  # pythonfmu: a Python with granbeam installed


def granbeam_version() -> str:
    try:
        return version("granbeam")
    except PackageNotFoundError:
        return "0+unknown"


def resolve_defaults(defaults: dict[str, Any] | None) -> dict[str, Any]:
    """Start values of every settable variable for the build: the interface's, with
    ``defaults`` applied and checked as the FMU checks them (ParameterError naming the variable)."""
    return resolve(defaults)


def build_fmu(out: str | Path | None = None, defaults: dict[str, Any] | None = None,
              runtime: Runtime | str = Runtime.NATIVE, fmi: int = 2) -> Path:
    """Build the FMU at ``out`` (default ./GranularBeam.fmu); ``defaults`` replaces
    start values (FMU variable names); ``fmi`` is the FMI version, 2 (2.0) or 3 (3.0,
    native only). Returns the path of the FMU."""
    try:
        runtime = Runtime(runtime)
    except ValueError:
        raise ParameterError("--runtime", runtime, "native or python") from None
    if fmi not in (2, 3):
        raise ParameterError("--fmi", fmi, "2 or 3")
    if fmi == 3 and runtime is not Runtime.NATIVE:
        raise ParameterError("--fmi", fmi, "2 with --runtime python (the FMI 3.0 FMU is native only)")
    out = Path(out) if out is not None else Path(f"{MODEL_NAME}.fmu")
    if out.suffix != ".fmu":
        raise ParameterError("--out", str(out), "a file name ending in .fmu")
    values = resolve_defaults(defaults)
    out.parent.mkdir(parents=True, exist_ok=True)
    if runtime is Runtime.NATIVE:
        return build_native(out, values, granbeam_version(), fmi)
    return _build_python(out, values, {name: values[name] for name in (defaults or {})})


def _build_python(out: Path, values: dict[str, Any], overrides: dict[str, Any]) -> Path:
    import pythonfmu
    from pythonfmu.builder import FmuBuilder

    if pythonfmu.__version__ not in TESTED_PYTHONFMU:
        raise BuildError(f"pythonfmu {pythonfmu.__version__} is installed; the slave relies on the "
                         f"wrapper of pythonfmu {' or '.join(TESTED_PYTHONFMU)} (see docs/fmu.md)")
    # compile (or load) the numba kernels now, so the cache is warm for the importer
    model = FmuComputation.from_values(values)
    model.solver.run(model.solver.initial_state(), model.solver.options.step, record_every=NO_RECORDING)
    build_id = uuid.uuid4().hex[:12]
    module = f"granbeam_fmu_{build_id}"
    release = granbeam_version()
    with tempfile.TemporaryDirectory(prefix="granbeam_fmu_") as tmp:
        script = Path(tmp) / f"{module}.py"
        script.write_text(_SCRIPT.format(build_id=build_id, version=release, model_name=MODEL_NAME,
                                         defaults=overrides))
        built_dir = Path(tmp) / "out"
        built_dir.mkdir()
        try:
            built = FmuBuilder.build_FMU(script, dest=built_dir / out.name, canGetAndSetFMUstate=True,
                                         canSerializeFMUstate=True)
        finally:
            sys.modules.pop(module, None)  # the builder imported it; the name is never reused
            if str(script.parent) in sys.path:
                sys.path.remove(str(script.parent))
        _finish(Path(built), out, release, values)
    return out


def _finish(built: Path, out: Path, release: str, values: dict[str, Any]) -> None:
    """Copy ``built`` to ``out`` with the modelDescription.xml of ``model_description``
    (pythonfmu's GUID; its variables checked against the table, name by reference)."""
    import pythonfmu
    from xml.etree import ElementTree

    with (temporary_path(out) as partial, zipfile.ZipFile(built) as source,
          zipfile.ZipFile(partial, "w", zipfile.ZIP_DEFLATED) as target):
        for info in source.infolist():
            data = source.read(info)
            if info.filename == "modelDescription.xml":
                root = ElementTree.fromstring(data)
                registered = {e.get("name"): int(e.get("valueReference"))
                              for e in root.iter("ScalarVariable")}
                if registered != REFERENCE:
                    raise BuildError("the pythonfmu slave registered other variables or references than "
                                     "fmu/interface.py lists")
                data = model_description(guid=root.get("guid"), version=release,
                                         generation_tool=f"granbeam {release} (PythonFMU {pythonfmu.__version__})",
                                         start_values=values, needs_execution_tool=True)
            target.writestr(info, data)
