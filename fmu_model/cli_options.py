"""Command-line options shared by every granbeam subcommand, checked where they enter.

One home for the model options (``--preset``, ``--q``, ``--F1``/``--F0``,
``--omega``/``--frequency``, ``--step``), the number and path checks, the
renaming of a library ``ParameterError`` into the option the user typed, and the
parser class whose errors are one line. Every CLI module of every package imports
this one (it sits in the bottom package, so no import goes upward), and it imports
only the standard library and the light parts of fmu_model: building the parser
costs no numpy, numba or scipy.

Wording of errors: a value that is not what the option takes (``'abc'``, ``nan``)
is "expected ..."; a number outside its range is a ``ParameterError`` ("is out
of range: allowed ..."); a path is "``--out PATH``: what is wrong with it"; a
run too long to start is "... steps is more than the limit ...".
"""

from __future__ import annotations

import argparse
import contextlib
import fnmatch
import math
import os
import stat
import sys
from collections.abc import Iterator, Sequence
from pathlib import Path

from .errors import GranbeamError, ParameterError

# The simulate step budget: every step is recorded (t, u, v: 24 bytes), 2e7 steps
# are about 0.5 GB and half a minute; longer runs need a coarser --step.
MAX_SIMULATE_STEPS = 20_000_000
# Integration steps of one sweep, ramp included (bifurcation, threshold, lyapunov), counted
# for its worst case (a threshold search that finds no chaos sweeps every level): a sweep runs
# 8.6-12.5 M steps/s, 1.5-2.2x slower with the exponent (benchmarks/RESULTS.md, route to chaos),
# so 2e9 steps are 3-8 minutes; the figure-6 table's worst case is 1.9e9 (it takes 82 s).
MAX_SWEEP_STEPS = 2_000_000_000
MAX_PERIODS = 1_000_000  # forcing periods of a level, a ramp step or a measurement
MAX_SAMPLES_PER_PERIOD = 4096
MEMORY_METHODS = ("fast", "full")  # granbeam.fmu_model.memory.MemoryMethod values (numpy-free here)
PRESET_NAMES = ("experiment-h45", "validation")  # granbeam.fmu_model.presets.PRESETS (a test holds them equal)
PHYSICAL_PRESETS = ("experiment-h45",)  # presets in SI units with a beam (Preset.physical)


class OptionError(GranbeamError, ValueError):
    """A command-line value that cannot be used; the message names the option and the fix."""

    def __init__(self, option: str, message: str) -> None:
        self.option = option
        super().__init__(f"{option} {message}" if not message.startswith(":") else option + message)


# ----------------------------------------------------------------------------- parser


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Help that shows every default (except None and flags) and keeps the examples' layout."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        default = action.default
        if ("%(default)" in text or "default" in text or default is None or default is argparse.SUPPRESS
                or action.nargs == 0 or not action.option_strings):
            return text
        shown = ",".join(map(str, default)) if isinstance(default, (list, tuple)) else str(default)
        if not shown:
            return text
        return f"{text} (default: {shown.replace('%', '%%')})" if text else f"default: {shown}"


class Parser(argparse.ArgumentParser):
    """argparse with one-line errors: ``granbeam CMD: error: ... (see 'granbeam CMD --help')``."""

    def __init__(self, *args, **kwargs) -> None:
        kwargs.setdefault("formatter_class", HelpFormatter)
        super().__init__(*args, **kwargs)

    def error(self, message: str):
        self.exit(2, one_line(f"{self.prog}: error: {message} (see '{self.prog} --help')") + "\n")


MAX_ERROR_CHARACTERS = 600  # of one error line: an error never echoes a whole input back


def one_line(message: str) -> str:
    """``message`` on one line (whitespace runs collapsed), cut to ``MAX_ERROR_CHARACTERS``."""
    text = " ".join(message.split())
    if len(text) > MAX_ERROR_CHARACTERS:
        text = text[:MAX_ERROR_CHARACTERS - 25] + f" ... ({len(text)} characters)"
    return text


def add_command(subparsers, name: str, *, help: str, description: str, examples: Sequence[str],
                handler: str) -> Parser:
    """A subcommand parser with an examples section; ``handler`` is 'module:function',
    imported only when the subcommand runs (so ``--help`` loads no numerics)."""
    epilog = "examples:\n" + "\n".join(f"  {line}" for line in examples)
    parser = subparsers.add_parser(name, help=help, description=description, epilog=epilog)
    parser.set_defaults(handler=handler, prog=parser.prog)
    return parser


# ----------------------------------------------------------------------------- numbers


def number(text: str) -> float:
    """argparse type: a finite real number."""
    try:
        value = float(text)
    except (TypeError, ValueError):
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return value


def count(text: str) -> int:
    """argparse type: a whole number (``200``; ``2e3`` is accepted when it is whole)."""
    try:
        return int(text)
    except (TypeError, ValueError):
        pass
    try:
        value = float(text)
    except (TypeError, ValueError):
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if not math.isfinite(value) or value != math.floor(value):
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}")
    return int(value)


def check_range(option: str, value: float, low: float | None = None, high: float | None = None, *,
                low_open: bool = False, high_open: bool = False, unit: str = "") -> float:
    """``value`` within [low, high] (open ends on request), else a ParameterError naming ``option``."""
    below = low is not None and (value <= low if low_open else value < low)
    above = high is not None and (value >= high if high_open else value > high)
    if below or above:
        unit_text = f" {unit}" if unit else ""
        parts = []
        if low is not None:
            parts.append(f"{'>' if low_open else '>='} {low:g}{unit_text}")
        if high is not None:
            parts.append(f"{'<' if high_open else '<='} {high:g}{unit_text}")
        raise ParameterError(option, value, " and ".join(parts))
    return value


def check_count(option: str, value: int, low: int, high: int) -> int:
    if not low <= value <= high:
        raise ParameterError(option, value, f"an integer {low} .. {high}")
    return value


def check_steps(steps: float, limit: int, options: str, fix: str) -> int:
    """Refuse a run of more than ``limit`` steps before it starts, saying what it would cost."""
    if not steps <= limit:
        raise OptionError(options, f": {steps:.3g} steps is more than the limit of {limit:.3g}; {fix}")
    return int(steps)


# ----------------------------------------------------------------------------- renaming

# library field -> command-line option; one table for every subcommand
OPTION_OF = {
    "order": "--q", "q": "--q", "preset": "--preset",
    "amplitude": "--F1", "F1": "--F1", "values": "--F1",
    "angular_frequency": "--omega", "omega": "--omega",
    "step": "--step", "tolerance": "--tolerance", "memory": "--memory",
    "hold_periods": "--hold", "analysis_periods": "--window", "samples_per_period": "--samples",
    "ramp_levels": "--ramp-levels", "ramp_periods": "--ramp-periods",
    "start": "--start", "stop": "--stop", "coarse_step": "--coarse-step", "fine_step": "--fine-step",
    "workers": "--workers", "count": "--count", "duration": "--periods", "renorm_every": "--renorm",
    "n_modes": "--modes", "settle_fraction": "--settle",
}


def as_option(error: ParameterError, **names: str) -> ParameterError:
    """The same error named by its command-line option (``names`` override the table)."""
    name = names.get(error.name) or OPTION_OF.get(error.name)
    if name is None or name == error.name:
        return error
    renamed = ParameterError(name, error.value, error.allowed)
    renamed.args = (str(error).replace(f"{error.name} = ", f"{name} = ", 1),)
    return renamed


@contextlib.contextmanager
def named(**names: str) -> Iterator[None]:
    """Re-raise a ParameterError from the block under its option's name."""
    try:
        yield
    except ParameterError as error:
        renamed = as_option(error, **names)
        if renamed is error:
            raise
        raise renamed from None


# ----------------------------------------------------------------------------- model options


def add_preset(parser: argparse.ArgumentParser, presets: Sequence[str] | None = None,
               default: str = "validation") -> None:
    choices = sorted(presets if presets is not None else PRESET_NAMES)
    parser.add_argument("--preset", choices=choices, default=default,
                        help="parameter set: 'validation' is the study's per-unit-mass model (time and "
                        "omega dimensionless), 'experiment-h45' the rig's beam in SI units")


def add_parameters(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--parameters", metavar="PARAMS.toml",
                        help="bead load and damping in SI (file: [load] linear_stiffness, cubic_stiffness, order, "
                        "viscous_coefficient; [damping] modal), e.g. from 'granbeam identify'; physical presets "
                        "only; --q overrides its order (default: the preset's load and damping)")


def add_order(parser: argparse.ArgumentParser, group=None) -> None:
    (group or parser).add_argument("--q", type=number,
                                   help="order of the Caputo derivative, 1 < q < 2 (default: the preset's)")


def add_drive(parser: argparse.ArgumentParser, *, point_force: bool = True) -> None:
    """``--F1 | --F0`` and ``--omega | --frequency``."""
    amplitude = parser.add_mutually_exclusive_group()
    amplitude.add_argument("--F1", type=number,
                           help="modal force amplitude (N; per unit mass for 'validation'; default: the preset's)")
    if point_force:
        amplitude.add_argument("--F0", type=number,
                               help="point force amplitude at the drive (N; 'experiment-h45' only; default: --F1)")
    add_frequency(parser)


def add_frequency(parser: argparse.ArgumentParser, *, ranges: bool = False) -> None:
    """``--omega | --frequency``; with ``ranges`` each takes one value or START:STOP:STEP (a
    sweep's levels, read by ``omega_levels_from_args``)."""
    frequency = parser.add_mutually_exclusive_group()
    if ranges:
        frequency.add_argument("--omega", metavar="OMEGA|START:STOP:STEP",
                               help="drive angular frequency (rad/s; dimensionless for 'validation'), or a "
                               "range to sweep (default: the preset's)")
        frequency.add_argument("--frequency", metavar="HZ|START:STOP:STEP",
                               help="drive frequency (Hz; physical presets only), or a range to sweep "
                               "(default: --omega)")
        return
    frequency.add_argument("--omega", type=number,
                           help="drive angular frequency (rad/s; dimensionless for 'validation'; "
                           "default: the preset's)")
    frequency.add_argument("--frequency", type=number, help="drive frequency (Hz; 'experiment-h45' only; default: --omega)")


def add_step(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--step", type=number,
                        help="time step (s; dimensionless for 'validation'; default: the preset's)")


def add_json(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="print a JSON summary only")


def read_parameters_file(path):
    """``--parameters PARAMS.toml`` read and checked as that option (a readable regular file, its
    keys and values in range)."""
    from .parameter_file import load_parameters

    path = input_file(path, "--parameters", "parameters file")
    try:
        return load_parameters(path)
    except ParameterError as error:
        raise OptionError("--parameters", str(error).removeprefix("--parameters = ")) from None


def load_from_args(args: argparse.Namespace):
    """The ``LoadParameters`` of ``--parameters PARAMS.toml`` (None without it), checked as that
    option: the file reads, its values are in range, and the preset is a physical one."""
    from .presets import get_preset

    parameters = getattr(args, "parameters", None)
    if parameters is None:
        return None
    with named():
        preset = get_preset(args.preset)
    if not preset.physical:
        raise OptionError("--parameters", f"needs a physical preset ({', '.join(PHYSICAL_PRESETS)}); "
                          f"'{preset.name}' is per unit mass")
    load = read_parameters_file(parameters)
    try:
        preset.with_load(load)
    except ParameterError as error:
        raise OptionError("--parameters", str(error)) from None
    return load


def preset_from_args(args: argparse.Namespace):
    """The named preset with ``--parameters`` and then ``--q`` applied (checked as those options)."""
    from .parameters import check_order
    from .presets import get_preset

    order = getattr(args, "q", None)
    load = load_from_args(args)
    with named():
        preset = get_preset(args.preset)
    if load is not None:
        preset = preset.with_load(load)
    with named():
        return preset if order is None else preset.with_order(check_order("--q", order))


def _only_physical(preset, option: str, value: float, instead: str) -> None:
    if not preset.physical:
        raise OptionError(option, f"= {value:g} needs a physical preset ({', '.join(PHYSICAL_PRESETS)}); "
                          f"'{preset.name}' is per unit mass: use {instead}")


def omega_from_args(preset, args: argparse.Namespace) -> float:
    """The drive angular frequency: ``--omega``, ``--frequency`` (Hz, physical presets) or the preset's."""
    frequency = getattr(args, "frequency", None)
    if frequency is not None:
        _only_physical(preset, "--frequency", frequency, "--omega")
        return 2.0 * math.pi * check_range("--frequency", frequency, 0.0, low_open=True, unit="Hz")
    if getattr(args, "omega", None) is not None:
        return check_range("--omega", args.omega, 0.0, low_open=True)
    return preset.drive.angular_frequency


def omega_levels_from_args(preset, args: argparse.Namespace, parse) -> tuple[str, tuple[float, ...] | None]:
    """(the option given, its levels in rad/s) of ``add_frequency(ranges=True)``; ``parse(text,
    option)`` reads 'X' or 'START:STOP:STEP'. ``--frequency`` (Hz) needs a physical preset.
    Without either option: ('--omega', None), the preset's frequency."""
    frequency = getattr(args, "frequency", None)
    if frequency is not None:
        hertz = parse(frequency, "--frequency")
        _only_physical(preset, "--frequency", hertz[0], "--omega")
        return "--frequency", tuple(2.0 * math.pi * check_range("--frequency", f, 0.0, low_open=True, unit="Hz")
                                    for f in hertz)
    if getattr(args, "omega", None) is None:
        return "--omega", None
    return "--omega", tuple(check_range("--omega", w, 0.0, low_open=True) for w in parse(args.omega, "--omega"))


def amplitude_from_args(preset, args: argparse.Namespace) -> float:
    """The modal force F1: ``--F1``, ``--F0`` times the drive factor (physical presets) or the preset's."""
    point = getattr(args, "F0", None)
    if point is not None:
        _only_physical(preset, "--F0", point, "--F1")
        return check_range("--F0", point, 0.0, unit="N") * preset.beam_system.drive_factor
    if getattr(args, "F1", None) is not None:
        return check_range("--F1", args.F1, 0.0)
    return preset.drive.amplitude


def drive_from_args(preset, args: argparse.Namespace):
    """The preset's drive with the amplitude and frequency given on the command line."""
    from .parameters import HarmonicDrive

    with named():
        return HarmonicDrive(amplitude=amplitude_from_args(preset, args),
                             angular_frequency=omega_from_args(preset, args))


def units(preset) -> tuple[str, str, str]:
    """(force, time, angular frequency) units of a preset for console lines."""
    if preset.physical:
        return "N", "s", "rad/s"
    return "(per unit mass)", "(dimensionless)", "(dimensionless)"


# ----------------------------------------------------------------------------- paths

# Every file this process took as an input (``input_file``) and every output it checked
# (``output_file``, ``output_dir``): each pair is compared, in whichever order the command
# checks them, so that no output is written over an input, whatever links the paths hold.
_INPUTS: list[tuple[int, int, Path]] = []  # (st_dev, st_ino, resolved path)
_OUTPUTS: list[tuple[Path, str, tuple[str, ...] | None]] = []  # (given path, option, folder patterns or None)


def _check_clashes() -> None:
    """Refuse the first output that is an input (same device and inode, or the same resolved
    path), or a folder output holding an input under a name the command writes there."""
    for path, option, writes in _OUTPUTS:
        try:
            info = os.stat(path)
        except OSError:
            info = None
        resolved = path.resolve()
        for device, inode, source in _INPUTS:
            if (info is not None and (info.st_dev, info.st_ino) == (device, inode)) or resolved == source:
                raise OptionError(option, f"{path}: is the input {source} (the same file); "
                                  "a command never writes over its input: choose another name")
            if writes is not None and source.parent == resolved and any(
                    fnmatch.fnmatch(source.name, pattern) for pattern in writes):
                raise OptionError(option, f"{path}: holds the input {source.name}, which the command "
                                  "would write over; choose another folder")


@contextlib.contextmanager
def command_paths() -> Iterator[None]:
    """The inputs and outputs of one command: forgotten when it ends (the next command,
    in the same process, may well read what this one wrote)."""
    _INPUTS.clear()
    _OUTPUTS.clear()
    try:
        yield
    finally:
        _INPUTS.clear()
        _OUTPUTS.clear()


_KIND = {stat.S_IFIFO: "a FIFO (named pipe)", stat.S_IFCHR: "a character device", stat.S_IFBLK: "a block device",
         stat.S_IFSOCK: "a socket", stat.S_IFDIR: "a folder"}


def _kind(mode: int) -> str:
    return _KIND.get(stat.S_IFMT(mode), "not a regular file")


def _probe_write(path: Path, option: str) -> None:
    """Learn now whether the run could write into ``path``'s folder: create and remove a
    sibling (the path itself is neither opened nor created before the command writes it)."""
    probe = path.parent / f".{path.name}.granbeam-probe-{os.getpid()}"
    try:
        os.close(os.open(probe, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0), 0o600))
    except OSError as error:
        raise OptionError(option, f"{path}: cannot write here ({error.strerror or error})") from None
    with contextlib.suppress(OSError):
        probe.unlink()


def output_file(path: Path | str, option: str, *, suffixes: Sequence[str] | None = None,
                force: bool | None = None) -> Path:
    """A file the command will write, checked before the work starts.

    ``suffixes``: the accepted endings (the format follows the suffix); ``force``:
    None where overwriting is normal, else whether an existing file may be replaced.
    The file is never one of the inputs, and it is written through ``output_files``
    (a temporary and a rename), so a link at the path is replaced, not followed.
    """
    path = Path(path)
    if not str(path):
        raise OptionError(option, ": expected a file name, got ''")
    if suffixes is not None and path.suffix.lower() not in suffixes:
        raise OptionError(option, f"{path}: the file name must end in {' or '.join(suffixes)} "
                          f"(the suffix names the format)")
    if path.is_dir():
        raise OptionError(option, f"{path}: is a folder; give a file name")
    parent = path.parent
    if not parent.exists():
        raise OptionError(option, f"{path}: folder {parent} does not exist")
    if not parent.is_dir():
        raise OptionError(option, f"{path}: {parent} is not a folder")
    _OUTPUTS.append((path, option, None))
    _check_clashes()
    exists = path.is_symlink() or path.exists()
    if exists and force is False:
        raise OptionError(option, f"{path}: exists; pass --force to replace it, or choose another name")
    if path.exists() and not stat.S_ISREG(os.stat(path).st_mode):
        raise OptionError(option, f"{path}: is {_kind(os.stat(path).st_mode)}; give a regular file's name")
    _probe_write(path, option)
    return path


def output_dir(path: Path | str, option: str, writes: Sequence[str] = ("*",)) -> Path:
    """A folder the command writes into: created now (with its parents), checked writable.

    ``writes``: glob patterns of the names the command writes there; an input in the
    folder with such a name is refused (it would be replaced). A folder given as a
    symbolic link is refused: the report would land wherever the link points.
    """
    path = Path(path)
    if not str(path):
        raise OptionError(option, ": expected a folder name, got ''")
    if path.is_symlink():
        raise OptionError(option, f"{path}: is a symbolic link (to {os.path.realpath(path)}); "
                          "give the folder itself")
    if path.exists() and not path.is_dir():
        raise OptionError(option, f"{path}: is a file, not a folder")
    _OUTPUTS.append((path, option, tuple(writes)))
    _check_clashes()
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise OptionError(option, f"{path}: cannot create the folder ({error.strerror or error})") from None
    _probe_write(path / "granbeam-write-test", option)
    return path


def input_file(path: Path | str, option: str, what: str = "file") -> Path:
    """A file the command reads: it exists, is a regular file (a FIFO, device or socket
    would block the command or feed it without end: refused before any open) and can be
    opened. It is remembered, so that no output of the command is written over it."""
    path = Path(path)
    if not str(path):
        raise OptionError(option, f": expected a {what} name, got ''")
    try:
        info = os.stat(path)
    except FileNotFoundError:
        raise OptionError(option, f"{path}: no such {what}") from None
    except OSError as error:
        raise OptionError(option, f"{path}: cannot read it ({error.strerror or error})") from None
    if stat.S_ISDIR(info.st_mode):
        raise OptionError(option, f"{path}: is a folder, not a {what}")
    if not stat.S_ISREG(info.st_mode):
        raise OptionError(option, f"{path}: is {_kind(info.st_mode)}, not a regular file; give a {what}")
    try:  # O_NONBLOCK: a FIFO swapped in since the stat does not block the open
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except OSError as error:
        raise OptionError(option, f"{path}: cannot read it ({error.strerror or error})") from None
    try:
        info = os.fstat(fd)
    finally:
        os.close(fd)
    if not stat.S_ISREG(info.st_mode):
        raise OptionError(option, f"{path}: is {_kind(info.st_mode)}, not a regular file; give a {what}")
    _INPUTS.append((info.st_dev, info.st_ino, path.resolve()))
    _check_clashes()
    return path


# ----------------------------------------------------------------------------- console


def progress_enabled(args: argparse.Namespace) -> bool:
    """Progress bars only for a person watching a terminal (not with --json or a redirected stderr)."""
    return not getattr(args, "json", False) and sys.stderr.isatty()


def fmt(value: float | None, unit: str = "", digits: int = 6, none: str = "none") -> str:
    """A number for the console: ``digits`` significant digits and its unit; ``none`` for None."""
    if value is None:
        return none
    text = f"{value:.{digits}g}"
    return f"{text} {unit}" if unit else text


def json_ready(value):
    """``value`` with every non-finite float replaced by None, so ``json.dumps`` writes JSON
    (``Infinity`` and ``NaN`` are not JSON): a threshold that does not exist is ``null``."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {key: json_ready(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_ready(item) for item in value]
    if hasattr(value, "dtype") and hasattr(value, "tolist"):  # numpy scalar or array
        return json_ready(value.tolist())
    return value
