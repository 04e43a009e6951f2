"""``granbeam melnikov`` and ``granbeam melnikov-map``: the Melnikov chaos threshold (docs/model.md section 5).

The numbers come from ``granbeam.analysis.melnikov``; this module parses arguments and
writes JSON, CSV and PNG files.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from granbeam.fmu_model import cli_options as opt
from granbeam.fmu_model.errors import ParameterError
from granbeam.fmu_model.output_files import replacing, write_text

TABLE_ORDERS = tuple(round(1.1 + 0.1 * i, 1) for i in range(9))  # q = 1.1 .. 1.9 (figure 6)
TABLE_CSV = "melnikov_q_table.csv"
TABLE_JSON = "melnikov_q_table.json"
MAP_PLANES = ("q-f", "beta0-f", "kL-f", "kN-f")  # granbeam.analysis.melnikov.MapPlane values (numpy-free here)
MAP_BAND = (200.0, 600.0)  # Hz, granbeam.analysis.melnikov.FREQUENCY_BAND
MAX_AXIS = 2001  # values on a map axis
MAX_MAP_FREQUENCY = 10_000.0  # Hz; far above the first modes the threshold grows as exp(pi omega / 2 omega_0)


def register(subparsers) -> None:
    parser = opt.add_command(
        subparsers, "melnikov", handler="granbeam.analysis.melnikov_cli:run_threshold",
        help="Melnikov chaos threshold of a preset",
        description="Melnikov threshold amplitude of a preset (docs/model.md section 5): Fc per unit mass, "
        "F1 (modal force) and, for physical presets, F0 (N) at the drive point. "
        "With --q-table DIR, write the thresholds over q = 1.1 .. 1.9 as CSV and JSON instead.",
        examples=["granbeam melnikov                                  # validation preset, q = 1.1",
                  "granbeam melnikov --preset experiment-h45 --frequency 300",
                  "granbeam melnikov --q 1.5 --gamma1 -0.5 --json",
                  "granbeam melnikov --preset experiment-h45 --q-table tables/"])
    opt.add_preset(parser)
    opt.add_parameters(parser)
    order = parser.add_mutually_exclusive_group()
    opt.add_order(parser, order)
    order.add_argument("--q-table", type=Path, metavar="DIR",
                       help=f"write {TABLE_CSV} and {TABLE_JSON} (q = 1.1 .. 1.9) into DIR (default: one q, no files)")
    opt.add_frequency(parser)
    parser.add_argument("--kN", type=opt.number,
                        help="replace the ADL cubic stiffness k_N (N/m^4, < 0; 'experiment-h45' only; default: the preset's)")
    parser.add_argument("--gamma1", type=opt.number,
                        help="replace the modal cubic stiffness gamma_1 (< 0 = softening; 'validation' only; "
                        "default: the preset's)")
    parser.add_argument("--plot", type=Path, metavar="FILE.png",
                        help="also draw the unperturbed phase portrait with the heteroclinic orbit "
                        "(figure 2; default: no figure)")
    opt.add_json(parser)

    mapper = opt.add_command(
        subparsers, "melnikov-map", handler="granbeam.analysis.melnikov_cli:run_map",
        help="Melnikov threshold maps over q-f, beta0-f, kL-f, kN-f",
        description="Heat maps (PNG) and tables (CSV) of the Melnikov threshold F0 (N) over a "
        "granular-load parameter and the drive frequency, around a physical preset (figure 9 of the study).",
        examples=["granbeam melnikov-map --out maps/",
                  "granbeam melnikov-map --plane q-f --f-min 250 --f-max 450 --nf 81 --n 61 --out maps/"])
    mapper.add_argument("--preset", choices=opt.PHYSICAL_PRESETS, default=opt.PHYSICAL_PRESETS[0],
                        help="physical parameter set whose granular load the maps vary")
    mapper.add_argument("--plane", choices=list(MAP_PLANES) + ["all"], default="all",
                        help="parameter-frequency plane")
    mapper.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder (created)")
    mapper.add_argument("--f-min", type=opt.number, default=MAP_BAND[0],
                        help=f"lowest frequency (Hz, 0 < f <= {MAX_MAP_FREQUENCY:g})")
    mapper.add_argument("--f-max", type=opt.number, default=MAP_BAND[1],
                        help=f"highest frequency (Hz, > --f-min, <= {MAX_MAP_FREQUENCY:g})")
    mapper.add_argument("--nf", type=opt.count, default=161, help=f"frequencies on the axis (2 .. {MAX_AXIS})")
    mapper.add_argument("--n", type=opt.count, default=121, help=f"parameter values on the axis (2 .. {MAX_AXIS})")
    mapper.add_argument("--json", action="store_true", help="print the written files as JSON")


# ----------------------------------------------------------------------------- melnikov


def melnikov_preset(args: argparse.Namespace):
    """The preset with --q, --kN or --gamma1 applied, validated where they enter."""
    from dataclasses import replace

    preset = opt.preset_from_args(args)
    if args.kN is not None:
        if not preset.physical:
            raise opt.OptionError("--kN", f"= {args.kN:g} needs a physical preset; '{preset.name}' "
                                  "is per unit mass: use --gamma1")
        if not args.kN < 0.0:
            raise ParameterError("--kN", args.kN, "< 0 N/m^4 (a softening cubic)",
                                 "the Melnikov criterion needs the saddles of a softening cubic")
        system = preset.beam_system
        with opt.named(cubic_stiffness="--kN"):
            system = replace(system, load=replace(system.load, cubic_stiffness=args.kN))
            preset = replace(preset, beam_system=system, oscillator=system.modal())
    if args.gamma1 is not None:
        if preset.physical:
            raise opt.OptionError("--gamma1", f"= {args.gamma1:g} needs the validation preset; "
                                  f"'{preset.name}' has a beam: use --kN")
        if not args.gamma1 < 0.0:
            raise ParameterError("--gamma1", args.gamma1, "< 0 (a softening cubic)",
                                 "the Melnikov criterion needs the saddles of a softening cubic")
        with opt.named(cubic_stiffness="--gamma1"):
            preset = replace(preset, oscillator=replace(preset.oscillator, cubic_stiffness=args.gamma1))
    if preset.oscillator.gamma <= 0.0:
        raise opt.OptionError("--preset", f"{preset.name}: its cubic stiffness is not softening; the "
                              "Melnikov criterion needs the saddles of a softening cubic")
    return preset


def write_order_table(rows: tuple[ChaosThreshold, ...], directory: Path, preset: Preset) -> list[Path]:
    """The q-table as CSV (one row per q) and JSON (preset, units and the rows)."""
    import csv

    directory.mkdir(parents=True, exist_ok=True)
    records = [opt.json_ready(row.as_dict()) for row in rows]
    keys = list(records[0])
    csv_path = directory / TABLE_CSV
    with replacing(csv_path, "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=keys)
        writer.writeheader()
        writer.writerows(records)
    json_path = directory / TABLE_JSON
    write_text(json_path, json.dumps({"preset": preset.name, "units": units(preset), "rows": records},
                                    indent=1, allow_nan=False))
    return [csv_path, json_path]


def units(preset: Preset) -> dict:
    if preset.physical:
        return {"threshold_Fc": "m/s^2", "threshold_F1": "N", "threshold_F0": "N", "omega": "rad/s",
                "frequency": "Hz", "natural_frequency": "rad/s", "gamma": "1/(m^2 s^2)", "mu": "1/s",
                "beta": "s^(q-2)", "modal_mass": "kg", "damping_term": "m^2/s",
                "fractional_term": "m^2/s", "forcing_gain": "s", "I3": "s^(3-q)"}
    return {"all": "per unit mass, the study's dimensionless units"}


def run_threshold(args: argparse.Namespace) -> int:
    preset = melnikov_preset(args)
    omega = opt.omega_from_args(preset, args)
    if args.q_table is not None:
        opt.output_dir(args.q_table, "--q-table", writes=("*.csv", "*.json"))
    if args.plot is not None:
        opt.output_file(args.plot, "--plot", suffixes=(".png",))
    from .melnikov import order_table, preset_threshold

    force = "N" if preset.physical else "(per unit mass)"
    wunit = "rad/s" if preset.physical else "(dimensionless)"
    if args.q_table is not None:
        rows = order_table(preset, TABLE_ORDERS, omega)
        paths = write_order_table(rows, args.q_table, preset)
        if args.json:
            print(json.dumps(opt.json_ready({"preset": preset.name, "omega": omega,
                                             "files": [str(p) for p in paths],
                                             "rows": [r.as_dict() for r in rows]})))
        else:
            print(f"{preset.name}: Melnikov thresholds at omega = {opt.fmt(omega, wunit)}")
            for row in rows:
                line = f"  q = {row.order:.1f}: F1 = {_threshold(row.modal_force, force)}"
                if row.drive_force is not None:
                    line += f", F0 = {_threshold(row.drive_force, 'N')}"
                print(line)
            for path in paths:
                print(f"wrote {path}")
        return 0
    threshold = preset_threshold(preset, omega)
    report = {"preset": preset.name, **threshold.as_dict()}
    if args.plot is not None:
        from .figures.melnikov_figures import plot_phase_portrait  # matplotlib only when drawing

        report["plot"] = str(plot_phase_portrait(preset, args.plot))
    if args.json:
        print(json.dumps(opt.json_ready(report)))
        return 0
    if preset.physical:
        drive = f"omega = {opt.fmt(omega, 'rad/s')} (f = {opt.fmt(threshold.frequency, 'Hz')})"
        natural = opt.fmt(threshold.natural_frequency, "rad/s")
    else:
        drive = f"omega = {opt.fmt(omega)} (dimensionless)"
        natural = opt.fmt(threshold.natural_frequency)
    print(f"{preset.name}: q = {opt.fmt(threshold.order)}, {drive}, omega_0 = {natural}")
    print(f"  M(tau) = G F sin(omega tau) + D_mu + D_beta with G = {opt.fmt(report['forcing_gain'])}, "
          f"D_mu = {opt.fmt(report['damping_term'])}, D_beta = {opt.fmt(report['fractional_term'])} "
          f"(I3 = {opt.fmt(report['I3'])})" + ("" if preset.physical else " (per unit mass)"))
    per_mass = "m/s^2" if preset.physical else "(per unit mass)"
    print(f"  threshold Fc = {_threshold(threshold.force_per_unit_mass, per_mass)}, "
          f"F1 = {_threshold(threshold.modal_force, force)}")
    if threshold.drive_force is not None:
        print(f"  threshold F0 = {_threshold(threshold.drive_force, 'N')} at the drive point "
              f"(drive factor {opt.fmt(threshold.drive_factor)})")
    if "plot" in report:
        print(f"wrote {report['plot']}")
    return 0


def _threshold(value: float, unit: str) -> str:
    return opt.fmt(value, unit) if math.isfinite(value) else "none (no finite threshold at this drive)"


# ----------------------------------------------------------------------------- melnikov-map


def parameter_header(plane: MapPlane) -> str:
    return plane.symbol if plane.unit == "1" else f"{plane.symbol} ({plane.unit})"


def write_map_csv(result: ThresholdMap, path: Path) -> Path:
    """Long table: one row per (parameter, frequency) with F0 and F1 (N)."""
    import csv

    with replacing(path, "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow([parameter_header(result.plane), "frequency (Hz)", "threshold_F0 (N)",
                         "threshold_F1 (N)", "natural_frequency (rad/s)"])
        for i, value in enumerate(result.parameter_values):
            for j, f in enumerate(result.frequencies):
                writer.writerow([repr(float(value)), repr(float(f)), repr(float(result.drive_force[i, j])),
                                 repr(float(result.modal_force[i, j])), repr(float(result.natural_frequency[i]))])
    return path


def run_map(args: argparse.Namespace) -> int:
    preset = opt.preset_from_args(args)
    f_min = opt.check_range("--f-min", args.f_min, 0.0, MAX_MAP_FREQUENCY, low_open=True, unit="Hz")
    f_max = opt.check_range("--f-max", args.f_max, 0.0, MAX_MAP_FREQUENCY, low_open=True, unit="Hz")
    if not f_max > f_min:
        raise ParameterError("--f-max", f_max, f"> --f-min = {f_min:g} Hz")
    for name, count in (("--nf", args.nf), ("--n", args.n)):
        opt.check_count(name, count, 2, MAX_AXIS)
    if preset.oscillator.gamma <= 0.0:
        raise opt.OptionError("--preset", f"{preset.name}: not softening (k_N >= 0)")
    out = opt.output_dir(args.out, "--out", writes=("*.csv", "*.json", "*.png"))

    import numpy as np

    from .figures.melnikov_figures import plot_threshold_map, plot_threshold_maps
    from .melnikov import MapPlane, preset_maps

    planes = list(MapPlane) if args.plane == "all" else [MapPlane(args.plane)]
    frequencies = np.linspace(f_min, f_max, args.nf)
    written, results = [], []
    for plane, result in zip(planes, preset_maps(preset, planes, frequencies, args.n)):
        stem = f"melnikov_map_{plane.value}"
        title = f"{preset.name}: Melnikov threshold over {plane.symbol}-f"
        written.append(str(write_map_csv(result, out / f"{stem}.csv")))
        written.append(str(plot_threshold_map(result, out / f"{stem}.png", title)))
        results.append(result)
    if len(results) == len(MapPlane):
        written.append(str(plot_threshold_maps(results, out / "melnikov_maps.png",
                                               f"{preset.name}: Melnikov threshold F0 over four planes "
                                               f"(q = {preset.oscillator.order:g})")))
    if args.json:
        print(json.dumps({"preset": preset.name, "files": written}))
    else:
        for path in written:
            print(f"wrote {path}")
    return 0
