"""The study's reference numbers, as data, each with its source and the tolerance the test suite
holds it to (docs/model.md sections 5-6; docs/route-to-chaos.md; docs/melnikov.md).

Li et al., *Chaotic dynamics of granules-beam coupled vibration: Route and threshold* (the study)
publishes the route to chaos of its numerical section (validation preset, omega = 0.8) and the
measured levels of its experiment (H = 45 mm, 350 Hz). The Melnikov values are the closed form
of docs/model.md section 5 for the study's parameters, printed in docs/melnikov.md and checked
by quadrature in tests/test_melnikov.py. ``granbeam reproduce`` (granbeam.analysis.reproduce)
sets the project's numbers beside these; tests/test_reproduce.py checks that they agree.
"""

from __future__ import annotations

from dataclasses import dataclass

STUDY = "Li et al., Chaotic dynamics of granules-beam coupled vibration: Route and threshold"


@dataclass(frozen=True)
class Reference:
    """One number: ``value`` (in ``unit``), agreement when within [low, high], and where it comes
    from (``source``) and where the suite checks it (``checked_in``)."""

    name: str
    value: float
    low: float
    high: float
    unit: str
    source: str
    checked_in: str

    def __post_init__(self) -> None:
        if not self.low <= self.value <= self.high:
            raise ValueError(f"{self.name}: value {self.value} outside its band [{self.low}, {self.high}]")

    def holds(self, value: float | None) -> bool:
        """True when ``value`` lies in the band."""
        return value is not None and self.low <= value <= self.high


@dataclass(frozen=True)
class LevelReference:
    """A drive level with the response class the study reports there."""

    force: float  # F0 (N) or F1 (per unit mass)
    label: str  # 'P1', 'P2', ..., 'chaos'
    symmetric: bool | None = None


# ----------------------------------------------------------------------------- numerical study, q = 1.1

ROUTE_ORDER = 1.1
ROUTE_OMEGA = 0.8
ROUTE_THRESHOLD = Reference(
    "numerical chaos threshold F1 at q = 1.1", 0.451, 0.4505, 0.4525, "per unit mass",
    f"{STUDY}, numerical section: chaos at F1 of about 0.451 (docs/model.md section 6)",
    "tests/test_route.py::test_threshold_cli_json (0.4505 <= threshold <= 0.4525, fine step 0.0005)")

# the route: symmetric P1, symmetry breaking, period doubling into chaos (the study's order of
# events); the levels are those tests/test_route.py holds the continuation to
ROUTE_LEVELS = (
    LevelReference(0.40, "P1", True),
    LevelReference(0.444, "P1", False),
    LevelReference(0.448, "P2"),
    LevelReference(0.4505, "P4"),
    LevelReference(0.453, "chaos"),
)
ROUTE_SOURCE = (f"{STUDY}, numerical section at q = 1.1: symmetric P1, symmetry breaking, period 2, 4, 8, "
                "chaos (docs/model.md section 6); levels of "
                "tests/test_route.py::test_continuation_finds_symmetry_breaking_and_period_doubling")

# Melnikov threshold F1 of the validation preset at omega = 0.8 (the theory of figure 6): 6 digits
# as printed, so a band of 1e-6 about each
MELNIKOV_VALIDATION = {
    1.1: 0.372277, 1.2: 0.363771, 1.3: 0.355422, 1.4: 0.347270, 1.5: 0.339355,
    1.6: 0.331715, 1.7: 0.324393, 1.8: 0.317427, 1.9: 0.310857,
}
MELNIKOV_DIGITS = 1e-6
MELNIKOV_SOURCE = ("docs/melnikov.md, Numbers (the closed form of docs/model.md section 5, "
                   "checked by quadrature in tests/test_melnikov.py)")
MELNIKOV_BELOW = (f"{STUDY}: the Melnikov thresholds lie below the numerical ones and follow the same "
                  "trend in q (tests/test_route.py::test_threshold_cli_json asserts below at q = 1.1)")


def melnikov_reference(order: float) -> Reference:
    """The printed Melnikov F1 at ``order`` (one of 1.1 .. 1.9)."""
    value = MELNIKOV_VALIDATION[round(order, 1)]
    return Reference(f"Melnikov threshold F1 at q = {order:g}", value, value - MELNIKOV_DIGITS,
                     value + MELNIKOV_DIGITS, "per unit mass", MELNIKOV_SOURCE, "tests/test_melnikov.py")


# ----------------------------------------------------------------------------- the experiment, H = 45 mm

EXPERIMENT_FREQUENCY = 350.0  # Hz
EXPERIMENT_MELNIKOV = Reference(
    "Melnikov threshold F0 at 350 Hz", 11.9675, 11.967, 11.968, "N",
    "docs/model.md section 5 and docs/melnikov.md (F_c = 149.99 m/s^2, F1 = F0 = 11.9675 N)",
    "tests/test_melnikov.py (the rig at 350 Hz against quadrature, F = 150 m/s^2)")
EXPERIMENT_LEVELS = (
    LevelReference(2.5, "P1"),
    LevelReference(6.0, "P2"),
    LevelReference(9.0, "P4"),
    LevelReference(9.5, "chaos"),
)
EXPERIMENT_SOURCE = f"{STUDY}, experiment at H = 45 mm, 350 Hz: P1 at 2.5 N, P2 at 6 N, P4 at 9 N, chaos at 9.5 N"
FREQUENCY_SOURCE = (f"{STUDY}, figure 10: the measured chaos threshold F0 rises with the drive "
                    "frequency at every bead depth (H = 25, 35, 45 mm)")
EXPERIMENT_ESCAPE = Reference(
    "model: escape from period 1 at 350 Hz", 31.2, 27.0, 34.0, "N",
    "docs/route-to-chaos.md (threshold --preset experiment-h45: no chaotic level before escape at 31.2 N)",
    "tests/test_figures.py::test_no_chaos_before_escape_is_said_and_marked (escape found in 27 .. 34 N)")
