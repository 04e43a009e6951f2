"""``granbeam simulate``: one run of a preset from rest, with the speed-accuracy cli_options.

Everything the user typed is checked before the solver (and numba) is imported.
The figure of ``--plot`` is drawn by a function the caller passes in (the top
package's plotting home): this module imports nothing above fmu_model.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable
from pathlib import Path

from . import cli_options as opt
from .output_files import replacing

# steps from which a run takes about a second (fast memory ~0.2 us a step, full ~10 us at 1e5
# steps): shorter runs finish before a bar (and the import of tqdm) is worth it
PROGRESS_MIN_STEPS = {"fast": 5_000_000, "full": 100_000}
DATA_SUFFIXES = (".npz", ".csv")
FIGURE_SUFFIXES = (".png", ".pdf", ".svg")


def register(subparsers) -> None:
    parser = opt.add_command(
        subparsers, "simulate", handler="granbeam.fmu_model.simulate_cli:run",
        help="integrate a preset from rest",
        description="Integrate a preset from rest and report the response (units of the preset: "
        "per unit mass and dimensionless time for 'validation', SI for 'experiment-h45').",
        examples=["granbeam simulate                                  # validation preset, 5e5 steps",
                  "granbeam simulate --q 1.3 --F1 0.3 --t-final 200 --out run.csv",
                  "granbeam simulate --preset experiment-h45 --F0 1.5 --frequency 300 --plot run.png",
                  "granbeam simulate --memory full --step 0.01 --json"])
    opt.add_preset(parser)
    opt.add_parameters(parser)
    opt.add_order(parser)
    opt.add_drive(parser)
    parser.add_argument("--t-final", type=opt.number,
                        help="end time (s; dimensionless for 'validation'; default: the preset's)")
    opt.add_step(parser)
    parser.add_argument("--memory", choices=opt.MEMORY_METHODS, default="fast",
                        help="Caputo history: 'fast' (sum of exponentials) or 'full' (every past step)")
    parser.add_argument("--tolerance", type=opt.number, default=1e-10,
                        help="relative error of the fast memory kernel (1e-15 .. 1e-2)")
    parser.add_argument("--out", type=Path, metavar="FILE",
                        help="write t, u, v; the suffix names the format: .npz or .csv (default: not written)")
    parser.add_argument("--plot", type=Path, metavar="FILE",
                        help="write a time history and phase portrait (.png, .pdf or .svg; default: none)")
    opt.add_json(parser)


def run(args: argparse.Namespace, plot: Callable | None = None) -> int:
    """The subcommand; ``plot(trajectory, preset, drive, path)`` draws ``--plot``."""
    preset = opt.preset_from_args(args)
    drive = opt.drive_from_args(preset, args)
    t_final = preset.t_final if args.t_final is None else opt.check_range("--t-final", args.t_final, 0.0,
                                                                          low_open=True)
    step = preset.step if args.step is None else opt.check_range("--step", args.step, 0.0, low_open=True)
    opt.check_range("--tolerance", args.tolerance, 1e-15, 1e-2)
    steps = t_final / step
    if steps < 1.0:
        raise opt.OptionError("--step", f"= {step:g} is longer than --t-final = {t_final:g}")
    opt.check_steps(steps, opt.MAX_SIMULATE_STEPS, "--t-final/--step",
                    "raise --step or shorten --t-final")
    if args.out is not None:
        opt.output_file(args.out, "--out", suffixes=DATA_SUFFIXES)
    if args.plot is not None:
        if plot is None:
            raise opt.OptionError("--plot", "needs granbeam's command line (granbeam.analysis.cli) to draw the figure")
        opt.output_file(args.plot, "--plot", suffixes=FIGURE_SUFFIXES)

    from .lazy import load_numba_target_without_extras

    load_numba_target_without_extras()
    from .memory import MemoryMethod
    from .solver import Solver, SolverOptions

    with opt.named():
        options = SolverOptions(step=step, memory=MemoryMethod(args.memory), tolerance=args.tolerance)
    solver = Solver(preset.oscillator, options)
    bar = None
    if opt.progress_enabled(args) and steps >= PROGRESS_MIN_STEPS[args.memory]:
        from tqdm import tqdm

        bar = tqdm(total=round(steps), unit="step", unit_scale=True, desc="simulate", leave=False)
    start = time.perf_counter()
    try:
        trajectory = solver.run(solver.initial_state(), t_final, drive,
                                progress=bar.update if bar else None)
    finally:
        if bar is not None:
            bar.close()
    wall = time.perf_counter() - start
    report = summary(trajectory, wall, solver)
    report.update(preset=preset.name, q=preset.oscillator.order, F1=drive.amplitude,
                  omega=drive.angular_frequency, step=options.step, t_final=t_final)
    if args.out is not None:
        report["out"] = str(write_data(trajectory, args.out, preset.physical))
    if args.plot is not None:
        report["plot"] = str(plot(trajectory, preset, drive, args.plot))
    if args.json:
        print(json.dumps(opt.json_ready(report)))
    else:
        print_report(report, preset, trajectory)
    if trajectory.status.value == "step too large":  # the data up to the failure are written
        raise opt.OptionError("--step", f"= {options.step:g}: {trajectory.message}")
    return 0


def summary(trajectory, wall: float, solver) -> dict:
    import numpy as np

    u = trajectory.displacement
    return {
        "steps": trajectory.steps,
        "wall_s": wall,
        "status": trajectory.status.value,
        "message": trajectory.message,
        "escaped": trajectory.escaped,
        "t_escape": trajectory.t_escape,
        "u_max": float(np.max(np.abs(u))) if u.size else 0.0,
        "u_final": float(u[-1]) if u.size else 0.0,
        "v_final": float(trajectory.velocity[-1]) if u.size else 0.0,
        "memory": solver.options.memory.value,
        "memory_terms": solver.memory_terms,
    }


def write_data(trajectory, path: Path, physical: bool) -> Path:
    """t, u, v as .npz (arrays t, u, v) or .csv (a header line with units, then one row a sample)."""
    import numpy as np

    path = Path(path)
    if path.suffix.lower() == ".csv":
        header = ("t (s),u (m),v (m/s)" if physical else   # each column its name and unit
                  "t (time unit),u (per unit mass),v (per unit mass per time unit)")
        data = np.column_stack([trajectory.time, trajectory.displacement, trajectory.velocity])
        with replacing(path, "w") as handle:
            np.savetxt(handle, data, delimiter=",", header=header, comments="", fmt="%.17g")
    else:
        with replacing(path, "wb") as handle:  # a file object: numpy adds no second suffix
            np.savez(handle, t=trajectory.time, u=trajectory.displacement, v=trajectory.velocity)
    return path


def print_report(report: dict, preset, trajectory) -> None:
    physical = preset.physical
    force, tunit, wunit = ("N", "s", "rad/s") if physical else ("", "", "")
    u_unit, v_unit = ("m", "m/s") if physical else ("", "")
    units = "" if physical else " (per unit mass, dimensionless time)"
    terms = f"{report['memory_terms']} terms" if report["memory_terms"] else "every past step"
    omega = opt.fmt(report["omega"], wunit)
    if physical:
        omega += f" ({opt.fmt(report['omega'] / 6.283185307179586, 'Hz')})"
    print(f"{preset.name}{units}: q = {opt.fmt(report['q'])}, F1 = {opt.fmt(report['F1'], force)}, "
          f"omega = {omega}, step = {opt.fmt(report['step'], tunit)}, {report['steps']} steps "
          f"({report['memory']} memory, {terms}) in {report['wall_s']:.3f} s")
    print(f"status: {report['status']}" + (f" ({report['message']})" if report["message"] else ""))
    if trajectory.escaped:
        print(f"escaped over the saddle at t = {opt.fmt(report['t_escape'], tunit)}")
    print(f"max |u| = {opt.fmt(report['u_max'], u_unit)}, u(t_final) = {opt.fmt(report['u_final'], u_unit)}, "
          f"v(t_final) = {opt.fmt(report['v_final'], v_unit)}")
    for key in ("out", "plot"):
        if key in report:
            print(f"{key}: {report[key]}")
