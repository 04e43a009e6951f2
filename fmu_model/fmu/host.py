"""One fmpy host for a granbeam FMU (native or pythonfmu): ``granbeam fmu check`` and the
rig's FMU plant (granbeam.shaker_bridge.fmu_plant) both drive FMUs through it.

``FmuHost`` unzips the FMU, instantiates one co-simulation slave with a logger that
keeps every message (so a failed call can say why), sets variables by name with the
setter of their type, and steps it; use it as a context manager, or call ``close``.
"""

from __future__ import annotations

import shutil
import tempfile
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from ..errors import GranbeamError
from .interface import BY_NAME, Kind


class FmuCallError(GranbeamError):
    """An FMI call returned fmi2Discard or worse; the message holds the FMU's last log line."""

    def __init__(self, function: str, status: int, message: str) -> None:
        self.function = function
        self.status = status
        super().__init__(f"{function} returned status {status}: {message or 'no message logged'}")


class FmuHost:
    """One instance of the FMU at ``path`` in fmpy's FMU2Slave."""

    def __init__(self, path: str | Path, instance_name: str = "beam", unzip_dir: str | Path | None = None,
                 logging_on: bool = False) -> None:
        from fmpy import calloc, free, read_model_description

        from .archive import extract
        from fmpy.fmi2 import (
            FMU2Slave,
            fmi2CallbackAllocateMemoryTYPE,
            fmi2CallbackFreeMemoryTYPE,
            fmi2CallbackFunctions,
            fmi2CallbackLoggerTYPE,
        )

        self.path = Path(path)
        if unzip_dir is None:
            unzip_dir = tempfile.mkdtemp(prefix="granbeam_fmu_host_")
        self.unzipped = str(unzip_dir)
        try:  # archive.extract checks the members, sizes and XML before anything is parsed or loaded
            extract(self.path, unzip_dir)
            self.description = read_model_description(self.unzipped)
        except Exception:
            shutil.rmtree(self.unzipped, ignore_errors=True)
            raise
        self.refs = {v.name: v.valueReference for v in self.description.modelVariables}
        self.messages: list[tuple[int, str, str]] = []  # (status, category, message)
        callbacks = fmi2CallbackFunctions()
        callbacks.logger = fmi2CallbackLoggerTYPE(self._logger)
        callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        self._callbacks = callbacks  # kept alive as long as the instance
        self._instantiated = False
        try:
            self.fmu = FMU2Slave(guid=self.description.guid, unzipDirectory=self.unzipped,
                                 modelIdentifier=self.description.coSimulation.modelIdentifier,
                                 instanceName=instance_name)
        except (OSError, AttributeError) as error:  # not loadable, or an FMI function missing
            shutil.rmtree(self.unzipped, ignore_errors=True)
            detail = " ".join(str(error).split())[:200]
            what = ("lacks an FMI function" if isinstance(error, AttributeError)
                    else "cannot be loaded as a shared library")
            raise GranbeamError(f"{self.path}: the FMU's binary {what} ({detail})") from None
        try:
            self.fmu.instantiate(loggingOn=logging_on, callbacks=callbacks)
        except Exception as error:
            shutil.rmtree(self.unzipped, ignore_errors=True)
            raise GranbeamError(f"{self.path}: fmi2Instantiate failed: {self.last_message() or error}") from None
        self._instantiated = True
        self.time = 0.0

    def __enter__(self) -> FmuHost:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _logger(self, environment, instance, status, category, message) -> None:
        self.messages.append((int(status), (category or b"").decode(), (message or b"").decode()))

    def last_message(self) -> str:
        return self.messages[-1][2] if self.messages else ""

    def _call(self, function: str, call, *args):
        from fmpy.fmi1 import FMICallException

        try:
            return call(*args)
        except FMICallException as error:
            raise FmuCallError(function, error.status, self.last_message()) from None

    def start(self, values: Mapping[str, Any] | None = None, start_time: float = 0.0) -> None:
        """fmi2SetupExperiment, set ``values`` in initialization mode, fmi2ExitInitializationMode."""
        self._call("fmi2SetupExperiment", self.fmu.setupExperiment, None, start_time)
        self._call("fmi2EnterInitializationMode", self.fmu.enterInitializationMode)
        self.set(values or {})
        self._call("fmi2ExitInitializationMode", self.fmu.exitInitializationMode)
        self.time = start_time

    def set(self, values: Mapping[str, Any]) -> None:
        """Set variables by name, each with the setter of its FMI type."""
        for name, value in values.items():
            kind = BY_NAME[name].kind
            if kind is Kind.REAL:
                self._call("fmi2SetReal", self.fmu.setReal, [self.refs[name]], [float(value)])
            elif kind is Kind.INTEGER:
                self._call("fmi2SetInteger", self.fmu.setInteger, [self.refs[name]], [int(value)])
            else:
                self._call("fmi2SetBoolean", self.fmu.setBoolean, [self.refs[name]], [bool(value)])

    def step(self, step: float) -> None:
        """One fmi2DoStep of ``step`` s from the host's time (FmuCallError on discard or worse)."""
        self._call("fmi2DoStep", self.fmu.doStep, self.time, step)
        self.time += step

    def stepper(self, inputs: Sequence[str], outputs: Sequence[str]) -> Callable[[float, Sequence[float]], list]:
        """A function ``(step, input values) -> output values`` that sets the real ``inputs``,
        does one step and reads the real ``outputs`` through ctypes arrays made once here
        (about half of FMU2Slave's per-call cost; FmuCallError as ``step``)."""
        from fmpy.fmi1 import FMICallException
        from fmpy.fmi2 import fmi2Real, fmi2ValueReference

        c, set_real, do_step, get_real = self.fmu.component, self.fmu.fmi2SetReal, self.fmu.fmi2DoStep, \
            self.fmu.fmi2GetReal
        in_refs = (fmi2ValueReference * len(inputs))(*(self.refs[n] for n in inputs))
        in_values = (fmi2Real * len(inputs))()
        out_refs = (fmi2ValueReference * len(outputs))(*(self.refs[n] for n in outputs))
        out_values = (fmi2Real * len(outputs))()
        n_in, n_out = len(inputs), len(outputs)

        def advance(step: float, values: Sequence[float]) -> list:
            for i, value in enumerate(values):
                in_values[i] = value
            try:
                set_real(c, in_refs, n_in, in_values)
                do_step(c, self.time, step, 1)
            except FMICallException as error:
                raise FmuCallError(error.function, error.status, self.last_message()) from None
            self.time += step
            get_real(c, out_refs, n_out, out_values)
            return out_values[:]

        return advance

    def real(self, names: Iterable[str]) -> list[float]:
        return self.fmu.getReal([self.refs[name] for name in names])

    def boolean(self, name: str) -> bool:
        return bool(self.fmu.getBoolean([self.refs[name]])[0])

    def close(self) -> None:
        """fmi2Terminate (when allowed), fmi2FreeInstance, remove the unzipped files."""
        if self._instantiated:
            self._instantiated = False
            try:
                self.fmu.terminate()
            except Exception:  # noqa: BLE001 - terminate after a failed step may be refused; free anyway
                pass
            self.fmu.freeInstance()
        shutil.rmtree(self.unzipped, ignore_errors=True)
