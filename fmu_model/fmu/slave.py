"""The FMI 2.0 co-simulation slave of the buried beam (pythonfmu).

Each communication step calls the fast solver once (``Solver.run`` with the
drive force held, MODEL.md sections 3-4); the solver's ``SolverState`` (the
whole sum-of-exponentials memory) is the FMU state, so a master can roll back
and redo a step exactly.

How the pythonfmu 0.7 wrapper is handled (see docs/fmu.md):

- a Python exception leaving a slave method makes the wrapper return fmi2Fatal
  after releasing one reference each to the class, the instance and the log
  queue, which it releases again in fmi2FreeInstance: the host would free the
  instance twice. Every exception raised here on purpose first takes those
  three references (``_raise``), so the host survives; nothing else escapes.
- the wrapper's findClass releases, at each instantiation, a reference to the
  slave module's dict it never took; each instance gives one back (and the
  generated script pins its dict), else the second instantiation in a process
  reads a freed dict and the host aborts.
- the wrapper frees its interpreter state twice at process exit (exit_guard).
- the wrapper forwards log messages only with debug logging on; errors and
  discards go straight to the host's logger otherwise (``host_log``).
- fmi2SetReal can only return fmi2OK or (by an exception) fmi2Fatal: a value
  out of range is rejected with fmi2Fatal and a message naming it; a bad
  communication step or an escape ends doStep with fmi2Discard.
"""

from __future__ import annotations

import ctypes
import io
import json
import math
import sys
import traceback
from dataclasses import dataclass, field, replace
from typing import Any, ClassVar

import numpy as np
from pythonfmu.default_experiment import DefaultExperiment
from pythonfmu.enums import Fmi2Causality, Fmi2Initial, Fmi2Status, Fmi2Variability
from pythonfmu.fmi2slave import Fmi2Slave
from pythonfmu.variables import Boolean, Integer, Real

from ..errors import GranbeamError, ParameterError, check_finite, check_non_negative
from ..memory import MemoryMethod
from ..modes import ModalProjection, ModalSystemSolver, beam_modal_system
from ..parameters import Beam, BeamSystem, Damping, GranularLoad, HarmonicDrive
from ..solver import RunStatus, Solver, SolverOptions, SolverState
from . import exit_guard
from .host_log import HostLogger
from .interface import (
    BY_NAME,
    DEFAULT_COMMUNICATION_STEP,
    DEFAULT_STOP_TIME,
    GAUGE_COUNT,
    MAX_MODES,
    OUTPUTS,
    VARIABLES,
    Kind,
    Role,
)

NO_RECORDING = None  # Solver.run keeps only the final state
TIME_SLACK = 1e-9  # relative mismatch of currentCommunicationPoint tolerated (float sums)
NODE_FACTOR = 1e-9  # |sin(n pi xi / L)| below this: the drive sits on a node of the mode

_SOLVER_NAMES = {"step": "solver.internal_step", "tolerance": "solver.tolerance",
                 "escape_refinement": "solver.escape_refinement",
                 "memory_horizon_steps": "solver.memory_horizon_steps",
                 "min_lag": "solver.internal_step"}


def _fmu_name(model_name: str) -> str:
    """FMU variable name of a model parameter named in a ParameterError."""
    if model_name.startswith("gauge_positions["):
        return f"gauge_positions[{int(model_name[16:-1]) + 1}]"
    return _SOLVER_NAMES.get(model_name, model_name)


def _renamed(error: ParameterError, name: str | None = None) -> ParameterError:
    return ParameterError(name or _fmu_name(error.name), error.value, error.allowed)


@dataclass(frozen=True)
class BeamModel:
    """What exitInitializationMode builds from the parameters: system, solver, output projection.

    ``modes`` = 1: the single-mode ``Solver`` on ``BeamSystem.modal()`` (mode ``mode``),
    driven by the modal force Phi_n(xi) F. ``modes`` = N > 1: ``ModalSystemSolver`` on
    modes 1..N (``beam_modal_system``), driven by the point force F itself.
    """

    system: BeamSystem
    solver: Solver
    projection: ModalProjection
    key: tuple = field(repr=False)

    @classmethod
    def from_values(cls, values: dict[str, Any]) -> BeamModel:
        try:
            beam = Beam(**{f: values[f"beam.{f}"] for f in
                           ("length", "width", "thickness", "youngs_modulus", "density")})
            load = GranularLoad(**{f: values[f"load.{f}"] for f in
                                   ("linear_stiffness", "cubic_stiffness", "order", "viscous_coefficient",
                                    "depth")})
            damping = Damping(modal=values["damping.modal"] if values["damping.measured"] else None,
                              kelvin_voigt=values["damping.kelvin_voigt"])
            system = BeamSystem(beam=beam, load=load, damping=damping, mode=int(values["mode"]),
                                drive_position=values["drive_position"],
                                gauge_positions=tuple(values[f"gauge_positions[{i + 1}]"]
                                                      for i in range(GAUGE_COUNT)))
            n_modes = check_modes(int(values["modes"]), system.mode)
            if n_modes == 1 and abs(system.drive_factor) < NODE_FACTOR:
                raise ParameterError("drive_position", system.drive_position,
                                     f"off the nodes of mode {system.mode} (the drive would not excite it)")
            options = _options(values)
            if n_modes == 1:
                solver = Solver(system.modal(), options)
            else:
                solver = ModalSystemSolver(beam_modal_system(system, n_modes), options)
            projection = ModalProjection.of(system, n_modes)
        except ParameterError as error:
            raise _renamed(error) from None
        key = tuple(values[v.name] for v in VARIABLES if v.role is Role.FIXED)
        return cls(system=system, solver=solver, projection=projection, key=key)

    @property
    def n_modes(self) -> int:
        return self.projection.n_modes

    @property
    def drive_factor(self) -> float:
        """Phi_n(xi) of the (first) mode."""
        return float(self.projection.drive_factors[0])

    @property
    def midspan_factor(self) -> float:
        """Phi_n(L/2) of the (first) mode."""
        return float(self.projection.midspan_factors[0])

    def drive(self, force_amplitude: float, frequency: float) -> HarmonicDrive:
        """The solver's drive for the sine source F0 (N) at f (Hz) at the drive point."""
        if self.n_modes == 1:
            return self.system.modal_drive(force_amplitude, frequency)
        check_non_negative("source.F0", force_amplitude)
        check_non_negative("source.frequency", frequency)
        return HarmonicDrive(force_amplitude, 2.0 * math.pi * frequency)

    def held_force(self, force: float) -> float:
        """The solver's constant force for the point force F_d (N) at the drive point."""
        return force * self.drive_factor if self.n_modes == 1 else force

    def outputs(self, state: SolverState, bead_force: float | np.ndarray) -> dict[str, float]:
        """The FMU's real outputs of a solver state and the run's ``Trajectory.bead_force``."""
        u = self.solver.displacement(state)
        v = self.solver.velocity(state)
        values = {"midspan.deflection": self.projection.midspan(u), "midspan.velocity": self.projection.midspan(v),
                  "modal.displacement": float(np.atleast_1d(u)[0]),
                  "bead_force": self.projection.bead_point_force(bead_force)}
        for i, strain in enumerate(self.projection.strains(u)):
            values[f"strain[{i + 1}]"] = strain
        return values


def check_modes(n_modes: int, mode: int) -> int:
    """``modes`` if valid with ``mode``: 1 .. MAX_MODES, and mode = 1 when several modes."""
    if not 1 <= n_modes <= MAX_MODES:
        raise ParameterError("modes", n_modes, f"an integer 1 .. {MAX_MODES}")
    if n_modes > 1 and mode != 1:
        raise ParameterError("modes", n_modes, f"1 when mode = {mode} (modes = N > 1 takes modes 1 .. N; "
                             "set mode = 1)")
    return n_modes


def _options(values: dict[str, Any]) -> SolverOptions:
    return SolverOptions(step=values["solver.internal_step"], memory=MemoryMethod.FAST,
                         tolerance=values["solver.tolerance"],
                         memory_horizon_steps=values["solver.memory_horizon_steps"],
                         escape_refinement=int(values["solver.escape_refinement"]))


def check_value(name: str, value: Any, values: dict[str, Any]) -> Any:
    """``value`` for variable ``name`` if valid given the other ``values``, else
    ParameterError naming the FMU variable and the allowed range. Each value is
    checked by the constructor that owns it (Beam, GranularLoad, Damping,
    SolverOptions); positions are checked against the beam at initialization."""
    variable = BY_NAME[name]
    if variable.kind is Kind.BOOLEAN:
        return bool(value)
    if variable.kind is Kind.INTEGER:
        value = int(value)
    else:
        value = check_finite(name, value)
    trial = dict(values)
    trial[name] = value
    group = name.split(".")[0]
    try:
        if group == "beam":
            Beam(**{f: trial[f"beam.{f}"] for f in
                    ("length", "width", "thickness", "youngs_modulus", "density")})
        elif group == "load":
            GranularLoad(**{f: trial[f"load.{f}"] for f in
                            ("linear_stiffness", "cubic_stiffness", "order", "viscous_coefficient", "depth")})
        elif group == "damping":
            Damping(modal=trial["damping.modal"], kelvin_voigt=trial["damping.kelvin_voigt"])
        elif group == "solver":
            _options(trial)
        elif name == "mode" and value < 1:
            raise ParameterError(name, value, "an integer >= 1")
        elif name == "modes":
            check_modes(value, 1)  # the range here; mode = 1 is checked at initialization
        elif name == "drive_position" or name.startswith("gauge_positions["):
            check_non_negative(name, value)
        elif group == "source":
            check_non_negative(name, value)
    except ParameterError as error:
        raise ParameterError(name, value, error.allowed) from None
    return value


@dataclass(frozen=True, eq=False)
class Snapshot:
    """An FMU state: every variable value, the time, the outputs and the solver
    state (None before initialization). Immutable, so one object can be set many times."""

    values: dict
    outputs: dict
    time: float
    start_time: float
    stopped: str
    solver_state: SolverState | None

    def to_bytes(self) -> bytes:
        header = json.dumps({"values": self.values, "outputs": self.outputs, "time": self.time,
                             "start_time": self.start_time, "stopped": self.stopped})
        solver = self.solver_state.to_bytes() if self.solver_state is not None else b""
        buffer = io.BytesIO()
        np.savez(buffer, header=np.array(header), solver=np.frombuffer(solver, dtype=np.uint8))
        return buffer.getvalue()

    @classmethod
    def from_bytes(cls, data: bytes) -> Snapshot:
        try:
            with np.load(io.BytesIO(bytes(data)), allow_pickle=False) as archive:
                header = json.loads(str(archive["header"]))
                solver = archive["solver"].tobytes()
        except (ValueError, KeyError, OSError) as error:
            raise ParameterError("FMU state", f"{len(data)} bytes",
                                 "bytes made by fmi2SerializeFMUstate of this FMU") from error
        state = SolverState.from_bytes(solver) if solver else None
        # a variable the state does not name (one added since it was saved, as ``modes``)
        # takes its interface start value, what the FMU that saved it did
        values = {**{v.name: v.start for v in VARIABLES if v.start is not None}, **header["values"]}
        return cls(values=values, outputs=header["outputs"], time=float(header["time"]),
                   start_time=float(header["start_time"]), stopped=str(header["stopped"]), solver_state=state)


@dataclass(frozen=True)
class UnreadableState:
    """What fmi2DeSerializeFMUstate made of bytes it could not read (refused when set)."""

    reason: str


def _take_references(*objects: object) -> None:
    for obj in objects:
        ctypes.pythonapi.Py_IncRef(ctypes.py_object(obj))


class GranularBeamSlave(Fmi2Slave):
    """Beam in granular media (MODEL.md sections 1-4) as an FMI 2.0 co-simulation slave.

    The generated slave script subclasses this with the build's defaults;
    the class itself registers the variables of ``interface.VARIABLES``.
    """

    author = "granbeam"
    description = ("Steel beam buried in granular media: fractional softening Duffing model (Caputo "
                   "order q) on one or several Galerkin modes, driven by a point force; fast-memory "
                   "solver of granbeam")
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=DEFAULT_STOP_TIME,
                                           step_size=DEFAULT_COMMUNICATION_STEP)
    build_defaults: ClassVar[dict[str, Any]] = {}
    build_version: ClassVar[str] = ""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self._wrapped = "logger" in kwargs  # created by the pythonfmu wrapper (not the builder)
        self._host = HostLogger.attach(kwargs.get("logger"), self.instance_name) if self._wrapped else None
        self.values: dict[str, Any] = {v.name: v.start for v in VARIABLES if v.start is not None}
        self.values.update(self.build_defaults)
        self.outputs: dict[str, Any] = {name: 0.0 for name in OUTPUTS}
        self.outputs["escaped"] = False
        self.model: BeamModel | None = None
        self.state: SolverState | None = None
        self._drive = None  # ((F0, f), HarmonicDrive) of the sine source
        self.time = 0.0
        self.start_time = 0.0
        self.stopped = ""  # why the run cannot go on (escape, solver failure); "" while it can
        for variable in VARIABLES:
            self._register(variable)
        if self._wrapped:
            # the wrapper's findClass releases a reference to the slave module's
            # dict that it never took (PyModule_GetDict is borrowed): give it one
            # back per instantiation, or the second instance finds the dict freed
            module = sys.modules.get(type(self).__module__)
            if module is not None:
                _take_references(module.__dict__)
            self._check_version()
            if not exit_guard.guard(self.resources, self.modelName):
                self._log("the wrapper library was not found next to the resources: its state is not "
                          "guarded at exit (docs/fmu.md)", Fmi2Status.warning)

    # -- variables ---------------------------------------------------------
    def _register(self, variable) -> None:
        causality, variability, initial = variable.role.value
        kwargs = dict(causality=Fmi2Causality[causality], variability=Fmi2Variability[variability],
                      description=variable.description,
                      setter=lambda value, name=variable.name: self._set(name, value))
        if initial is not None:
            kwargs["initial"] = Fmi2Initial[initial]
        name = variable.name
        if variable.role is Role.CALCULATED:
            kwargs["getter"] = self._min_step
        elif name in self.outputs:
            kwargs["getter"] = lambda name=name: self.outputs[name]
        else:
            kwargs["getter"] = lambda name=name: self.values[name]
        cls = {Kind.REAL: Real, Kind.INTEGER: Integer, Kind.BOOLEAN: Boolean}[variable.kind]
        self.register_variable(cls(name, **kwargs), nested=False)

    def _min_step(self) -> float:
        return self.values["solver.internal_step"] / self.values["solver.escape_refinement"]

    def _set(self, name: str, value: Any) -> None:
        variable = BY_NAME[name]
        try:
            if variable.role in (Role.OUTPUT, Role.OUTPUT_FLAG, Role.CALCULATED):
                raise ParameterError(name, value, f"nothing: {name} is computed by the FMU (read-only)")
            if variable.role is Role.FIXED and self.model is not None:
                raise ParameterError(name, value, f"the value set before initialization ({self.values[name]!r}); "
                                     "fixed parameters change only with fmi2Reset")
            self.values[name] = check_value(name, value, self.values)
        except ParameterError as error:
            self._raise(error)

    # -- value access: pythonfmu's own checks raise (KeyError, TypeError) -------
    def _guarded(self, method, *args):
        try:
            return method(*args)
        except GranbeamError:
            raise  # already logged, references taken (_raise)
        except Exception as error:  # noqa: BLE001 - a bad reference or type from the master
            self._raise(ParameterError("valueReference", list(args[0]),
                                       f"references of this FMU's variables of that type ({error!r})"))

    def get_real(self, vrs):
        return self._guarded(super().get_real, vrs)

    def get_integer(self, vrs):
        return self._guarded(super().get_integer, vrs)

    def get_boolean(self, vrs):
        return self._guarded(super().get_boolean, vrs)

    def get_string(self, vrs):
        return self._guarded(super().get_string, vrs)

    def set_real(self, vrs, values):
        return self._guarded(super().set_real, vrs, values)

    def set_integer(self, vrs, values):
        return self._guarded(super().set_integer, vrs, values)

    def set_boolean(self, vrs, values):
        return self._guarded(super().set_boolean, vrs, values)

    def set_string(self, vrs, values):
        return self._guarded(super().set_string, vrs, values)

    # -- FMI calls -------------------------------------------------------------
    def setup_experiment(self, start_time: float, stop_time=None, tolerance=None) -> None:
        try:
            self.time = self.start_time = check_finite("startTime", start_time)
        except ParameterError as error:
            self._raise(error)

    def exit_initialization_mode(self) -> None:
        try:
            self.model = BeamModel.from_values(self.values)
            self.state = self.model.solver.initial_state()
            # loads the numba kernels (from the on-disk cache) now, not in the first doStep
            self.model.solver.run(self.state, self.model.solver.options.step, record_every=NO_RECORDING)
        except GranbeamError as error:
            self.model = None
            self._raise(error)
        self._update_outputs(self.state, 0.0)

    def do_step(self, current_time: float, step_size: float) -> bool:
        try:
            return self._step(current_time, step_size)
        except GranbeamError as error:  # fmi2Discard: the master may retry another step
            self._log(f"doStep at t = {current_time!r}: {error}", Fmi2Status.discard)
        except Exception:  # never let an exception reach the wrapper (it would free the instance)
            self._log(f"doStep at t = {current_time!r}: internal error\n{traceback.format_exc()}",
                      Fmi2Status.discard)
        return False

    def _step(self, current_time: float, step_size: float) -> bool:
        if self.model is None:
            raise ParameterError("doStep", current_time, "a call after fmi2ExitInitializationMode")
        if self.stopped:
            self._log(f"doStep at t = {current_time!r} refused: {self.stopped}; call fmi2Reset",
                      Fmi2Status.discard)
            return False
        step = check_finite("communicationStepSize", step_size)
        min_step = self._min_step()
        if not step >= min_step * (1.0 - 1e-9):
            raise ParameterError("communicationStepSize", step_size,
                                 f">= solver.min_step = {min_step:.6g} s (solver.internal_step / "
                                 "solver.escape_refinement); raise solver.escape_refinement (<= 64) or "
                                 "lower solver.internal_step")
        now = check_finite("currentCommunicationPoint", current_time)
        if abs(now - self.time) > TIME_SLACK * max(step, abs(now)):
            raise ParameterError("currentCommunicationPoint", current_time,
                                 f"the FMU's time {self.time!r} (go back with fmi2SetFMUstate)")
        model = self.model
        source = (self.values["source.F0"], self.values["source.frequency"])
        if self._drive is None or self._drive[0] != source:  # rebuilt only when the source is tuned
            self._drive = (source, model.drive(*source))
        drive = self._drive[1]
        trajectory = model.solver.run(self.state, step, drive=drive,
                                      constant_force=model.held_force(self.values["F_d"]),
                                      record_every=NO_RECORDING)
        if trajectory.status is RunStatus.COMPLETED:
            self.state = trajectory.state
            self.time = now + step
            self._update_outputs(trajectory.state, trajectory.bead_force)
            return True
        if trajectory.status is RunStatus.ESCAPED:
            self.state = trajectory.state
            self._update_outputs(trajectory.state, trajectory.bead_force)
            self.outputs["escaped"] = True
            t_escape = trajectory.t_escape
            self.stopped = (f"the beam escaped from the potential well at t = {self.time_of(t_escape):.9g} s "
                            f"({trajectory.message})")
        else:
            self.stopped = f"the solver failed in the step from t = {now!r}: {trajectory.message}"
        self.time = now + step
        self._log(self.stopped, Fmi2Status.discard)
        return False

    def time_of(self, solver_time: float | None) -> float:
        """FMU time (s) of a solver time: the solver starts at 0 at the experiment's start time."""
        return self.start_time + (solver_time or 0.0)

    def _update_outputs(self, state: SolverState, bead_force: float) -> None:
        values = self.model.outputs(state, bead_force)
        if all(math.isfinite(x) for x in values.values()):
            self.outputs.update(values)
        else:
            self._log(f"non-finite outputs at t = {self.time!r} kept at their last values", Fmi2Status.warning)

    # -- FMU state ---------------------------------------------------------------
    def _get_fmu_state(self) -> Snapshot:
        return Snapshot(values=dict(self.values), outputs=dict(self.outputs), time=self.time,
                        start_time=self.start_time, stopped=self.stopped, solver_state=self.state)

    def _set_fmu_state(self, state: Snapshot) -> None:
        try:
            if isinstance(state, UnreadableState):
                raise ParameterError("FMU state", state.reason, "bytes made by fmi2SerializeFMUstate of this FMU")
            if not isinstance(state, Snapshot):
                raise ParameterError("FMU state", type(state).__name__, "a state of this FMU")
            values = dict(state.values)
            if state.solver_state is None:
                model = None
            elif self.model is not None and self.model.key == tuple(
                    values[v.name] for v in VARIABLES if v.role is Role.FIXED):
                model = self.model
            else:
                model = BeamModel.from_values(values)
            if model is not None and state.solver_state.signature != model.solver.signature:
                raise ParameterError("FMU state", state.solver_state.signature,
                                     f"a state of solver {model.solver.signature}")
        except GranbeamError as error:
            self._raise(error)
        except (KeyError, TypeError, ValueError) as error:  # a state whose values this FMU cannot read
            self._raise(ParameterError("FMU state", f"unreadable values ({type(error).__name__}: {error})",
                                       "a state made by fmi2SerializeFMUstate of this FMU"))
        self.values, self.model, self.state = values, model, state.solver_state
        self.outputs, self.time, self.stopped = dict(state.outputs), state.time, state.stopped
        self.start_time = state.start_time

    @staticmethod
    def _fmu_state_to_bytes(state: Snapshot | UnreadableState) -> bytes:
        # static, so it must not raise: an unreadable state serializes to no bytes,
        # which fmi2SetFMUstate refuses after deserialization
        return state.to_bytes() if isinstance(state, Snapshot) else b""

    @staticmethod
    def _fmu_state_from_bytes(data: bytes) -> Snapshot | UnreadableState:
        # static: it has no instance to take references for, so it must not raise;
        # unreadable bytes are refused by fmi2SetFMUstate, which can log
        try:
            return Snapshot.from_bytes(data)
        except Exception as error:  # noqa: BLE001 - anything unreadable is reported the same way
            return UnreadableState(f"{len(data)} bytes ({type(error).__name__}: {error})")

    # -- logging and errors --------------------------------------------------------
    def _log(self, message: str, status: Fmi2Status = Fmi2Status.ok) -> None:
        """Queue a message for the wrapper, or, for discard and worse while the
        master has debug logging off, hand it to the host's logger at once."""
        if status >= Fmi2Status.discard and self._host is not None and not self._host.debug_logging:
            self._host.send(status, f"logStatus{status.name.capitalize()}", message)
        else:
            self.log(message, status)

    def _raise(self, error: GranbeamError) -> None:
        """Log ``error`` and raise it to the wrapper (fmi2Fatal) without letting the
        wrapper's extra releases free the instance."""
        self._log(str(error), Fmi2Status.error)
        if self._wrapped:
            _take_references(type(self), self, self.log_queue)
        raise error

    def _check_version(self) -> None:
        from importlib.metadata import PackageNotFoundError, version

        try:
            installed = version("granbeam")
        except PackageNotFoundError:
            installed = "unknown"
        if self.build_version and installed != self.build_version:
            self._log(f"this FMU was built with granbeam {self.build_version}; the importing Python has "
                      f"{installed}", Fmi2Status.warning)
