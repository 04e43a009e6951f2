"""The FMI 2.0 co-simulation slave of the buried beam (pythonfmu).

Each communication step calls the fast solver once (``Solver.run`` with the
drive force held, docs/model.md sections 3-4); the solver's ``SolverState`` (the
whole sum-of-exponentials memory) is the FMU state, so a master can roll back
and redo a step exactly.

The model is ``fmu_computation.FmuComputation``, values are checked by ``validation``, the
FMU state is ``snapshot.Snapshot``; what the pythonfmu 0.7 wrapper gets wrong
is worked around in ``pythonfmu_refcounts``, ``exit_guard`` and ``host_log`` (docs/fmu.md).
fmi2SetReal can only return fmi2OK or (by an exception) fmi2Fatal: a value out
of range is rejected with fmi2Fatal and a message naming it; a bad
communication step or an escape ends doStep with fmi2Discard.

The slave keeps the phases of the native FMU's FMI 2.0 co-simulation state machine
(``INSTANTIATED`` .. ``TERMINATED``): a call out of them (fmi2Terminate before initialization,
fmi2ExitInitializationMode without enter, a step before initialization) and a
step past the experiment's stop time or of more than
``MAX_INTERNAL_STEPS_PER_CALL`` solver steps (with a stop time too: Python steps are slower
than the native FMU's) are refused at once with a message,
through an exception: the wrapper's only refusal above fmi2Discard is fmi2Fatal
(the instance stays usable and can be freed).
"""

from __future__ import annotations

import math
import traceback
from typing import Any, ClassVar

from pythonfmu.default_experiment import DefaultExperiment
from pythonfmu.enums import Fmi2Causality, Fmi2Initial, Fmi2Status, Fmi2Variability
from pythonfmu.fmi2slave import Fmi2Slave
from pythonfmu.variables import Boolean, Integer, Real

from ..errors import GranbeamError, ParameterError, check_finite
from ..solver import RunStatus, SolverState
from . import exit_guard, pythonfmu_refcounts
from .host_log import HostLogger
from .interface import (
    BY_NAME,
    DEFAULT_COMMUNICATION_STEP,
    DEFAULT_STOP_TIME,
    MAX_INTERNAL_STEPS_PER_CALL,
    OUTPUTS,
    VARIABLES,
    Kind,
    Role,
    start_values,
)
from .fmu_computation import NO_RECORDING, FmuComputation, fixed_key
from .model_description import AUTHOR, DESCRIPTION
from .snapshot import Snapshot, UnreadableState
from .validation import check_value

TIME_SLACK = 1e-9  # relative mismatch of currentCommunicationPoint tolerated (float sums)
# the FMI 2.0 co-simulation phases, as the native FMU names them (fmi2_cosimulation.c)
INSTANTIATED, INITIALIZATION, STEP, TERMINATED = ("instantiated", "initialization mode",
                                                   "initialized", "terminated")


class CallRefused(GranbeamError):
    """A call out of the state machine, or a step the FMU will not take: refused (fmi2Fatal)."""


class GranularBeamSlave(Fmi2Slave):
    """Beam in granular media (docs/model.md sections 1-4) as an FMI 2.0 co-simulation slave.

    The generated slave script subclasses this with the build's defaults;
    the class itself registers the variables of ``interface.VARIABLES``.
    """

    author = AUTHOR
    description = DESCRIPTION
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=DEFAULT_STOP_TIME,
                                           step_size=DEFAULT_COMMUNICATION_STEP)
    build_defaults: ClassVar[dict[str, Any]] = {}
    build_version: ClassVar[str] = ""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self._wrapped = "logger" in kwargs  # created by the pythonfmu wrapper (not the builder)
        self._host = HostLogger.attach(kwargs.get("logger"), self.instance_name) if self._wrapped else None
        self.values: dict[str, Any] = start_values()
        self.values.update(self.build_defaults)
        self.outputs: dict[str, Any] = {name: 0.0 for name in OUTPUTS}
        self.outputs["escaped"] = False
        self.model: FmuComputation | None = None
        self.state: SolverState | None = None
        self._drive = None  # ((F0, f), HarmonicDrive) of the sine source
        self.time = 0.0
        self.start_time = 0.0
        self.stopped = ""  # why the run cannot go on (escape, solver failure); "" while it can
        self.phase = INSTANTIATED
        self.stop_time: float | None = None  # the experiment's, when the master defined one
        for variable in VARIABLES:
            self._register(variable)
        if self._wrapped:
            pythonfmu_refcounts.after_find_class(type(self).__module__)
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
        self._set_allowed(name)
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
    def _allowed(self, function: str, *phases: str) -> None:
        if self.phase not in phases:
            self._raise(CallRefused(f"{function} is not allowed when the FMU is {self.phase} "
                                    "(FMI 2.0 co-simulation state machine)"))

    def setup_experiment(self, start_time: float, stop_time=None, tolerance=None) -> None:
        self._allowed("fmi2SetupExperiment", INSTANTIATED)
        try:
            self.time = self.start_time = check_finite("startTime", start_time)
            if stop_time is not None:
                self.stop_time = check_finite("stopTime", stop_time)
                if self.stop_time < self.start_time:
                    raise ParameterError("stopTime", stop_time, f">= startTime = {self.start_time!r}")
        except ParameterError as error:
            self._raise(error)

    def enter_initialization_mode(self) -> None:
        self._allowed("fmi2EnterInitializationMode", INSTANTIATED)
        self.phase = INITIALIZATION

    def terminate(self) -> None:
        self._allowed("fmi2Terminate", STEP)
        self.phase = TERMINATED

    def _set_allowed(self, name: str) -> None:
        if self.phase == TERMINATED:
            self._raise(CallRefused(f"fmi2Set* of {name} is not allowed when the FMU is terminated "
                                    "(FMI 2.0 co-simulation state machine)"))

    def exit_initialization_mode(self) -> None:
        self._allowed("fmi2ExitInitializationMode", INITIALIZATION)
        try:
            self.model = FmuComputation.from_values(self.values)
            self.state = self.model.solver.initial_state()
            # loads the numba kernels (from the on-disk cache) now, not in the first doStep
            self.model.solver.run(self.state, self.model.solver.options.step, record_every=NO_RECORDING)
        except GranbeamError as error:
            self.model = None
            self._raise(error)
        self.phase = STEP
        self._update_outputs(self.state, 0.0)

    def do_step(self, current_time: float, step_size: float) -> bool:
        self._allowed("fmi2DoStep", STEP)
        try:
            self._bounded(current_time, step_size)
        except CallRefused as error:
            self._raise(error)
        try:
            return self._step(current_time, step_size)
        except GranbeamError as error:  # fmi2Discard: the master may retry another step
            self._log(f"doStep at t = {current_time!r}: {error}", Fmi2Status.discard)
        except Exception:  # never let an exception reach the wrapper (it would free the instance)
            self._log(f"doStep at t = {current_time!r}: internal error\n{traceback.format_exc()}",
                      Fmi2Status.discard)
        return False

    def _bounded(self, current_time: float, step_size: float) -> None:
        """Refuse, before any work, a step past the stop time or of more internal steps than
        one call may take (NaN and non-positive steps are left to ``_step``: fmi2Discard)."""
        try:
            now, step = float(current_time), float(step_size)
        except (TypeError, ValueError):
            return
        if not (math.isfinite(now) and math.isfinite(step) and step > 0.0):
            return
        if self.stop_time is not None and now + step > self.stop_time + TIME_SLACK * max(step, abs(self.stop_time)):
            raise CallRefused(f"fmi2DoStep from t = {now!r} by {step!r} s ends past the experiment's stop "
                              f"time {self.stop_time!r} s (fmi2SetupExperiment)")
        internal = step / self.values["solver.internal_step"]
        if internal > MAX_INTERNAL_STEPS_PER_CALL:
            raise CallRefused(f"fmi2DoStep of {step!r} s needs {internal:.3g} internal steps of "
                              f"solver.internal_step = {self.values['solver.internal_step']!r} s, more than "
                              f"the {MAX_INTERNAL_STEPS_PER_CALL} one call may take; split the step")

    def _step(self, current_time: float, step_size: float) -> bool:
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
            elif self.model is not None and self.model.key == fixed_key(values):
                model = self.model
            else:
                model = FmuComputation.from_values(values)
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
        self.phase = STEP if model is not None else INSTANTIATED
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
            pythonfmu_refcounts.before_raise(self)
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
