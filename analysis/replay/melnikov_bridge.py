"""The Melnikov bridge: the threshold of the oscillator rebuilt from the recorded scene, the
observed threshold (the F0 of the first chaotic level) to compare with it, and, for a run that
escaped without chaos, why (``granbeam.analysis.explain``)."""

from __future__ import annotations

import math

from granbeam.shaker_bridge.scene_beam import plant_model

from ..classify import ResponseClass
from ..explain import EscapeWithoutChaos, escape_without_chaos
from ..melnikov import ChaosThreshold, chaos_threshold
from .log import RunLog
from .results import LevelAnalysis


def melnikov_threshold(log: RunLog, frequency: float) -> ChaosThreshold | None:
    """The Melnikov threshold at ``frequency`` (Hz) of the oscillator the recorded scene
    integrates (``granbeam.shaker_bridge.scene_beam.plant_model``), with F0 at its drive position."""
    if log.scene is None:
        return None
    oscillator, system = plant_model(log.scene.plant, log.scene.gauges)
    return chaos_threshold(oscillator, 2.0 * math.pi * frequency, system.drive_factor)


def escape_explanation(log: RunLog, analyses: tuple[LevelAnalysis, ...],
                       frequency: float) -> EscapeWithoutChaos | None:
    """Why no level was chaotic when the run escaped: the escape F0 against the Melnikov F0 and
    the scaled damping of the recorded plant at ``frequency`` (Hz); None if a level was chaotic,
    nothing escaped or the log carries no scene."""
    if log.scene is None or any(a.chaotic for a in analyses):
        return None
    escaped = next((a for a in analyses if a.response is not None and a.response.kind is ResponseClass.ESCAPED
                    and a.F0), None)
    if escaped is None:
        return None
    before = [a for a in analyses[: analyses.index(escaped)]
              if a.response is not None and a.response.kind is ResponseClass.PERIODIC]
    oscillator, system = plant_model(log.scene.plant, log.scene.gauges)
    factor = system.drive_factor
    return escape_without_chaos(oscillator, 2.0 * math.pi * frequency, escaped.F0 * abs(factor), factor,
                                highest_period=max((a.response.period for a in before), default=None),
                                last_regular_F1=max(a.F0 for a in before) * abs(factor) if before else None)


def observed_thresholds(analyses: tuple[LevelAnalysis, ...]) -> tuple[LevelAnalysis | None, float | None, float | None]:
    """(first chaotic level, its F0, the largest F0 of the periodic levels before it), N."""
    first = next((a for a in analyses if a.chaotic), None)
    if first is None:
        return None, None, None
    regular = [a.F0 for a in analyses[: analyses.index(first)]
               if a.response is not None and a.response.kind is ResponseClass.PERIODIC and a.F0]
    return first, first.F0, max(regular) if regular else None
