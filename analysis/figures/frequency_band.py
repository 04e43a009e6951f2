"""The chaos threshold against the drive frequency (the study's figure 10): the numerical
first-chaos threshold, the Melnikov threshold and the escape amplitude of a
``granbeam.analysis.thresholds.FrequencyThresholds``, with measured thresholds on top.

A physical preset is drawn as F0 (N) against f (Hz); the validation preset as F1 (per unit
mass) against omega (dimensionless).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ..thresholds import FrequencyThresholds, MeasuredThreshold
from .base import finish, plain_ticks, plt

MEASURED_MARKERS = ("D", "^", "v", "P", "*", "h")


def plot_frequency_thresholds(band: FrequencyThresholds, path: Path | None,
                              measured: Sequence[MeasuredThreshold] = (), title: str | None = None):
    """Figure 10: thresholds against frequency. A frequency without chaos before escape is
    circled at its escape amplitude; ``measured`` points are grouped by label."""
    if band.physical:
        x = np.array(band.frequencies)
        x_label, y_label = "drive frequency f (Hz)", "force amplitude F0 (N)"
    else:
        x = np.array(band.angular_frequencies)
        x_label, y_label = "drive frequency omega (per time unit)", "force amplitude F1 (per unit mass)"

    def values(items):
        return np.array([np.nan if v is None else v for v in items], dtype=float)

    rows = band.rows()
    key = "F0" if band.physical else "F1"
    numeric = values(row[f"threshold_{key}"] for row in rows)
    melnikov = values(row[f"melnikov_{key}"] for row in rows)
    escape = values(row[f"escape_{key}"] for row in rows)
    fig, ax = plt.subplots(figsize=(6.8, 4.6))
    ax.plot(x, numeric, "o-", color="C3", label="numerical first chaos (continuation)")
    ax.plot(x, melnikov, "s--", color="k", ms=4, label="Melnikov criterion")
    ax.plot(x, escape, "v:", color="grey", label="escape from the well")
    no_chaos = np.isnan(numeric) & np.isfinite(escape)
    if np.any(no_chaos):
        ax.plot(x[no_chaos], escape[no_chaos], "o", mfc="none", mec="C3", ms=11, label="no chaos before escape")
    labels = list(dict.fromkeys(m.label for m in measured))
    for i, label in enumerate(labels):
        points = [m for m in measured if m.label == label]
        ax.plot([m.frequency for m in points], [m.force for m in points], MEASURED_MARKERS[i % len(MEASURED_MARKERS)],
                color=f"C{i % 10}", mfc="none", ms=8, ls="none", label=label)
    ax.set_xlabel(x_label)
    ax.set_ylabel(y_label)
    ax.set_ylim(bottom=0.0)
    if title is None:
        title = f"chaos threshold against drive frequency: {band.preset}, q = {band.order:g}"
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    plain_ticks(ax)
    return finish(fig, path)
