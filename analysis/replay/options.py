"""How the replay analyses each level (``ReplayOptions``)."""

from __future__ import annotations

from dataclasses import dataclass, field

from granbeam.fmu_model.errors import ParameterError, check_positive

from ..classify import ClassifierOptions


@dataclass(frozen=True)
class ReplayOptions:
    """How each level is analysed (see the module docstring).

    ``settle_fraction``: part of each level left to the transient; ``max_periods``:
    longest analysis window (drive periods); ``samples_per_period``: even, the grid the
    classifier sees; ``harmonics``: low-pass cutoff in multiples of the drive frequency;
    ``noise_margin``: tolerances = margin x sqrt2 x noise / amplitude, floored at the
    classifier's own; ``in_phase_correlation`` and ``in_phase_degrees``: the gauge
    criterion; ``broadband_db``: height of the broadband floor above the noise floor;
    ``band_width_db``: the band is where the floor stays within this of its highest point;
    ``classifier``: the base options of ``granbeam.analysis.classify``;
    ``max_window_samples``: the longest span of one channel a level's analysis holds at
    once (its classification window at most; the noise of a longer settled part is
    Welch-averaged over pieces of this length, the drive chain's counts are read in them):
    what bounds the replay's memory, whatever the level's length.
    """

    settle_fraction: float = 0.5
    max_periods: int = 256
    samples_per_period: int = 32
    harmonics: float = 8.0
    noise_margin: float = 6.0
    in_phase_correlation: float = 0.99
    in_phase_degrees: float = 10.0
    broadband_db: float = 10.0
    band_width_db: float = 10.0
    classifier: ClassifierOptions = field(default_factory=ClassifierOptions)
    max_window_samples: int = 1 << 20

    def __post_init__(self) -> None:
        if not 0.0 <= self.settle_fraction < 1.0:
            raise ParameterError("settle_fraction", self.settle_fraction, "0 <= settle_fraction < 1")
        minimum = 2 * self.classifier.max_period
        if not isinstance(self.max_periods, int) or self.max_periods < minimum:
            raise ParameterError("max_periods", self.max_periods, f"an integer >= {minimum} (2 max_period)")
        sp = self.samples_per_period
        if not isinstance(sp, int) or sp < 8 or sp % 2:
            raise ParameterError("samples_per_period", sp, "an even integer >= 8")
        check_positive("harmonics", self.harmonics)
        check_positive("noise_margin", self.noise_margin)
        if not 0.0 < self.in_phase_correlation < 1.0:
            raise ParameterError("in_phase_correlation", self.in_phase_correlation, "0 < value < 1")
        if not 0.0 < self.in_phase_degrees <= 90.0:
            raise ParameterError("in_phase_degrees", self.in_phase_degrees, "0 < value <= 90")
        if not isinstance(self.max_window_samples, int) or not 4096 <= self.max_window_samples <= 1 << 26:
            raise ParameterError("max_window_samples", self.max_window_samples, "an integer in 4096 .. 2**26")
        check_positive("broadband_db", self.broadband_db)
        check_positive("band_width_db", self.band_width_db)

    @property
    def min_periods(self) -> int:
        """Shortest analysable window: the classifier's 2 max_period section points."""
        return 2 * self.classifier.max_period
