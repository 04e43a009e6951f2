"""``granbeam import``: a CSV recording as a rig log (granbeam.shaker_bridge.recording_import).

The references: a virtual-rig log of the default scene (the in-process runner
``direct_log``, the rig's samples exactly, tests/test_replay.py), written to CSV from
what the real reader gives and imported again, must replay to the same levels and
classes; closed-form sines must read back with their amplitudes, phases, frequencies and
level starts; every bad file exits 2 with one line naming the row and column.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import replace

import numpy as np
import pytest
from scipy.signal import freqz

from granbeam.analysis.cli import main
from granbeam.analysis.signals import fit_sine
from granbeam.shaker_bridge import recording_import
from granbeam.shaker_bridge.chain import Amplifier, bridge_strain, bridge_voltage
from granbeam.shaker_bridge.direct_log import write_direct_log
from granbeam.shaker_bridge.rig_log import read_run
from granbeam.shaker_bridge.scene import default_scene, parse_scene

pytestmark = pytest.mark.integration

FS = 20000.0


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    """(scene, its scene file, a virtual-rig log of it, that log's replay summary)."""
    folder = tmp_path_factory.mktemp("rig")
    scene = default_scene()
    scene_file = folder / "scene.toml"
    scene_file.write_text(scene.source)
    log = write_direct_log(scene, folder / "rig.mcap")
    return scene, scene_file, log, analyze(log)


def analyze(path) -> dict:
    import contextlib
    import io

    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert main(["analyze", str(path), "--json"]) == 0
    return json.loads(out.getvalue())


def write_csv(path, header: list[str], columns: list[np.ndarray], fmt: str = "%.17g", preamble: str = "") -> None:
    with open(path, "w") as stream:
        stream.write(preamble + ", ".join(header) + "\n")
        np.savetxt(stream, np.column_stack(columns), delimiter=",", fmt=fmt)


def run_import(*args) -> int:
    return main(["import", *map(str, args)])


def test_rig_log_with_generator_imports_to_the_same_replay(rig, tmp_path):
    """Generator, exciter force and gauge volts at full precision: the levels are found where
    the generator changed (to the sample), with its amplitude and frequency to 1e-7 (the
    command is stored at 2**-20 of its peak, docs/logs.md), and the replay gives the same
    classes and forces (F0 to 1e-9: the same samples)."""
    scene, scene_file, log, original = rig
    ch = read_run(log).channels
    n = ch["generator/command"].samples.size
    csv = tmp_path / "lab.csv"
    write_csv(csv, ["time [s]", "generator [V]", "force [N]", "gauge0 [V]", "gauge1 [V]", "gauge2 [V]"],
              [np.arange(n) / FS, ch["generator/command"].samples, ch["exciter/force"].samples,
               *(ch[f"gauge/{i}"].samples for i in range(3))])
    out = tmp_path / "lab.mcap"
    assert run_import(csv, "--scene", scene_file, "--out", out) == 0
    imported = read_run(out)
    assert imported.scene == scene and imported.scene.source == scene.source
    for name in ("gauge/0", "gauge/1", "gauge/2", "exciter/force"):  # ADC counts and fixed point: lossless
        np.testing.assert_array_equal(imported.channels[name].samples, ch[name].samples)
    replay = analyze(out)
    assert len(replay["levels"]) == len(original["levels"]) == 5
    for a, b in zip(replay["levels"], original["levels"]):
        assert a["start_s"] == b["start_s"] and a["label"] == b["label"]
        assert a["amplitude_V"] == pytest.approx(b["amplitude_V"], rel=1e-7)
        assert a["frequency_hz"] == pytest.approx(b["frequency_hz"], rel=1e-9)
        assert a["F0"] == pytest.approx(b["F0"], rel=1e-9)
    assert [lv["label"] for lv in replay["levels"]] == ["P1", "P1", "P2", "P4", "chaos"]
    assert [lv["source"] for lv in imported.levels] == ["import"] * 5


def test_rig_log_with_force_sensor_and_strain_imports_to_the_same_classes(rig, tmp_path):
    """The force sensor's noisy volts (mV) as the only drive, gauges in strain at 10 digits,
    time in ms, comment and blank lines: the generator channel is derived from the force, so
    each level's amplitude is the generator's times the gain at f of the amplifier's discrete
    filter (``chain.Amplifier``: exact for an input linear between samples, 1 - 4.5e-4 at
    260 Hz), to the sensor noise (1e-4 V rms over >= 8000 samples: a standard error of 1e-5
    relative, 4 of them allowed), and so is F0 read by the sensor; a level starts within 10 samples (an eighth of a drive period) of the
    generator's change; the frequency to 1e-7 (the noise's phase over the run); the classes
    are the same."""
    scene, scene_file, log, original = rig
    ch = read_run(log).channels
    n = ch["generator/command"].samples.size
    strain = [bridge_strain(ch[f"gauge/{i}"].samples, 2.0, 2.0) for i in range(3)]
    csv = tmp_path / "lab.csv"
    write_csv(csv, ["time [ms]", "force [mV]", "gauge0 [strain]", "gauge1 [strain]", "gauge2 [strain]"],
              [np.arange(n) / FS * 1e3, ch["force_sensor/voltage"].samples * 1e3, *strain], fmt="%.10g",
              preamble="# lab recording, beam 1\n\n")
    out = tmp_path / "lab.mcap"
    assert run_import(csv, "--scene", scene_file, "--out", out) == 0
    replay = analyze(out)
    amplifier = Amplifier(scene.amplifier, FS)
    gain = abs(freqz(*amplifier.coefficients, worN=[2.0 * math.pi * 260.4 / FS])[1][0])
    assert [lv["label"] for lv in replay["levels"]] == [lv["label"] for lv in original["levels"]]
    for a, b in zip(replay["levels"], original["levels"]):
        assert abs(a["start_s"] - b["start_s"]) * FS <= 10
        assert a["amplitude_V"] == pytest.approx(b["amplitude_V"] * gain, rel=4e-5)
        assert a["frequency_hz"] == pytest.approx(b["frequency_hz"], rel=1e-7)
        # the analysis window follows the command's phase (here the force's, behind by the
        # amplifier's lag): a window a sample apart reads the sensor noise again (1e-5 relative)
        assert a["F0_sensor"] == pytest.approx(b["F0_sensor"], rel=3e-5)
    imported = read_run(out)
    assert "generator/command" in json.loads(imported.metadata["run"]["import_derived"])
    # strain at 10 digits back to volts: within 1e-10 relative of the ADC's values
    np.testing.assert_allclose(imported.channels["gauge/1"].samples, ch["gauge/1"].samples, rtol=1e-9, atol=1e-18)


SINE_SCENE = """
[scene]
name = "closed-form"
[program]
frequency = 300.0
amplitudes = [0.5]
holds = [1.0]
[daq]
sample_rate = 20000.0
block_size = 500
[gauges]
positions = [0.110]
"""


def stepped_sine(levels: list[tuple[float, float, float]], fs: float) -> tuple[np.ndarray, list[int]]:
    """A phase-continuous generator (as the rig's): (amplitude V, frequency Hz, hold s) in
    turn; the samples and each level's first sample."""
    parts, starts, phase = [], [], 0.0
    for amplitude, f, hold in levels:
        n = int(round(hold * fs))
        starts.append(sum(p.size for p in parts))
        k = np.arange(n)
        parts.append(amplitude * np.sin(phase + 2.0 * math.pi * f * k / fs))
        phase += 2.0 * math.pi * f * n / fs
    return np.concatenate(parts), starts


def test_level_windows_hold_eight_periods_of_the_lowest_frequency():
    """A stepped sine whose levels go below ``program.frequency`` (260.4 Hz): the level-finding
    window holds 8 periods of its lowest level's 150 Hz, in whole log blocks."""
    base = default_scene()
    low = replace(base, program=replace(base.program, frequencies=(300.0, 150.0), amplitudes=(0.5, 0.5),
                                        holds=(0.5, 0.5)))
    window = recording_import.window_samples(low)
    assert window >= 8 * FS / 150.0 and window % low.daq.block_size == 0
    assert recording_import.window_samples(base) >= 8 * FS / base.program.frequency


def test_closed_form_sines_read_back(tmp_path, monkeypatch):
    """A silent start, two amplitude levels and a frequency step, and a gauge strain of
    known amplitude and phase: the level starts to the sample, amplitudes and frequencies to
    1e-9 (double precision, no noise), the silent level at its neighbour's frequency; the
    gauge reads back as the bridge voltage of the strain (1e-12) with the strain's
    amplitude and phase (1e-9). Read again in blocks of 997 rows (BLOCK_ROWS) from chunks of
    20000 bytes (CHUNK_BYTES), so every check crosses block and chunk edges, the log is the
    same."""
    scene_file = tmp_path / "scene.toml"
    scene_file.write_text(SINE_SCENE)
    program = [(0.0, 300.0, 0.1), (0.5, 300.0, 0.25), (0.8, 300.0, 0.3), (0.8, 312.5, 0.35)]
    drive, starts = stepped_sine(program, FS)
    t = 0.5 + np.arange(drive.size) / FS  # the recording's own clock starts at 0.5 s
    strain_amplitude, strain_phase = 2.5e-5, 0.7
    strain = strain_amplitude * np.sin(2.0 * math.pi * 300.0 * t + strain_phase)
    csv = tmp_path / "sine.csv"
    write_csv(csv, ["time [s]", "generator [V]", "gauge0 [ustrain]"], [t, drive, strain * 1e6])
    out = tmp_path / "sine.mcap"
    assert run_import(csv, "--scene", scene_file, "--out", out, "--json") == 0
    run = read_run(out)
    levels = sorted(run.channels["generator/command"].settings, key=lambda s: s["start"])
    unique = list({s["start"]: s for s in levels}.values())
    assert [s["start"] for s in unique] == starts
    for s, (amplitude, f, _) in zip(unique, program):
        assert s["amplitude"] == pytest.approx(amplitude, rel=1e-9, abs=1e-12)
        assert s["frequency"] == pytest.approx(f, rel=1e-9)
    gauge = run.channels["gauge/0"].samples
    np.testing.assert_allclose(gauge, bridge_voltage(strain, 2.0, 2.0), rtol=1e-12, atol=1e-20)
    back = bridge_strain(gauge, 2.0, 2.0)
    amplitude, phase = fit_sine(back, t, 2.0 * math.pi * 300.0)
    assert amplitude == pytest.approx(strain_amplitude, rel=1e-9)
    assert math.remainder(phase - strain_phase, 2.0 * math.pi) == pytest.approx(0.0, abs=1e-9)
    assert json.loads(run.metadata["run"]["import_first_time_s"]) == 0.5
    monkeypatch.setattr(recording_import, "BLOCK_ROWS", 997)
    monkeypatch.setattr(recording_import, "CHUNK_BYTES", 20000)
    small = tmp_path / "small.mcap"
    assert run_import(csv, "--scene", scene_file, "--out", small) == 0
    again = read_run(small)
    assert again.channels["generator/command"].settings == run.channels["generator/command"].settings
    for name, channel in run.channels.items():
        np.testing.assert_array_equal(again.channels[name].samples, channel.samples)


def _good(tmp_path) -> tuple[list[str], object]:
    scene_file = tmp_path / "scene.toml"
    scene_file.write_text(SINE_SCENE)
    drive, _ = stepped_sine([(0.5, 300.0, 0.05)], FS)
    t = np.arange(drive.size) / FS
    lines = ["time [s], generator [V], gauge0 [V]"]
    lines += [f"{a!r}, {b!r}, {c!r}" for a, b, c in zip(t.tolist(), drive.tolist(), (1e-4 * drive).tolist())]
    return lines, scene_file


def _edit(lines, row, column, value):
    """``lines`` with field ``column`` of file row ``row`` (1-based, row 1 the header) set."""
    out = list(lines)
    fields = out[row - 1].split(",")
    fields[column] = value
    out[row - 1] = ",".join(fields)
    return out


BAD = {
    "missing column": (lambda ls: [",".join(x.split(",")[:2]) for x in ls], ["row 1", "gauge0"]),
    "non-monotonic time": (lambda ls: _edit(ls, 40, 0, ls[38].split(",")[0]), ["row 40", "'time [s]'", "increase"]),
    "off the time grid": (lambda ls: _edit(ls, 40, 0, repr(38 / FS + 0.2 / FS)), ["row 40", "'time [s]'"]),
    "other sample rate": (lambda ls: [ls[0]] + [",".join([repr(2 * float(x.split(",")[0]))] + x.split(",")[1:])
                                                for x in ls[1:]], ["row 3", "10000 Hz"]),
    "NaN": (lambda ls: _edit(ls, 50, 2, "nan"), ["row 50", "'gauge0 [V]'", "finite"]),
    "not a number": (lambda ls: _edit(ls, 51, 1, "1.2.3"), ["row 51", "'generator [V]'"]),
    "empty field": (lambda ls: _edit(ls, 52, 2, ""), ["row 52", "'gauge0 [V]'"]),
    "extra field": (lambda ls: ls[:60] + [ls[60] + ",0"] + ls[61:], ["row 61", "4 field"]),
    "unit": (lambda ls: _edit(ls, 1, 2, " gauge0 [ohm]"), ["row 1", "'gauge0 [ohm]'", "unit"]),
    "no unit": (lambda ls: _edit(ls, 1, 1, " generator"), ["row 1", "'generator'"]),
    "unknown column": (lambda ls: _edit(ls, 1, 1, " voltage [V]"), ["row 1", "'voltage [V]'"]),
    "gauge the scene lacks": (lambda ls: _edit(ls, 1, 2, " gauge3 [V]"), ["row 1", "'gauge3 [V]'"]),
    "beyond the ADC": (lambda ls: _edit(ls, 45, 2, "0.5"), ["row 45", "'gauge0 [V]'", "adc_range"]),
    "header only": (lambda ls: ls[:1], ["no data rows"]),
    "empty": (lambda ls: [], ["empty file"]),
}


@pytest.mark.parametrize("chunk", [None, 1500], ids=["one chunk", "1500-byte chunks"])
@pytest.mark.parametrize("case", list(BAD))
def test_bad_file_exits_2_with_one_line(case, chunk, tmp_path, capsys, monkeypatch):
    """Read whole (the header's chunk goes line by line) and in chunks of 1500 bytes (each
    parsed whole by numpy unless it needs the line-by-line path): the same one line."""
    if chunk is not None:
        monkeypatch.setattr(recording_import, "CHUNK_BYTES", chunk)
    lines, scene_file = _good(tmp_path)
    change, expected = BAD[case]
    csv = tmp_path / "bad.csv"
    text = "\n".join(change(lines))
    csv.write_text(text + "\n" if text else "")
    out = tmp_path / "out.mcap"
    with pytest.raises(SystemExit) as exit_info:
        run_import(csv, "--scene", scene_file, "--out", out)
    err = capsys.readouterr().err
    assert exit_info.value.code == 2 and err.count("\n") == 1 and "Traceback" not in err, err
    for word in expected:
        assert word in err, err
    assert not out.exists() and [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


def test_outputs_that_are_inputs_or_exist_are_refused(tmp_path, capsys):
    lines, scene_file = _good(tmp_path)
    csv = tmp_path / "lab.csv"
    csv.write_text("\n".join(lines) + "\n")
    original = csv.read_bytes()
    os.link(csv, tmp_path / "hard.mcap")
    (tmp_path / "sym.mcap").symlink_to(csv)
    fifo = tmp_path / "fifo.csv"
    os.mkfifo(fifo)
    cases = [([csv, "--out", csv, "--force"], "the same file"),
             ([csv, "--out", tmp_path / "hard.mcap", "--force"], "the same file"),
             ([csv, "--out", tmp_path / "sym.mcap", "--force"], "the same file"),
             ([csv, "--out", scene_file, "--force"], "the same file"),
             ([tmp_path, "--out", tmp_path / "x.mcap"], "not a regular file"),
             ([fifo, "--out", tmp_path / "x.mcap"], "not a regular file")]
    cases.append(([csv, "--out", tmp_path / "x.mcap"], "not a regular file"))  # the scene a FIFO, below
    for k, (args, expected) in enumerate(cases):
        with pytest.raises(SystemExit) as exit_info:
            run_import(args[0], "--scene", fifo if k == len(cases) - 1 else scene_file, *args[1:])
        err = capsys.readouterr().err
        assert exit_info.value.code == 2 and err.count("\n") == 1 and expected in err, (args, err)
    assert csv.read_bytes() == original
    out = tmp_path / "lab.mcap"
    assert run_import(csv, "--scene", scene_file, "--out", out) == 0
    first = out.read_bytes()
    with pytest.raises(SystemExit) as exit_info:
        run_import(csv, "--scene", scene_file, "--out", out)
    err = capsys.readouterr().err
    assert exit_info.value.code == 2 and "--force" in err and out.read_bytes() == first
    assert run_import(csv, "--scene", scene_file, "--out", out, "--force") == 0
    assert read_run(out).channels["gauge/0"].samples.size == len(lines) - 1


def test_memory_does_not_grow_with_the_file(tmp_path, monkeypatch):
    """Blocks of 2000 rows from 64 KiB chunks: importing a file 3 times longer takes no more
    memory (peak traced by tracemalloc, numpy's arrays included; measured the same to 0.1 %),
    while holding the longer file's values whole would take 1.4 MB more than the shorter's."""
    import tracemalloc

    monkeypatch.setattr(recording_import, "BLOCK_ROWS", 2000)
    monkeypatch.setattr(recording_import, "CHUNK_BYTES", 1 << 16)
    scene_file = tmp_path / "scene.toml"
    scene_file.write_text(SINE_SCENE)
    scene = parse_scene(SINE_SCENE)
    peaks = {}
    for rows in (2000, 30000, 90000):  # the first only loads what a first import loads
        drive, _ = stepped_sine([(0.5, 300.0, rows / FS / 2), (0.8, 300.0, rows / FS / 2)], FS)
        csv = tmp_path / f"lab{rows}.csv"
        write_csv(csv, ["time [s]", "generator [V]", "gauge0 [V]"], [np.arange(drive.size) / FS, drive, 1e-4 * drive])
        del drive
        tracemalloc.start()
        try:
            result = recording_import.import_recording(csv, scene, tmp_path / f"lab{rows}.mcap")
            peaks[rows] = tracemalloc.get_traced_memory()[1]
        finally:
            tracemalloc.stop()
        assert result.rows == rows and len(result.levels) == 2
    whole = (90000 - 30000) * 3 * 8  # bytes of float64 values the longer file adds
    assert peaks[90000] <= peaks[30000] + 0.1 * whole, peaks


def test_a_file_that_grows_while_imported_is_refused(tmp_path, capsys, monkeypatch):
    """A recording still being written (a row appended after the first pass): exit 2, no log."""
    lines, scene_file = _good(tmp_path)
    csv = tmp_path / "lab.csv"
    csv.write_text("\n".join(lines) + "\n")
    survey = recording_import.survey

    def survey_then_append(*args, **kwargs):
        found = survey(*args, **kwargs)
        with open(csv, "a") as stream:
            stream.write(f"{(len(lines) - 1) / FS!r}, 0.0, 0.0\n")
        return found

    monkeypatch.setattr(recording_import, "survey", survey_then_append)
    out = tmp_path / "lab.mcap"
    with pytest.raises(SystemExit) as exit_info:
        run_import(csv, "--scene", scene_file, "--out", out)
    err = capsys.readouterr().err
    assert exit_info.value.code == 2 and err.count("\n") == 1 and "changed while" in err, err
    assert not out.exists() and [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


def test_the_command_lines_light_constant_is_the_librarys():
    from granbeam.shaker_bridge import import_cli

    assert import_cli.LEVEL_TOLERANCE == recording_import.LEVEL_TOLERANCE
