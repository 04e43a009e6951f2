"""The pyplot of every granbeam figure (Agg, no display), the one PNG writer, axis helpers."""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib import ticker  # noqa: E402

from granbeam.fmu_model.output_files import temporary_path  # noqa: E402

DPI = 120


def save(fig, path: str | Path, dpi: int = DPI, tight: bool = True) -> Path:
    """Write ``fig`` to ``path`` (parent folders made), close it, return the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if tight:
        fig.tight_layout()
    with temporary_path(path) as temporary:  # a rename: a link planted at path is not followed
        fig.savefig(temporary, dpi=dpi, format=path.suffix.lstrip(".") or None)
    plt.close(fig)
    return path


def finish(fig, path: str | Path | None, dpi: int = DPI, tight: bool = True):
    """The end of every figure function: ``save`` to ``path``, or, with ``path`` None, the
    open ``Figure`` itself (so its axes can be inspected; close it with ``plt.close``)."""
    if path is None:
        if tight:
            fig.tight_layout()
        return fig
    return save(fig, path, dpi=dpi, tight=tight)


def engineering_scale(values, unit: str) -> tuple[float, str]:
    """(factor, label unit) that brings ``values`` (in ``unit``) to a tick range of 0.1 .. 1000:
    a power of ten 10^(3k) written into the label, e.g. (1e-6, 'x 1e6 N/m^4') for 3e15 N/m^4.
    The factor multiplies the values; a unit of '1' gives a bare 'x 1e..' or ''."""
    finite = [abs(float(v)) for v in values if math.isfinite(float(v)) and float(v) != 0.0]
    if not finite:
        return 1.0, unit
    exponent = 3 * math.floor(math.log10(max(finite)) / 3)
    if exponent == 0:
        return 1.0, unit
    label = f"1e{exponent} {unit}" if unit not in ("", "1") else f"1e{exponent}"
    return 10.0 ** (-exponent), label


def plain_ticks(*axes) -> None:
    """No offset or scientific-notation corner labels on the linear axes of ``axes``: the
    unit or scale belongs in the axis label (see ``engineering_scale``)."""
    for ax in axes:
        for axis in (ax.xaxis, ax.yaxis):
            formatter = axis.get_major_formatter()
            if isinstance(formatter, ticker.ScalarFormatter):
                formatter.set_useOffset(False)
                formatter.set_scientific(False)
