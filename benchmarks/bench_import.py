"""``granbeam import`` speed: a CSV recording into a rig log, against numpy parsing the same file.

    PYTHONPATH=. .venv/bin/python benchmarks/bench_import.py [--seconds 10] [--repeat 3]

The file: SECONDS at 20 kHz, six columns (time, generator, force, three gauges in V, 17
significant digits), five amplitude levels of a phase-continuous 260.4 Hz sine, gauges a
shifted copy with 2e-8 V of noise on the ADC grid, for the default scene (amplifier, exciter, force sensor,
three gauges). Timed in the same run: ``np.loadtxt`` of the whole file (the parsing floor,
which holds the file whole), the first pass alone (``recording_import.survey``: every row
checked, the levels found) and the whole import (both passes and the log). Writes
benchmarks/RESULTS-import.md.
"""

from __future__ import annotations

import argparse
import math
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from granbeam.shaker_bridge import recording_import
from granbeam.shaker_bridge.scene import default_scene

FS = 20000.0
HERE = Path(__file__).parent


def make_csv(path: Path, scene, seconds: float, rng: np.random.Generator) -> tuple[int, list[int]]:
    n = int(seconds * FS)
    amplitudes = [0.6707, 0.7379, 0.7546, 0.7563, 0.7614]
    edges = [round(k * n / len(amplitudes)) for k in range(len(amplitudes) + 1)]
    a = np.concatenate([np.full(edges[k + 1] - edges[k], amplitudes[k]) for k in range(len(amplitudes))])
    t = np.arange(n) / FS
    command = a * np.sin(2.0 * math.pi * 260.4 * t)
    force = 10.0 * command
    step = scene.gauges.adc_step  # a DAQ's values: on its ADC grid, stored as counts
    gauges = [np.round((2e-5 * np.sin(2.0 * math.pi * 260.4 * t - 0.3) * a + rng.normal(0.0, 2e-8, n)) / step) * step
              for _ in range(3)]
    with open(path, "w") as stream:
        stream.write("time [s], generator [V], force [N], gauge0 [V], gauge1 [V], gauge2 [V]\n")
        np.savetxt(stream, np.column_stack([t, command, force, *gauges]), delimiter=",", fmt="%.17g")
    return n, edges[:-1]


def timed(function, repeat: int) -> tuple[float, object]:
    times, result = [], None
    for _ in range(repeat):
        start = time.perf_counter()
        result = function()
        times.append(time.perf_counter() - start)
    return statistics.median(times), result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    scene = default_scene()
    with tempfile.TemporaryDirectory() as folder:
        csv = Path(folder) / "lab.csv"
        rows, starts = make_csv(csv, scene, args.seconds, np.random.default_rng(1))
        size = csv.stat().st_size
        columns = recording_import.read_layout(csv, scene)
        recording_import.import_recording(csv, scene, Path(folder) / "warm.mcap")  # numba kernels loaded
        t_loadtxt, _ = timed(lambda: np.loadtxt(csv, delimiter=",", skiprows=1), args.repeat)
        t_survey, found = timed(lambda: recording_import.survey(csv, columns, scene), args.repeat)
        t_import, result = timed(lambda: recording_import.import_recording(csv, scene, Path(folder) / "lab.mcap",
                                                                            force=True), args.repeat)
        log_bytes = (Path(folder) / "lab.mcap").stat().st_size
    found_starts = [s.start for s in found.levels]
    assert found_starts == starts, (found_starts, starts)
    lines = [
        "## Importing a lab's recording (`granbeam import`)",
        "",
        "Command:",
        "",
        f"    PYTHONPATH=. .venv/bin/python benchmarks/bench_import.py --seconds {args.seconds:g} "
        f"--repeat {args.repeat}",
        "",
        f"The file: {rows} rows ({args.seconds:g} s at 20 kHz) of six columns (time, generator, force, three gauges "
        f"in V) at 17 digits, {size / 1e6:.1f} MB, five levels of a 260.4 Hz sine; the default scene. The log: "
        f"{log_bytes / 1e6:.2f} MB. Level starts found: {found_starts} (the file's own: the same). Machine: 2 cores "
        "shared with other jobs; medians of the runs; only the ratios within one run mean anything.",
        "",
        "| step | s (median) | us a row | x np.loadtxt |",
        "|---|---|---|---|",
        f"| `np.loadtxt` of the whole file (holds it whole) | {t_loadtxt:.3f} | {1e6 * t_loadtxt / rows:.2f} | 1 |",
        f"| first pass (`survey`: every row checked, levels found) | {t_survey:.3f} | {1e6 * t_survey / rows:.2f} "
        f"| {t_survey / t_loadtxt:.2f} |",
        f"| **whole import** (both passes, the log written) | **{t_import:.3f}** | {1e6 * t_import / rows:.2f} "
        f"| {t_import / t_loadtxt:.2f} |",
        "",
        f"Levels found: {len(result.levels)}; memory stays bounded whatever the file's length "
        "(tests/test_import.py, `test_memory_does_not_grow_with_the_file`).",
        "",
    ]
    (HERE / "RESULTS-import.md").write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
