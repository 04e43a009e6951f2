"""The replay in bounded memory, for real: ``granbeam analyze`` runs in child processes on two
full-chain logs of the same layout and level length, and the long one's peak RSS may exceed the
short one's by far less than its extra samples would take.

The logs: the default scene's 11 channels at 20 kHz, written from synthetic signals
(``rig_log.synthetic``, levels of 24 s, blocks of 10,000 samples so that they are written in
seconds): 2 levels (48 s) and 10 levels (240 s: 52.8 M samples, 422 MB as float64, about 1.1 GB
at the 21 bytes a sample of holding every decoded sample). The bound is on the long log's share
above the short one's peak, both measured in the same run (``os.wait4`` of the child: the
largest of it and its forked workers): the interpreter, the libraries' mapped pages and the
compiled kernels are in both, and what they take depends on the machine (a shared library's
pages count once read, and how much is read around a page differs between kernels and file
systems), so a bound on the absolute peak would measure the machine. The eight extra levels'
samples take 338 MB as float64; the bound, 150 MB (less than half of that), leaves the
fixed-size summaries that grow with the log (the block index, the 1 kHz previews) and the walk's
mapped pages. The child also runs under an address-space limit (``RLIMIT_AS``) of 1.5 GiB. What
it must find: period 1 on every level, the gauges in phase (what the synthetic signals are), and
every sample counted. A first run on the short log fills numba's disk cache, so that neither run
measured pays the one-off compilation of the kernels, which a fresh checkout pays once."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from granbeam.shaker_bridge.rig_log.synthetic import write_synthetic_log
from hostile_run import run_bounded
from scene_text import route_scene

LEVEL_S, SHORT_LEVELS, LONG_LEVELS = 24.0, 2, 10
CHANNELS, RATE_HZ = 11, 20_000.0
GROWTH_LIMIT_MB = 150.0
ADDRESS_LIMIT = 3 << 29  # 1.5 GiB


@pytest.fixture(scope="module")
def long_log(tmp_path_factory):
    return write_synthetic_log(tmp_path_factory.mktemp("long") / "long.mcap", LEVEL_S * LONG_LEVELS,
                               levels=LONG_LEVELS, block_size=10_000)


def analyze(path, cwd):
    """``granbeam analyze PATH --json`` in a child under ``ADDRESS_LIMIT``
    (``hostile_run.run_bounded``): (its summary, its peak RSS in MB)."""
    done = run_bounded(["analyze", str(path), "--json"], cwd, limit=ADDRESS_LIMIT, timeout=600)
    assert done.status == 0, done.stderr[-2000:]
    return json.loads(done.stdout), done.peak_rss / 2**20


def test_a_log_larger_than_the_memory_bound_is_analysed_within_it(long_log, tmp_path):
    extra = int(CHANNELS * RATE_HZ * LEVEL_S * (LONG_LEVELS - SHORT_LEVELS))
    assert extra * 8 / 1e6 > 2 * GROWTH_LIMIT_MB  # holding the extra samples could not pass
    short_log = write_synthetic_log(tmp_path / "short.mcap", LEVEL_S * SHORT_LEVELS, levels=SHORT_LEVELS,
                                    block_size=10_000)
    analyze(short_log, tmp_path)
    _, floor_mb = analyze(short_log, tmp_path)
    summary, peak_mb = analyze(long_log, tmp_path)
    assert peak_mb - floor_mb < GROWTH_LIMIT_MB, \
        f"peak RSS {peak_mb:.0f} MB on the long log, {floor_mb:.0f} MB on the short one ({os.cpu_count()} CPUs)"
    samples = int(CHANNELS * RATE_HZ * LEVEL_S * LONG_LEVELS)
    assert sum(c["samples"] for c in summary["channels"].values()) == samples
    assert [level["label"] for level in summary["levels"]] == ["P1"] * LONG_LEVELS
    assert all(level["gauges_in_phase"] for level in summary["levels"])
    assert not summary["salvaged"] and summary["gaps"] == []


def test_workers_read_and_analyse_as_one_process(tmp_path):
    """The walk split over 2 forked workers by the chunk index, and the levels analysed over 2,
    give exactly what one process gives (the same blocks, gaps, statuses, levels and numbers)."""
    from granbeam.analysis.replay import analyse_run, read_log
    from granbeam.shaker_bridge.direct_log import write_direct_log
    from granbeam.shaker_bridge.rig_log import read_run
    from granbeam.shaker_bridge.scene import parse_scene

    scene = parse_scene(route_scene("workers", [0.6707, 0.7379, 0.7546], [0.3, 0.3, 0.3], """
[daq]
sample_rate = 20000.0
block_size = 500
[force_sensor]
[gauges]
"""))
    path = write_direct_log(scene, tmp_path / "log.mcap", drop={"gauge/1": {7}}, chunk_size=16 * 1024)
    one, two = read_run(path, workers=1), read_run(path, workers=2)
    assert one.scan.chunks == two.scan.chunks > 16  # enough chunks that the walk is split
    assert sorted(one.channels) == sorted(two.channels)
    for name, channel in one.channels.items():
        other = two.channels[name]
        assert (channel.seqs, channel.settings, channel.first_index, channel.size) == \
            (other.seqs, other.settings, other.first_index, other.size)
        assert np.array_equal(channel.samples, other.samples, equal_nan=True)
    assert (one.gaps, one.statuses, one.levels, one.warnings) == (two.gaps, two.statuses, two.levels, two.warnings)
    serial, parallel = analyse_run(read_log(path), workers=1), analyse_run(read_log(path, workers=2), workers=2)
    assert json.dumps(serial.summary()) == json.dumps(parallel.summary())


def test_run_figure_summaries_read_by_pieces_equal_the_whole_channel(tmp_path, monkeypatch):
    """The run figure's per-period extremes and spectrogram, read 20,000 samples at a time,
    are what the whole channel gives: ``period_extremes`` exactly, matplotlib's ``specgram``
    (PSD, Hann, half overlap) to rounding (1e-9 relative)."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import mlab

    from granbeam.analysis.figures import replay as figures
    from granbeam.analysis.replay import read_log

    path = write_synthetic_log(tmp_path / "short.mcap", 4.0, levels=2)
    channel = read_log(path).channels["gauge/1"]
    period = channel.sample_rate / 260.0
    monkeypatch.setattr(figures, "RUN_PIECE", 20_000)
    times, highs, lows, (power, top) = figures.run_summary(channel, lambda y: y, period, 2048, 780.0)
    for mine, whole in zip((times, highs, lows), figures.period_extremes(channel.time, channel.samples, period)):
        assert np.array_equal(mine, whole)
    reference, frequencies, _ = mlab.specgram(channel.samples, NFFT=2048, Fs=channel.sample_rate, noverlap=1024,
                                              mode="psd")
    assert power.shape[1] == reference.shape[1] and top >= 780.0
    np.testing.assert_allclose(power, reference[:power.shape[0]], rtol=1e-9)
