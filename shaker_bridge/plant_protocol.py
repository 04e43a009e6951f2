"""What every plant of the rig is: the ``Plant`` protocol and the ``PlantOutputs`` it returns.

A plant takes the point force F0 at the drive position (N) on the DAQ clock and returns the
beam's physical outputs at the same sample times, with the same meaning for every number of
modes: one mode is the ordinary case of the N-mode model.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np


@dataclass(frozen=True)
class PlantOutputs:
    """The beam at the sample times of one block: ``midspan`` deflection w(L/2) (m), the
    bending ``strains`` at each gauge (m/m, bottom surface; empty without gauges) and the
    ``bead_force`` the beads put on the beam, as a point force (N). NaN after an escape."""

    midspan: np.ndarray
    strains: tuple[np.ndarray, ...]
    bead_force: np.ndarray


class Plant(Protocol):
    """The beam of the rig (native solver or FMU)."""

    escaped: bool
    t_escape: float | None
    steps: int

    def describe(self) -> dict:
        """What the plant is and what it trades (solver step, memory, modes), for the log."""

    def attachments(self) -> tuple[tuple[str, str, bytes], ...]:
        """Files the log carries about the plant: (name, media type, content), none for most."""

    def process(self, force: np.ndarray) -> PlantOutputs:
        """Advance over the sample times of ``force`` (point force F0, N)."""

    def close(self) -> None:
        """Release what the plant holds (an FMU instance, files)."""
