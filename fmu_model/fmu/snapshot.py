"""The pythonfmu FMU's state (fmi2GetFMUstate) and its bytes (fmi2SerializeFMUstate)."""

from __future__ import annotations

import io
import json
from dataclasses import dataclass

import numpy as np

from ..errors import ParameterError
from ..solver import SolverState
from .interface import start_values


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
        values = {**start_values(), **header["values"]}
        return cls(values=values, outputs=header["outputs"], time=float(header["time"]),
                   start_time=float(header["start_time"]), stopped=str(header["stopped"]), solver_state=state)


@dataclass(frozen=True)
class UnreadableState:
    """What fmi2DeSerializeFMUstate made of bytes it could not read (refused when set)."""

    reason: str
