"""Offline replay of rig logs (granbeam.analysis.replay): reading, gaps, salvage, classes, thresholds.

The logs are made by the virtual rig itself (``granbeam.shaker_bridge.rig.run_scene``:
nodes over Zenoh on loopback, the recorder writing MCAP into tmp_path) and read
back by the real reader; logs with a gap or a shifted gauge are rewritten from
them with the mcap Writer. The classes are checked against the solver's own
classification of the same levels: ``granbeam.fmu_model.solver.Solver`` under the same
force history, sampled on the drive-period grid and classified by
``granbeam.analysis.classify``. ``test_direct_log_equals_the_rig`` checks that the
in-process writer of the benchmark (``granbeam.shaker_bridge.direct_log``) gives the
rig's samples exactly.
"""

from __future__ import annotations

import json
import math
import warnings
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from granbeam.analysis.classify import classify
from granbeam.analysis.melnikov import chaos_threshold
from granbeam.analysis.replay import LogError, ReplayOptions, analyse_run, read_log
from granbeam.shaker_bridge.direct_log import write_direct_log
from granbeam.analysis.signals import broadband_band, delay_section, fit_sine, noise_density
from granbeam.analysis.spectra import welch_spectrum
from granbeam.fmu_model import HarmonicDrive, Solver, SolverOptions
from granbeam.analysis.cli import main
from granbeam.fmu_model.errors import ParameterError
from granbeam.fmu_model.solver import RunStatus
from granbeam.shaker_bridge.chain import Amplifier, bridge_strain
from granbeam.shaker_bridge.messages import BLOCK_SCHEMA_NAME, Block
from granbeam.shaker_bridge.plant import plant_model
from granbeam.shaker_bridge.rig import RunOptions, run_scene
from granbeam.shaker_bridge.scene import parse_scene

pytestmark = pytest.mark.integration

F = 260.4  # Hz: Omega = 0.8 on the scaled beam of the default scene (docs/model.md section 6)

# ideal chain (no amplifier, no exciter: the command in V is the force in N), quiet gauges:
# the solver sees exactly the force the plant saw, and the period test resolves the splittings
CHAOS_SCENE = f"""
[scene]
name = "replay-chaos"
description = "period-1, broken symmetry, period-2, chaos"
[plant]
order = 1.1
damping_ratio = 0.2
fractional = 0.1
[program]
frequency = {F}
amplitudes = [6.0, 7.3, 7.5, 7.6]
holds = [0.5, 0.8, 0.8, 0.8]
[daq]
sample_rate = 20000.0
[force_sensor]
[gauges]
noise = 2e-9
"""

# the rig's chain (amplifier with its bandwidth, 10 N/V exciter) and the default gauge noise
PERIODIC_SCENE = f"""
[scene]
name = "replay-periodic"
[plant]
order = 1.1
damping_ratio = 0.2
fractional = 0.1
[program]
frequency = {F}
amplitudes = [0.3, 0.5]
holds = [0.6, 0.6]
[amplifier]
[exciter]
[force_sensor]
[gauges]
"""


def rig_log(scene, path):
    """A log recorded by the virtual rig (Zenoh on loopback, fast pacing)."""
    result = run_scene(scene, path, RunOptions(run_timeout=120.0))
    assert result.complete and not result.escaped and result.gaps == 0, result.warnings
    return path


@pytest.fixture(scope="module")
def chaos_log(tmp_path_factory):
    scene = parse_scene(CHAOS_SCENE)
    return scene, rig_log(scene, tmp_path_factory.mktemp("chaos") / "chaos.mcap")


@pytest.fixture(scope="module")
def periodic_log(tmp_path_factory):
    scene = parse_scene(PERIODIC_SCENE)
    return scene, rig_log(scene, tmp_path_factory.mktemp("periodic") / "periodic.mcap")


def test_direct_log_equals_the_rig(periodic_log, tmp_path):
    scene, path = periodic_log
    rig, direct = read_log(path), read_log(write_direct_log(scene, tmp_path / "direct.mcap"))
    assert sorted(rig.channels) == sorted(direct.channels) and rig.settings == direct.settings
    for name, channel in rig.channels.items():  # same models, same seeds: the same numbers
        np.testing.assert_array_equal(channel.samples, direct.channels[name].samples)


def copy_log(source, target, keep=lambda block: True, change=lambda block: block):
    """Rewrite a log with the mcap Writer: blocks for which ``keep`` is False are dropped,
    the others pass through ``change``; metadata, schemas and channels are copied."""
    with open(source, "rb") as stream, open(target, "wb") as out:
        reader = make_reader(stream)
        writer = Writer(out, compression=CompressionType.ZSTD)
        writer.start(profile="granbeam-rig", library="tests/test_replay.py")
        for record in reader.iter_metadata():
            writer.add_metadata(record.name, dict(record.metadata))
        ids, schemas = {}, {}
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            if channel.id not in ids:
                if schema.id not in schemas:
                    schemas[schema.id] = writer.register_schema(schema.name, schema.encoding, schema.data)
                ids[channel.id] = writer.register_channel(channel.topic, channel.message_encoding,
                                                          schemas[schema.id], dict(channel.metadata))
            data = message.data
            if schema.name == BLOCK_SCHEMA_NAME:  # status messages pass unchanged
                block = Block.decode(data)
                if not keep(block):
                    continue
                data = change(block).encode()
            writer.add_message(ids[channel.id], message.log_time, data, message.publish_time,
                               message.sequence)
        writer.finish()
    return target


def solver_labels(scene, levels, options: ReplayOptions):
    """The solver's own classes of the levels of a run: the scene's oscillator under the
    same force history (each level's sine held for its duration, phase continuous, the
    state carried on), classified by granbeam.analysis.classify over the window the replay used."""
    oscillator, system = plant_model(scene.plant, scene.gauges)
    sp = options.samples_per_period
    period = 1.0 / F
    solver = Solver(oscillator, SolverOptions(step=period / (sp * 24)))
    state = solver.initial_state()
    fs = scene.daq.sample_rate
    labels = []
    for item in levels:
        drive = HarmonicDrive(item.level.amplitude * system.drive_factor, 2.0 * math.pi * F)
        start, stop = item.level.start / fs, item.level.stop / fs
        t_window = item.time[0] - period / sp  # the replay's window: phase 0 to phase 0
        pieces = [(t_window - start, None), (item.periods * period, 24), (stop - t_window - item.periods * period, None)]
        for duration, every in pieces:
            traj = solver.run(state, duration, drive=drive, record_every=every or 10**9)
            assert traj.status is RunStatus.COMPLETED
            state = traj.state
            if every:
                x = traj.displacement
        labels.append(classify(delay_section(x, sp)[0], x, sp).label)
    return labels


def test_chaos_run_classes_match_the_solver(chaos_log):
    scene, path = chaos_log
    result = analyse_run(read_log(path))
    labels = [item.label for item in result.levels]
    # the route of docs/model.md section 6: symmetric period 1, broken symmetry, period 2, chaos
    assert labels == ["P1", "P1", "P2", "chaos"]
    assert [item.response.symmetric for item in result.levels[:3]] == [True, False, False]
    assert labels == solver_labels(scene, result.levels, result.options)
    # the plant's own displacement channel (noise free) classifies the same way
    assert [item.plant_response.label for item in result.levels] == labels
    chaotic = result.levels[3]
    assert chaotic.response.zero_one > 0.5
    assert result.observed_threshold_F0 == pytest.approx(7.6, rel=1e-4)  # ideal chain: F0 = V
    assert result.below_threshold_F0 == pytest.approx(7.5, rel=1e-4)
    # broadband content below the drive when chaotic, none between the lines of a periodic level
    low, high = chaotic.band
    assert 0.0 < low < high <= 8 * F
    assert low < F
    for item in result.levels[:3]:
        assert item.band is None
        assert broadband_band(item.spectrum, F, F / item.response.period, item.noise_density, 10.0,
                              8 * F) is None
    assert all(item.coherence.in_phase for item in result.levels)


def test_escape_is_a_class_not_an_error(tmp_path):
    # a jump from 6 N to 7.9 N throws the beam over the saddle (docs/model.md section 4)
    scene = parse_scene(CHAOS_SCENE.replace("[6.0, 7.3, 7.5, 7.6]", "[6.0, 7.9, 7.0]")
                        .replace("[0.5, 0.8, 0.8, 0.8]", "[0.3, 0.3, 0.3]"))
    path = tmp_path / "escape.mcap"
    run = run_scene(scene, path, RunOptions(run_timeout=120.0))
    assert run.escaped
    result = analyse_run(read_log(path))
    labels = [item.label for item in result.levels]
    assert labels[:2] == ["P1", "escaped"]
    # the rig stops the generator on escape: a later level is played escaped, or not at all
    assert all(label in ("escaped", "no data") for label in labels[2:])
    # the gauges go non-finite within one sample of the plant's escape time
    first_bad = int(np.argmax(~np.isfinite(read_log(path).channels["gauge/1"].samples)))
    assert abs(first_bad / scene.daq.sample_rate - run.t_escape) <= 1.0 / scene.daq.sample_rate
    assert result.observed_threshold_F0 is None


def test_a_scene_without_gauges_is_classified_from_the_displacement_channel(tmp_path):
    """No [gauges]: the levels are read from the plant's beam/displacement channel and say so;
    the classes are the solver's own under the same force (the reference of the chaos run)."""
    scene = parse_scene(CHAOS_SCENE.replace("[gauges]\nnoise = 2e-9\n", ""))
    assert scene.gauges is None
    result = analyse_run(read_log(write_direct_log(scene, tmp_path / "no-gauges.mcap")))
    labels = [item.label for item in result.levels]
    assert labels == ["P1", "P1", "P2", "chaos"]
    assert labels == solver_labels(scene, result.levels, result.options)
    assert all("classified from the model's beam/displacement channel" in item.note for item in result.levels)
    assert any("no gauges in this scene" in w for w in result.warnings)
    assert result.observed_threshold_F0 == pytest.approx(7.6, rel=1e-4)
    from granbeam.analysis.replay.report import write_report

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no figure warns (an empty legend, a log of zero)
        text = write_report(result, tmp_path / "report").read_text()
    assert "the plant's `beam/displacement` channel (the scene has no gauges)" in text


def test_the_run_figure_of_an_escaped_run_draws_without_warnings(tmp_path):
    """After an escape the gauges give no finite values: the spectrogram ends there instead of
    taking the log of zero power."""
    from granbeam.analysis.figures.replay import run_figure

    scene = parse_scene(CHAOS_SCENE.replace("[6.0, 7.3, 7.5, 7.6]", "[6.0, 7.9]")
                        .replace("[0.5, 0.8, 0.8, 0.8]", "[0.3, 0.3]"))
    run = run_scene(scene, tmp_path / "escape.mcap", RunOptions(run_timeout=120.0))
    assert run.escaped
    result = analyse_run(read_log(tmp_path / "escape.mcap"))
    assert [item.label for item in result.levels] == ["P1", "escaped"]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        fig = run_figure(result, None)
    (image,) = fig.axes[1].images
    escape = min(item.level.start for item in result.levels if item.label == "escaped") / scene.daq.sample_rate
    assert image.get_extent()[1] <= escape + 0.3  # the spectrogram stops within the escaped level
    import matplotlib.pyplot as plt

    plt.close(fig)


def test_melnikov_threshold_from_the_recorded_scene(chaos_log):
    scene, path = chaos_log
    result = analyse_run(read_log(path))
    oscillator, system = plant_model(scene.plant, scene.gauges)  # from the TOML, not the log
    expected = chaos_threshold(oscillator, 2.0 * math.pi * F, system.drive_factor)
    assert result.melnikov_threshold_F0 == pytest.approx(expected.drive_force, rel=1e-12)
    # first-order theory: the observed onset lies above the Melnikov bound (docs/model.md section 6)
    assert result.observed_threshold_F0 > result.melnikov_threshold_F0


def test_periodic_run_amplitude_and_force(periodic_log):
    scene, path = periodic_log
    log = read_log(path)
    assert not log.gaps and not log.salvaged
    assert set(log.channels) >= {"generator/command", "amplifier/current", "exciter/force",
                                 "force_sensor/voltage", "beam/displacement", "gauge/0", "gauge/1", "gauge/2"}
    assert log.channels["gauge/1"].unit == "V" and log.channels["gauge/1"].sample_interval == 5e-5
    result = analyse_run(log)
    assert [item.label for item in result.levels] == ["P1", "P1"]
    assert all(item.response.symmetric for item in result.levels)
    assert all(item.coherence.in_phase for item in result.levels)
    oscillator, system = plant_model(scene.plant, scene.gauges)
    gain = abs(Amplifier(scene.amplifier, scene.daq.sample_rate).response(F)) * scene.exciter.force_constant
    solver = Solver(oscillator, SolverOptions(step=1.0 / F / 768))
    centre_factor = system.strain_factors()[1]
    for item in result.levels:
        assert item.periods > 64
        # force: the amplifier's continuous first-order response at f times 10 N/A; its
        # discrete filter (input linear between samples) differs from it by O((pi f/fs)^2),
        # 5.6e-4 at 260 Hz and 20 kHz, hence 1e-3
        assert item.F0 == pytest.approx(item.level.amplitude * gain, rel=1e-3)
        assert item.F0_sensor == pytest.approx(item.F0, rel=1e-3)
        # strain amplitude of the fundamental against a solver run from rest at that force:
        # the plant holds the force linearly between samples (fundamental x sinc^2(f/fs),
        # 6e-4 low) and the fit leaves the gauge noise at < 1e-4, so 0.3 % is generous
        traj = solver.run(solver.initial_state(), 0.5, HarmonicDrive(item.F0 * system.drive_factor,
                                                                     2.0 * math.pi * F), record_every=4)
        tail = traj.time > 0.3
        u_amp = fit_sine(traj.displacement[tail], traj.time[tail], 2.0 * math.pi * F)[0]
        eps_amp = fit_sine(item.strain, item.time, 2.0 * math.pi * F)[0]
        assert eps_amp == pytest.approx(abs(centre_factor) * u_amp, rel=3e-3)
        # the noise estimate: gauge noise 2e-7 V rms white over 10 kHz is 2e-7 strain rms
        # (4 / (GF V_ex) = 1 strain per V); density 2 sigma^2 / fs within 10 % (Welch scatter)
        assert item.noise_density == pytest.approx(2 * (2e-7) ** 2 / 20000.0, rel=0.1)
    assert result.observed_threshold_F0 is None


def test_noise_density_of_white_noise():
    rng = np.random.default_rng(3)
    fs, sigma = 20000.0, 1.5e-3
    x = np.sin(2 * np.pi * F * np.arange(200_000) / fs) + rng.normal(0.0, sigma, 200_000)
    # one-sided density of white noise: sigma^2 / (fs / 2); 64 averaged segments: +-5 %
    assert noise_density(x, fs) == pytest.approx(2 * sigma**2 / fs, rel=0.05)


def test_gap_is_reported_and_avoided(periodic_log, tmp_path):
    _, path = periodic_log
    gapped = copy_log(path, tmp_path / "gap.mcap", keep=lambda b: not (b.channel == "gauge/1" and b.seq == 8))
    log = read_log(gapped)
    assert len(log.gaps) == 1
    gap = log.gaps[0]
    assert (gap.channel, gap.first_seq, gap.missing_blocks, gap.missing_samples) == ("gauge/1", 8, 1, 1000)
    assert gap.start_time == pytest.approx(0.4) and gap.duration == pytest.approx(0.05)
    samples = log.channels["gauge/1"].samples
    assert np.all(np.isnan(samples[8000:9000]))
    assert np.all(np.isfinite(samples[:8000])) and np.all(np.isfinite(samples[9000:]))
    result = analyse_run(log)
    first = result.levels[0]  # 0 .. 0.6 s, settled from 0.3 s: the gap at 0.40-0.45 s cuts it
    assert first.window[0] >= 9000 and first.window[1] <= 12000 and first.label == "P1"
    assert "gap" in first.note
    assert any("gap in gauge/1" in w for w in result.warnings)
    summary = result.summary()
    assert summary["gaps"] == [gap.as_dict()]


def test_in_phase_criterion_fails_for_a_shifted_gauge(periodic_log, tmp_path):
    _, path = periodic_log

    previous = {"tail": None}

    def delay(block):  # gauge/2 a tenth of a drive period (7.68 samples) late: not one mode
        if block.channel != "gauge/2" or block.count == 0:
            return block
        tail = previous["tail"] if previous["tail"] is not None else block.samples[:8]
        previous["tail"] = block.samples[-8:]
        joined = np.concatenate([tail, block.samples])
        shifted = np.interp(np.arange(block.count) + 8 - 7.68, np.arange(joined.size), joined)
        return Block(block.channel, block.seq, block.index, block.dt, block.unit, shifted)

    result = analyse_run(read_log(copy_log(path, tmp_path / "shifted.mcap", change=delay)))
    for item in result.levels:
        c = item.coherence
        assert not c.in_phase
        assert abs(c.phase_degrees[2]) == pytest.approx(36.0, abs=3.0)  # 7.68 samples of 76.8
        assert c.phase_degrees[0] == pytest.approx(0.0, abs=1.0)


def test_truncated_file_is_salvaged(chaos_log, periodic_log, tmp_path):
    # the rig's log: channels arrive in whatever order the nodes ran, so check only prefixes
    _, path = chaos_log
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(0.55 * len(data))])
    log, full = read_log(cut), read_log(path)
    assert log.salvaged and any("ends early" in w for w in log.warnings)
    for name, channel in log.channels.items():  # every sample kept is the recorded one
        n = channel.samples.size
        np.testing.assert_array_equal(channel.samples, full.channels[name].samples[:n])
    assert sum(c.samples.size for c in log.channels.values()) < sum(c.samples.size for c in full.channels.values())
    analyse_run(log)  # whatever survived is analysed without error
    # the in-process writer interleaves the channels block by block: a cut keeps whole levels
    scene, _ = periodic_log
    direct = write_direct_log(scene, tmp_path / "direct.mcap", chunk_size=64 * 1024)
    data = direct.read_bytes()
    cut.write_bytes(data[: int(0.75 * len(data))])
    log = read_log(cut)
    assert log.salvaged
    assert 12000 < log.channels["gauge/1"].samples.size < 24000
    result = analyse_run(log)
    assert result.levels[0].label == "P1" and result.levels[0].response.symmetric


@pytest.mark.parametrize("garbage", [bytes(64), b"x" * 64])  # a CRC error; a zstd error
def test_damaged_chunk_loses_only_its_blocks(periodic_log, tmp_path, garbage):
    scene, _ = periodic_log
    direct = write_direct_log(scene, tmp_path / "direct.mcap", chunk_size=64 * 1024)
    data = bytearray(direct.read_bytes())
    middle = len(data) // 2
    data[middle:middle + 64] = garbage  # over part of a compressed chunk
    damaged = tmp_path / "damaged.mcap"
    damaged.write_bytes(bytes(data))
    log, full = read_log(damaged), read_log(direct)
    assert log.salvaged and any("damaged" in w for w in log.warnings)
    # the blocks of the damaged chunk are lost (a gap, or the end of the file), the rest kept
    lost = 0
    for name, channel in log.channels.items():
        kept, recorded = channel.samples, full.channels[name].samples[:channel.samples.size]
        good = np.isfinite(kept)
        np.testing.assert_array_equal(kept[good], recorded[good])
        lost += full.channels[name].samples.size - int(good.sum())
    assert lost > 0
    assert log.gaps or any(c.samples.size < full.channels[n].samples.size for n, c in log.channels.items())


@pytest.mark.parametrize("content", [b"", b"not an mcap file at all" * 10, b"\x89MCAP0\r\n"])
def test_unreadable_file_raises(tmp_path, content):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(content)
    with pytest.raises(LogError, match="not a readable granbeam MCAP log"):
        read_log(bad)


def test_missing_file_names_the_parameter(tmp_path):
    with pytest.raises(ParameterError, match="FILE"):
        read_log(tmp_path / "nope.mcap")


def test_log_without_metadata_still_classifies(chaos_log, tmp_path):
    _, path = chaos_log
    bare = tmp_path / "bare.mcap"
    with open(path, "rb") as stream, open(bare, "wb") as out:  # the same messages, no metadata
        reader = make_reader(stream)
        writer = Writer(out)
        writer.start()
        ids, schemas = {}, {}
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            if channel.id not in ids:
                if schema.id not in schemas:
                    schemas[schema.id] = writer.register_schema(schema.name, schema.encoding, schema.data)
                ids[channel.id] = writer.register_channel(channel.topic, channel.message_encoding,
                                                          schemas[schema.id], {})
            writer.add_message(ids[channel.id], message.log_time, message.data, message.publish_time,
                               message.sequence)
        writer.finish()
    result = analyse_run(read_log(bare))
    assert result.log.scene is None and result.melnikov_threshold_F0 is None
    assert any("no scene" in w for w in result.warnings)
    # classes need no calibration (gauge volts are proportional to strain); F0 needs a channel in N
    assert [item.label for item in result.levels] == ["P1", "P1", "P2", "chaos"]
    assert result.strain_unit == "V" and all(item.F0 is None for item in result.levels)


def test_cli_json_and_report(chaos_log, tmp_path, capsys):
    _, path = chaos_log
    report = tmp_path / "report"
    assert main(["analyze", str(path), "--json", "--report", str(report)]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert [lv["label"] for lv in summary["levels"]] == ["P1", "P1", "P2", "chaos"]
    for lv in summary["levels"]:
        assert {"F0", "class", "period", "symmetric", "gauges_in_phase"} <= set(lv)
    assert summary["levels"][2]["period"] == 2 and summary["levels"][3]["class"] == "chaotic"
    assert summary["observed_threshold_F0"] == pytest.approx(7.6, rel=1e-4)
    assert summary["melnikov_threshold_F0"] > 0 and summary["gaps"] == []
    page = (report / "report.md").read_text()
    assert "First chaotic level" in page and "Melnikov" in page
    assert (report / "levels.png").stat().st_size > 10_000
    assert len(list(report.glob("level-*.png"))) == 4


def test_cli_bad_option(chaos_log, capsys):
    _, path = chaos_log
    with pytest.raises(SystemExit) as exit_info:
        main(["analyze", str(path), "--settle", "1.5"])
    assert exit_info.value.code == 2
    assert "--settle" in capsys.readouterr().err


def test_welch_of_the_level_is_the_spectra_module(chaos_log):
    _, path = chaos_log
    log = read_log(path)
    item = analyse_run(log).levels[0]
    gauge = log.channels["gauge/1"]
    from granbeam.shaker_bridge.chain import bridge_strain

    strain = bridge_strain(gauge.span(*item.window), 2.0, 2.0)
    expected = welch_spectrum(strain, gauge.sample_rate)
    np.testing.assert_allclose(item.spectrum.power, expected.power, rtol=1e-12)


V1_LOG = Path(__file__).parent / "data" / "v1-one-mode.mcap"


def test_a_v1_log_still_reads():
    """tests/data/v1-one-mode.mcap was written by the rig's earlier layout (one mode:
    no beam/strain channels, the gauges digitize strain_per_modal_m x beam/displacement).
    It reads, its gauges invert to that strain within the bridge noise (4 sigma / (GF V_ex)
    rms, within 15 %: an rms over 5000 samples), and its level is analysed (period-1 at 5 N,
    far below the route to chaos)."""
    log = read_log(V1_LOG)
    assert "beam/strain/0" not in log.channels and {"gauge/0", "gauge/1", "gauge/2"} <= set(log.channels)
    with V1_LOG.open("rb") as stream:
        meta = {c.topic.rsplit("/data/", 1)[-1]: c.metadata for c in make_reader(stream).get_summary().channels.values()}
    g = log.scene.gauges
    u = log.channels["beam/displacement"].samples
    for i in range(3):
        factor = float(meta[f"gauge/{i}"]["strain_per_modal_m"])
        eps = bridge_strain(log.channels[f"gauge/{i}"].samples, g.gauge_factor, g.excitation)
        residual = np.sqrt(np.mean((eps - factor * u) ** 2))
        assert residual == pytest.approx(4 * g.noise / (g.gauge_factor * g.excitation), rel=0.15)
    result = analyse_run(log)
    assert [a.label for a in result.levels] == ["P1"], [a.note for a in result.levels]


def test_amplifier_clipping_shows_in_the_levels(tmp_path):
    """0.7 V into a 0.5 A clip: the levels count the samples at the clip, and the
    count equals the amplifier model's own on the same command (granbeam.shaker_bridge.chain.Amplifier,
    run here on the generator's samples: an independent count before the clipping)."""
    from granbeam.shaker_bridge.chain import Generator

    scene = parse_scene(PERIODIC_SCENE.replace("amplitudes = [0.3, 0.5]", "amplitudes = [0.3, 0.7]")
                        .replace("[amplifier]", "[amplifier]\nclip = 0.5"), "clip.toml")
    log = read_log(write_direct_log(scene, tmp_path / "clip.mcap"))
    result = analyse_run(log)
    counts = [a.chain["amplifier_clipped"] for a in result.levels]
    generator = Generator(scene.program, scene.daq.sample_rate, scene.program.duration)
    amplifier = Amplifier(scene.amplifier, scene.daq.sample_rate)
    level = round(0.6 * scene.daq.sample_rate)
    current = amplifier.process(generator.next_block(2 * level)[1])
    expected = [int(np.count_nonzero(np.abs(current[:level]) >= 0.5)),
                int(np.count_nonzero(np.abs(current[level:]) >= 0.5))]
    assert counts == expected and counts[0] == 0 and counts[1] > 1000
    assert sum(counts) == amplifier.clipped
    summary = result.summary()
    assert [s["amplifier_clipped_samples"] for s in summary["levels"]] == counts
    assert any("amplifier clipped" in w for w in summary["warnings"])
