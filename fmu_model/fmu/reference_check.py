"""Checks of a built FMU (native or pythonfmu) against the Python solver (``granbeam fmu check``).

``native_outputs`` is the reference: the fast solver called directly, one
``Solver.run`` per communication step with the drive force held, which is
what the FMU promises to do (one or several modes, ``FmuComputation``); ``check_fmu``
runs it with the start values the FMU was built with. ``run_fmpy`` drives the FMU through fmpy's
low-level FMU2Slave API the same way (``host.FmuHost``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..solver import RunStatus
from .host import FmuHost
from .interface import BY_NAME, OUTPUTS, Kind, start_values
from .fmu_computation import NO_RECORDING, FmuComputation

REAL_OUTPUTS = tuple(name for name in OUTPUTS if BY_NAME[name].kind is Kind.REAL)
CHECK_TOLERANCE = 1e-9  # relative to each output's peak: the FMU runs the same solver calls


def default_values(overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    return {**start_values(), **(overrides or {})}


def fmu_start_values(path: str | Path) -> dict[str, Any]:
    """The start values an FMU was built with (its modelDescription), by variable name."""
    from fmpy import read_model_description

    values = {}
    for variable in read_model_description(str(path)).modelVariables:
        if variable.start is None or variable.name not in BY_NAME:
            continue
        kind = BY_NAME[variable.name].kind
        text = str(variable.start)
        if kind is Kind.BOOLEAN:
            values[variable.name] = text.lower() in ("true", "1")
        elif kind is Kind.INTEGER:
            values[variable.name] = int(text)
        else:
            values[variable.name] = float(text)
    return values


def fmu_runtime(path: str | Path) -> str:
    """"python" if the FMU needs an execution tool (the pythonfmu FMU needs a Python), else "native"."""
    from fmpy import read_model_description

    return "python" if read_model_description(str(path)).coSimulation.needsExecutionTool else "native"


def native_outputs(values: dict[str, Any], steps: Sequence[float],
                   forces: Sequence[float] | None = None) -> dict[str, np.ndarray]:
    """Outputs after each communication step of length ``steps[k]`` with the drive
    force ``forces[k]`` (N, default 0) held, from the fast solver called directly."""
    model = FmuComputation.from_values(values)
    solver = model.solver
    drive = model.drive(values["source.F0"], values["source.frequency"])
    state = solver.initial_state()
    rows = []
    for k, step in enumerate(steps):
        force = 0.0 if forces is None else forces[k]
        trajectory = solver.run(state, step, drive=drive, constant_force=model.held_force(force),
                                record_every=NO_RECORDING)
        if trajectory.status is not RunStatus.COMPLETED:
            break
        state = trajectory.state
        outputs = model.outputs(state, trajectory.bead_force)
        rows.append([outputs[name] for name in REAL_OUTPUTS])
    table = np.array(rows, dtype=float).reshape(len(rows), len(REAL_OUTPUTS))
    return {name: table[:, i] for i, name in enumerate(REAL_OUTPUTS)}


def run_fmpy(path: str | Path, start_values: dict[str, Any], steps: Sequence[float],
             forces: Sequence[float] | None = None, instance_name: str = "beam") -> dict[str, np.ndarray]:
    """The FMU's real outputs after each step, driven through fmpy's FMU2Slave (``FmuHost``)."""
    rows = []
    with FmuHost(path, instance_name) as host:
        host.start(start_values)
        for k, step in enumerate(steps):
            if forces is not None:
                host.set({"F_d": forces[k]})
            host.step(step)
            rows.append(host.real(REAL_OUTPUTS))
    table = np.array(rows, dtype=float).reshape(len(rows), len(REAL_OUTPUTS))
    return {name: table[:, i] for i, name in enumerate(REAL_OUTPUTS)}


def max_deviation(result: dict[str, np.ndarray], reference: dict[str, np.ndarray]) -> float:
    """Largest |result - reference| over all outputs, each relative to its peak |reference|."""
    worst = 0.0
    for name in REAL_OUTPUTS:
        peak = float(np.max(np.abs(reference[name]))) if reference[name].size else 0.0
        if result[name].shape != reference[name].shape:
            return float("inf")
        if peak > 0.0:
            worst = max(worst, float(np.max(np.abs(result[name] - reference[name]))) / peak)
    return worst


@dataclass(frozen=True)
class CheckReport:
    """What ``check_fmu`` found."""

    problems: tuple[str, ...]  # fmpy.validation messages
    runtime: str  # "native" or "python" (the modelDescription's needsExecutionTool)
    steps: int
    max_deviation: float  # relative to each output's peak
    rollback_identical: bool  # get state, step, set state, step: same outputs, bit for bit
    serialized_identical: bool  # the same through serialize / deserialize

    @property
    def ok(self) -> bool:
        return (not self.problems and self.max_deviation <= CHECK_TOLERANCE and self.rollback_identical
                and self.serialized_identical)


def check_fmu(path: str | Path, duration: float = 2e-3, step: float = 5e-5,
              force_amplitude: float = 2.0) -> CheckReport:
    """Validate the FMU, run it in fmpy against the native solver (internal sine
    source at ``force_amplitude`` N plus a held F_d ramp) and roll a step back."""
    from fmpy.validation import validate_fmu

    problems = tuple(validate_fmu(str(path)))
    count = max(1, round(duration / step))
    steps = [step] * count
    forces = [0.5 * np.sin(0.3 * k) for k in range(count)]
    start = {"source.F0": force_amplitude}
    result = run_fmpy(path, start, steps, forces)
    reference = native_outputs({**default_values(fmu_start_values(path)), **start}, steps, forces)
    rollback, serialized = _rollback(path, start, step)
    return CheckReport(problems=problems, runtime=fmu_runtime(path), steps=count, max_deviation=max_deviation(result, reference),
                       rollback_identical=rollback, serialized_identical=serialized)


def _rollback(path, start_values, step) -> tuple[bool, bool]:
    with FmuHost(path, "rollback") as host:
        host.start(start_values)
        fmu = host.fmu
        for _ in range(5):
            host.step(step)
        saved = fmu.getFMUstate()
        blob = fmu.serializeFMUstate(saved)
        t = host.time
        host.step(step)
        first = host.real(REAL_OUTPUTS)
        fmu.setFMUstate(saved)
        host.time = t
        host.step(step)
        again = host.real(REAL_OUTPUTS)
        restored = fmu.deSerializeFMUstate(blob)
        fmu.setFMUstate(restored)
        host.time = t
        host.step(step)
        thawed = host.real(REAL_OUTPUTS)
        fmu.freeFMUstate(saved)
        fmu.freeFMUstate(restored)
    return first == again, first == thawed


CHILD_TIMEOUT_S = 600.0  # a check takes seconds (the pythonfmu FMU's first numba compilation, a minute)


def check_in_child(path: str | Path, timeout: float = CHILD_TIMEOUT_S) -> CheckReport:
    """``check_fmu`` in a child Python: the FMU's binary is code this process did not build,
    and a crash, a hang or an exit in it ends the child, not the command. The child writes
    its report (or its one-line error) as JSON to a file; its own output is discarded.
    ``GranbeamError`` names what went wrong."""
    import json
    import resource
    import signal
    import subprocess
    import sys
    import tempfile

    from ..errors import GranbeamError

    def no_core() -> None:
        resource.setrlimit(resource.RLIMIT_CORE, (0, 0))

    with tempfile.TemporaryDirectory(prefix="granbeam_fmu_check_") as folder:
        result = Path(folder) / "report.json"
        try:
            done = subprocess.run([sys.executable, "-m", __name__, str(path), str(result)],
                                  stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                  stderr=subprocess.DEVNULL, timeout=timeout, preexec_fn=no_core, check=False)
        except subprocess.TimeoutExpired:
            raise GranbeamError(f"{path}: the check did not finish within {timeout:g} s "
                                "(the FMU's binary hangs or works without bound)") from None
        if done.returncode < 0:
            name = signal.Signals(-done.returncode).name
            raise GranbeamError(f"{path}: the FMU's binary crashed the checking process ({name}); "
                                "the command itself is unharmed")
        try:
            data = json.loads(result.read_text()[:1_000_000])
        except (OSError, ValueError):
            raise GranbeamError(f"{path}: the checking process ended (status {done.returncode}) without a "
                                "report: the FMU's binary ended it") from None
    if "error" in data:
        raise GranbeamError(str(data["error"]))
    fields = data["report"]
    return CheckReport(problems=tuple(fields["problems"]), runtime=fields["runtime"], steps=fields["steps"],
                       max_deviation=fields["max_deviation"], rollback_identical=fields["rollback_identical"],
                       serialized_identical=fields["serialized_identical"])


def _child(argv: Sequence[str]) -> int:
    """``python -m granbeam.fmu_model.fmu.reference_check FMU REPORT.json``: the child's side."""
    import dataclasses
    import json

    from ..errors import GranbeamError

    path, result = argv
    try:
        data = {"report": dataclasses.asdict(check_fmu(path))}
    except GranbeamError as error:
        data = {"error": " ".join(str(error).split())}
    except Exception as error:  # noqa: BLE001 - what a hostile FMU makes fmpy raise, as one line
        data = {"error": f"{path}: the FMU failed the check ({type(error).__name__}: "
                         f"{' '.join(str(error).split())[:300]})"}
    Path(result).write_text(json.dumps(data, default=float))  # inf deviation as Infinity, read back by json
    return 0


if __name__ == "__main__":
    import sys

    raise SystemExit(_child(sys.argv[1:]))
