"""Vectorised Melnikov threshold map vs a scalar loop over the same grid (docs/model.md section 5).

Run: .venv/bin/python benchmarks/bench_melnikov.py [--n 121] [--nf 161] [--repeat 3]

Times, side by side in one process, (a) ``threshold_map`` (one modal projection
per parameter value, one vectorised evaluation over the grid), (b) a Python loop
calling ``chaos_threshold`` at every grid point on the same prebuilt
oscillators, and (c) that loop rebuilding the BeamSystem at every point; checks
that all three give the same numbers and prints the ratios.
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import replace

import numpy as np

from granbeam.analysis.melnikov import MapPlane, chaos_threshold, threshold_map
from granbeam.fmu_model import get_preset


def best_of(repeat: int, function) -> tuple[float, object]:
    best, result = math.inf, None
    for _ in range(repeat):
        start = time.perf_counter()
        result = function()
        best = min(best, time.perf_counter() - start)
    return best, result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=121, help="parameter values")
    parser.add_argument("--nf", type=int, default=161, help="frequencies")
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    system = get_preset("experiment-h45").beam_system
    plane = MapPlane.Q_F
    values = plane.default_values(system.load.order, args.n)
    frequencies = np.linspace(200.0, 600.0, args.nf)

    t_vector, result = best_of(args.repeat, lambda: threshold_map(system, plane, values, frequencies))

    systems = [replace(system, load=replace(system.load, order=float(q))) for q in values]
    oscillators = [s.modal() for s in systems]

    def scalar_prebuilt() -> np.ndarray:
        return np.array([[chaos_threshold(o, 2.0 * math.pi * f, s.drive_factor).drive_force
                          for f in frequencies] for o, s in zip(oscillators, systems)])

    def scalar_rebuilt() -> np.ndarray:
        out = np.empty((values.size, frequencies.size))
        for i, q in enumerate(values):
            for j, f in enumerate(frequencies):
                s = replace(system, load=replace(system.load, order=float(q)))
                out[i, j] = chaos_threshold(s.modal(), 2.0 * math.pi * f, s.drive_factor).drive_force
        return out

    t_prebuilt, loop = best_of(args.repeat, scalar_prebuilt)
    t_rebuilt, loop_rebuilt = best_of(1, scalar_rebuilt)
    error = max(np.max(np.abs(loop / result.drive_force - 1.0)),
                np.max(np.abs(loop_rebuilt / result.drive_force - 1.0)))
    points = values.size * frequencies.size
    print(f"grid {values.size} x {frequencies.size} = {points} points (plane {plane.value}), "
          f"max relative difference {error:.1e}")
    print(f"vectorised threshold_map      : {t_vector * 1e3:9.2f} ms  ({t_vector / points * 1e9:8.1f} ns/point)")
    print(f"scalar loop, prebuilt models  : {t_prebuilt * 1e3:9.2f} ms  ratio {t_prebuilt / t_vector:7.1f}x")
    print(f"scalar loop, rebuilt per point: {t_rebuilt * 1e3:9.2f} ms  ratio {t_rebuilt / t_vector:7.1f}x")


if __name__ == "__main__":
    main()
