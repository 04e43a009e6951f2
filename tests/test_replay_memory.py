"""The replay in bounded memory, for real: a full-chain log whose samples alone (as float64)
would take more than the resident-memory bound set here is analysed by ``granbeam analyze``
in a child process that stays under it.

The log: the default scene's 11 channels at 20 kHz for 240 s (52.8 M samples: 422 MB as
float64, about 1.1 GB at the 21 bytes a sample of holding every decoded sample), written
from synthetic signals (``rig_log.synthetic``, 10 levels of 24 s, blocks of 10,000 samples
so that it is written in seconds). The bound, 400 MB of peak RSS (``os.wait4`` of the child),
is below the samples alone; the child runs under an address-space limit (``RLIMIT_AS``) of
1.5 GiB as well. What it must find: period 1 on every level, the gauges in phase (what the
synthetic signals are), and every sample counted. A first run on a short log of the same
layout fills numba's disk cache, so that the run measured holds what the replay needs, not the
one-off compilation of its kernels, which a fresh checkout pays once."""

from __future__ import annotations

import json
import os
import resource
import subprocess
import sys

import numpy as np
import pytest

from granbeam.shaker_bridge.rig_log.synthetic import write_synthetic_log
from scene_text import route_scene

DURATION_S = 240.0
CHANNELS, RATE_HZ = 11, 20_000.0
RSS_LIMIT_MB = 400.0
ADDRESS_LIMIT = 3 << 29  # 1.5 GiB


@pytest.fixture(scope="module")
def long_log(tmp_path_factory):
    return write_synthetic_log(tmp_path_factory.mktemp("long") / "long.mcap", DURATION_S, block_size=10_000)


def test_a_log_larger_than_the_memory_bound_is_analysed_within_it(long_log, tmp_path):
    samples = int(CHANNELS * RATE_HZ * DURATION_S)
    assert samples * 8 / 1e6 > RSS_LIMIT_MB  # holding the samples whole could not pass
    warm = write_synthetic_log(tmp_path / "warm.mcap", 10.0, block_size=10_000)
    subprocess.run([sys.executable, "-m", "granbeam", "analyze", str(warm), "--json"], check=True,
                   capture_output=True, timeout=600)
    out = tmp_path / "summary.json"
    with open(out, "w") as stdout:
        proc = subprocess.Popen([sys.executable, "-m", "granbeam", "analyze", str(long_log), "--json"],
                                stdout=stdout, stderr=subprocess.PIPE,
                                preexec_fn=lambda: resource.setrlimit(resource.RLIMIT_AS, (ADDRESS_LIMIT,) * 2))
        err = proc.stderr.read().decode()
        _, status, usage = os.wait4(proc.pid, 0)
        proc.returncode = os.waitstatus_to_exitcode(status)
    assert proc.returncode == 0, err[-2000:]
    peak_mb = usage.ru_maxrss / 1024.0
    assert peak_mb < RSS_LIMIT_MB, f"peak RSS {peak_mb:.0f} MB"
    summary = json.loads(out.read_text())
    assert sum(c["samples"] for c in summary["channels"].values()) == samples
    assert [level["label"] for level in summary["levels"]] == ["P1"] * 10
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
