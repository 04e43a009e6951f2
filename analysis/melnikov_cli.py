"""``granbeam melnikov`` and ``granbeam melnikov-map``: the Melnikov chaos threshold (MODEL.md section 5).

The numbers come from ``analysis.melnikov``; this module parses arguments and
writes JSON, CSV and PNG files.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np

from fmu_model.errors import ParameterError, check_finite, check_positive
from fmu_model.parameters import check_order
from fmu_model.presets import PRESETS, Preset, get_preset

from .melnikov import (
    FREQUENCY_BAND,
    ChaosThreshold,
    MapPlane,
    ThresholdMap,
    order_table,
    preset_threshold,
    threshold_map,
)

TABLE_ORDERS = tuple(round(1.1 + 0.1 * i, 1) for i in range(9))  # q = 1.1 .. 1.9 (figure 6)
TABLE_CSV = "melnikov_q_table.csv"
TABLE_JSON = "melnikov_q_table.json"


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "melnikov",
        help="Melnikov chaos threshold of a preset",
        description="Melnikov threshold amplitude of a preset (MODEL.md section 5): Fc per unit mass, "
        "F1 (modal force) and, for physical presets, F0 (N) at the drive point. "
        "With --q-table DIR, write the thresholds over q = 1.1 .. 1.9 as CSV and JSON instead.",
    )
    parser.add_argument("--preset", choices=sorted(PRESETS), default="validation")
    order = parser.add_mutually_exclusive_group()
    order.add_argument("--q", type=float, help="order of the Caputo derivative, 1 < q < 2")
    order.add_argument("--q-table", type=Path, metavar="DIR",
                       help=f"write {TABLE_CSV} and {TABLE_JSON} (q = 1.1 .. 1.9) into DIR")
    frequency = parser.add_mutually_exclusive_group()
    frequency.add_argument("--omega", type=float, help="drive angular frequency (rad/s, or per unit time)")
    frequency.add_argument("--frequency", type=float, help="drive frequency (Hz; physical presets only)")
    parser.add_argument("--kN", type=float, help="replace the ADL cubic stiffness k_N (N/m^4; physical presets)")
    parser.add_argument("--gamma1", type=float,
                        help="replace the modal cubic stiffness gamma_1 (validation preset; < 0 = softening)")
    parser.add_argument("--plot", type=Path, metavar="FILE.png",
                        help="also draw the unperturbed phase portrait with the heteroclinic orbit (figure 2)")
    parser.add_argument("--json", action="store_true", help="print JSON only")
    parser.set_defaults(handler=run_threshold)

    mapper = subparsers.add_parser(
        "melnikov-map",
        help="Melnikov threshold maps over q-f, beta0-f, kL-f, kN-f",
        description="Heat maps (PNG) and tables (CSV) of the Melnikov threshold F0 (N) over a "
        "granular-load parameter and the drive frequency, around a physical preset (figure 9 of the study).",
    )
    mapper.add_argument("--preset", choices=sorted(PRESETS), default="experiment-h45")
    mapper.add_argument("--plane", choices=[p.value for p in MapPlane] + ["all"], default="all")
    mapper.add_argument("--out", type=Path, required=True, metavar="DIR", help="output directory")
    mapper.add_argument("--f-min", type=float, default=FREQUENCY_BAND[0], help="lowest frequency (Hz)")
    mapper.add_argument("--f-max", type=float, default=FREQUENCY_BAND[1], help="highest frequency (Hz)")
    mapper.add_argument("--nf", type=int, default=161, help="frequencies on the axis (>= 2)")
    mapper.add_argument("--n", type=int, default=121, help="parameter values on the axis (>= 2)")
    mapper.add_argument("--json", action="store_true", help="print the written files as JSON")
    mapper.set_defaults(handler=run_map)


# ----------------------------------------------------------------------------- melnikov


def preset_from_args(args: argparse.Namespace) -> Preset:
    """The preset with --q, --kN or --gamma1 applied, validated where they enter."""
    preset = get_preset(args.preset)
    if args.q is not None:
        preset = preset.with_order(check_order("--q", args.q))
    if args.kN is not None:
        if not preset.physical:
            raise ParameterError("--kN", args.kN, "only with a physical preset; use --gamma1")
        check_finite("--kN", args.kN)
        if not args.kN < 0.0:
            raise ParameterError("--kN", args.kN, "< 0 (a softening cubic)",
                                 "the Melnikov criterion needs the saddles of a softening cubic")
        system = preset.beam_system
        system = replace(system, load=replace(system.load, cubic_stiffness=args.kN))
        preset = replace(preset, beam_system=system, oscillator=system.modal())
    if args.gamma1 is not None:
        if preset.physical:
            raise ParameterError("--gamma1", args.gamma1, "only with the validation preset; use --kN")
        check_finite("--gamma1", args.gamma1)
        if not args.gamma1 < 0.0:
            raise ParameterError("--gamma1", args.gamma1, "< 0 (a softening cubic)",
                                 "the Melnikov criterion needs the saddles of a softening cubic")
        preset = replace(preset, oscillator=replace(preset.oscillator, cubic_stiffness=args.gamma1))
    if preset.oscillator.gamma <= 0.0:
        raise ParameterError("gamma_1", preset.oscillator.cubic_stiffness, "< 0 (a softening cubic)",
                             "the Melnikov criterion needs the saddles of a softening cubic")
    return preset


def omega_from_args(preset: Preset, args: argparse.Namespace) -> float:
    """The drive angular frequency: --omega, --frequency (Hz, physical presets) or the preset's."""
    if args.frequency is not None:
        if not preset.physical:
            raise ParameterError("--frequency", args.frequency,
                                 "only with a physical preset (experiment-h45); use --omega")
        return 2.0 * math.pi * check_positive("--frequency", args.frequency)
    if args.omega is not None:
        return check_positive("--omega", args.omega)
    return preset.drive.angular_frequency


def write_order_table(rows: tuple[ChaosThreshold, ...], directory: Path, preset: Preset) -> list[Path]:
    """The q-table as CSV (one row per q) and JSON (preset, units and the rows)."""
    directory.mkdir(parents=True, exist_ok=True)
    records = [row.as_dict() for row in rows]
    keys = list(records[0])
    csv_path = directory / TABLE_CSV
    with csv_path.open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=keys)
        writer.writeheader()
        writer.writerows(records)
    json_path = directory / TABLE_JSON
    json_path.write_text(json.dumps({"preset": preset.name, "units": units(preset), "rows": records}, indent=1))
    return [csv_path, json_path]


def units(preset: Preset) -> dict:
    if preset.physical:
        return {"threshold_Fc": "m/s^2", "threshold_F1": "N", "threshold_F0": "N", "omega": "rad/s",
                "frequency": "Hz", "natural_frequency": "rad/s", "gamma": "1/(m^2 s^2)", "mu": "1/s",
                "beta": "s^(q-2)", "modal_mass": "kg", "damping_term": "m^2/s",
                "fractional_term": "m^2/s", "forcing_gain": "s", "I3": "s^(3-q)"}
    return {"all": "per unit mass, the study's dimensionless units"}


def run_threshold(args: argparse.Namespace) -> int:
    preset = preset_from_args(args)
    omega = omega_from_args(preset, args)
    if args.q_table is not None:
        rows = order_table(preset, TABLE_ORDERS, omega)
        paths = write_order_table(rows, args.q_table, preset)
        if args.json:
            print(json.dumps({"preset": preset.name, "omega": omega, "files": [str(p) for p in paths],
                              "rows": [r.as_dict() for r in rows]}))
        else:
            print(f"{preset.name}: Melnikov thresholds at omega = {omega:.6g}")
            for row in rows:
                line = f"  q = {row.order:.1f}: F1 = {row.modal_force:.6g}"
                if row.drive_force is not None:
                    line += f" N, F0 = {row.drive_force:.6g} N"
                print(line)
            for path in paths:
                print(f"wrote {path}")
        return 0
    threshold = preset_threshold(preset, omega)
    report = {"preset": preset.name, **threshold.as_dict()}
    if args.plot is not None:
        from .figures.melnikov import plot_phase_portrait  # matplotlib only when drawing

        report["plot"] = str(plot_phase_portrait(preset, args.plot))
    if args.json:
        print(json.dumps(report))
        return 0
    unit = " N" if preset.physical else ""
    print(f"{preset.name}: q = {threshold.order:.6g}, omega = {omega:.6g} "
          f"({'rad/s, f = %.6g Hz' % threshold.frequency if preset.physical else 'per unit time'}), "
          f"omega_0 = {threshold.natural_frequency:.6g}")
    print(f"  M(tau) = G F sin(omega tau) + D_mu + D_beta with G = {report['forcing_gain']:.6g}, "
          f"D_mu = {report['damping_term']:.6g}, D_beta = {report['fractional_term']:.6g} (I3 = {report['I3']:.6g})")
    print(f"  threshold Fc = {threshold.force_per_unit_mass:.6g} per unit mass, "
          f"F1 = {threshold.modal_force:.6g}{unit}")
    if threshold.drive_force is not None:
        print(f"  threshold F0 = {threshold.drive_force:.6g} N at the drive point "
              f"(drive factor {threshold.drive_factor:.6g})")
    if "plot" in report:
        print(f"wrote {report['plot']}")
    return 0


# ----------------------------------------------------------------------------- melnikov-map


def parameter_header(plane: MapPlane) -> str:
    return plane.symbol if plane.unit == "1" else f"{plane.symbol} ({plane.unit})"


def write_map_csv(result: ThresholdMap, path: Path) -> Path:
    """Long table: one row per (parameter, frequency) with F0 and F1 (N)."""
    with path.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow([parameter_header(result.plane), "frequency (Hz)", "threshold_F0 (N)",
                         "threshold_F1 (N)", "natural_frequency (rad/s)"])
        for i, value in enumerate(result.parameter_values):
            for j, f in enumerate(result.frequencies):
                writer.writerow([repr(float(value)), repr(float(f)), repr(float(result.drive_force[i, j])),
                                 repr(float(result.modal_force[i, j])), repr(float(result.natural_frequency[i]))])
    return path


def run_map(args: argparse.Namespace) -> int:
    preset = get_preset(args.preset)
    if not preset.physical:
        raise ParameterError("--preset", args.preset, "a physical preset (experiment-h45)",
                             "the maps vary the granular load of the beam")
    f_min = check_positive("--f-min", args.f_min)
    f_max = check_positive("--f-max", args.f_max)
    if not f_max > f_min:
        raise ParameterError("--f-max", f_max, f"> --f-min = {f_min} Hz")
    for name, count in (("--nf", args.nf), ("--n", args.n)):
        if count < 2 or count > 2001:
            raise ParameterError(name, count, "2 .. 2001")
    if preset.oscillator.gamma <= 0.0:
        raise ParameterError("--preset", args.preset, "a softening preset (k_N < 0)")
    from .figures.melnikov import plot_threshold_map, plot_threshold_maps

    planes = list(MapPlane) if args.plane == "all" else [MapPlane(args.plane)]
    system = preset.beam_system
    frequencies = np.linspace(f_min, f_max, args.nf)
    args.out.mkdir(parents=True, exist_ok=True)
    written, results = [], []
    for plane in planes:
        base = float(getattr(system.load, plane.load_field))
        result = threshold_map(system, plane, plane.default_values(base, args.n), frequencies,
                               base_frequency=preset.drive.frequency)
        stem = f"melnikov_map_{plane.value}"
        title = f"{preset.name}: Melnikov threshold over {plane.symbol}-f"
        written.append(str(write_map_csv(result, args.out / f"{stem}.csv")))
        written.append(str(plot_threshold_map(result, args.out / f"{stem}.png", title)))
        results.append(result)
    if len(results) == len(MapPlane):
        written.append(str(plot_threshold_maps(results, args.out / "melnikov_maps.png",
                                               f"{preset.name}: Melnikov threshold F0 over four planes "
                                               f"(q = {preset.oscillator.order:g})")))
    if args.json:
        print(json.dumps({"preset": preset.name, "files": written}))
    else:
        for path in written:
            print(f"wrote {path}")
    return 0
