"""``granbeam simulate``: one run of a preset from rest, with the speed-accuracy options."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from .errors import ParameterError
from .memory import MemoryMethod
from .parameters import HarmonicDrive, check_order
from .presets import PRESETS, Preset, get_preset
from .solver import Solver, SolverOptions, Trajectory

PROGRESS_MIN_STEPS = 100_000  # shorter runs finish before a bar is worth drawing


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "simulate",
        help="integrate a preset from rest",
        description="Integrate a preset from rest and report the response "
        "(units of the preset: per unit mass for 'validation', SI for 'experiment-h45').",
    )
    parser.add_argument("--preset", choices=sorted(PRESETS), default="validation")
    parser.add_argument("--q", type=float, help="order of the Caputo derivative, 1 < q < 2")
    amplitude = parser.add_mutually_exclusive_group()
    amplitude.add_argument("--F1", type=float, help="modal force amplitude (N, or per unit mass)")
    amplitude.add_argument("--F0", type=float, help="point force amplitude at the drive (N; physical presets)")
    frequency = parser.add_mutually_exclusive_group()
    frequency.add_argument("--omega", type=float, help="drive angular frequency (rad/s)")
    frequency.add_argument("--frequency", type=float, help="drive frequency (Hz)")
    parser.add_argument("--t-final", type=float, help="end time (s, or the preset's time unit)")
    parser.add_argument("--step", type=float, help="time step (s, or the preset's time unit)")
    parser.add_argument("--memory", choices=[m.value for m in MemoryMethod], default="fast")
    parser.add_argument("--tolerance", type=float, default=1e-10,
                        help="relative error of the fast memory kernel (1e-15 .. 1e-2)")
    parser.add_argument("--out", type=Path, help="write t, u, v to this .npz file")
    parser.add_argument("--plot", type=Path, help="write a time history and phase portrait PNG")
    parser.add_argument("--json", action="store_true", help="print a JSON summary only")
    parser.set_defaults(handler=run)


def preset_from_args(args: argparse.Namespace) -> Preset:
    """The named preset with --q applied, checked as --q where it enters."""
    order = None if args.q is None else check_order("--q", args.q)
    return get_preset(args.preset, order)


def drive_from_args(preset: Preset, args: argparse.Namespace) -> HarmonicDrive:
    """The preset's drive with the amplitude and frequency given on the command line."""
    drive = preset.drive
    if (args.F0 is not None or args.frequency is not None) and not preset.physical:
        name = "--F0" if args.F0 is not None else "--frequency"
        raise ParameterError(name, args.F0 if args.F0 is not None else args.frequency,
                             "only with a physical preset (experiment-h45); use --F1/--omega")
    omega = drive.angular_frequency
    if args.omega is not None:
        omega = args.omega
    elif args.frequency is not None:
        omega = 2.0 * np.pi * args.frequency
    amplitude = drive.amplitude
    if args.F1 is not None:
        amplitude = args.F1
    elif args.F0 is not None:
        amplitude = args.F0 * preset.beam_system.drive_factor
    try:
        return HarmonicDrive(amplitude=amplitude, angular_frequency=omega)
    except ParameterError as error:
        flag = {"amplitude": "--F1/--F0", "angular_frequency": "--omega/--frequency"}[error.name]
        raise ParameterError(flag, error.value, error.allowed) from None


def summary(trajectory: Trajectory, wall: float, solver: Solver) -> dict:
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


def run(args: argparse.Namespace) -> int:
    preset = preset_from_args(args)
    drive = drive_from_args(preset, args)
    t_final = preset.t_final if args.t_final is None else args.t_final
    try:
        options = SolverOptions(step=preset.step if args.step is None else args.step,
                                memory=MemoryMethod(args.memory), tolerance=args.tolerance)
    except ParameterError as error:
        raise ParameterError(f"--{error.name}", error.value, error.allowed) from None
    if not t_final > 0:
        raise ParameterError("--t-final", t_final, "> 0")
    solver = Solver(preset.oscillator, options)
    steps = round(t_final / options.step)
    bar = None
    if not args.json and steps >= PROGRESS_MIN_STEPS:
        from tqdm import tqdm

        bar = tqdm(total=steps, unit="step", unit_scale=True, desc="simulate", leave=False)
    start = time.perf_counter()
    trajectory = solver.run(solver.initial_state(), t_final, drive,
                            progress=bar.update if bar else None)
    wall = time.perf_counter() - start
    if bar is not None:
        bar.close()
    report = summary(trajectory, wall, solver)
    report.update(preset=preset.name, q=preset.oscillator.order, F1=drive.amplitude,
                  omega=drive.angular_frequency, step=options.step, t_final=t_final)
    if args.out is not None:
        np.savez(args.out, t=trajectory.time, u=trajectory.displacement, v=trajectory.velocity)
        report["out"] = str(args.out)
    if args.plot is not None:
        from analysis.figures.response import plot_response

        plot_response(trajectory, preset, drive, args.plot)
        report["plot"] = str(args.plot)
    if args.json:
        print(json.dumps(report))
    else:
        print(f"{preset.name}: q = {preset.oscillator.order}, F1 = {drive.amplitude:.6g}, "
              f"omega = {drive.angular_frequency:.6g} rad/s, {report['steps']} steps "
              f"({options.memory.value} memory, {solver.memory_terms or 'all'} terms) "
              f"in {wall:.3f} s")
        print(f"status: {report['status']}" + (f" ({report['message']})" if report["message"] else ""))
        if trajectory.escaped:
            print(f"escaped over the saddle at t = {trajectory.t_escape:.6g}")
        print(f"max |u| = {report['u_max']:.6g}, u(t_final) = {report['u_final']:.6g}, "
              f"v(t_final) = {report['v_final']:.6g}")
        for key in ("out", "plot"):
            if key in report:
                print(f"{key}: {report[key]}")
    return 0 if trajectory.status.value != "step too large" else 3
