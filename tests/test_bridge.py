"""The virtual shaker rig: scenes, signal models, Zenoh nodes, MCAP logs (shaker_bridge).

Rig runs are real: Zenoh sessions on 127.0.0.1 (multicast scouting and gossip
off, free ports), MCAP files written and read back with the mcap reader.
"""

from __future__ import annotations

import dataclasses
import gc
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh
from mcap.reader import make_reader
from scipy.signal import lfilter

from granbeam.fmu_model import HarmonicDrive, Solver, SolverOptions
from granbeam.fmu_model.errors import GranbeamError, ParameterError
from granbeam.shaker_bridge import layout
from granbeam.shaker_bridge.chain import Amplifier, Generator, StrainGauges, bridge_strain, bridge_voltage
from granbeam.shaker_bridge.mcap_tools import info, read_attachments, read_metadata, read_signals, salvage
from granbeam.shaker_bridge.messages import Block
from granbeam.shaker_bridge.nodes import START_BLOCKS, Node, NodeContext, publisher
from granbeam.shaker_bridge.pacing import Pacing
from granbeam.shaker_bridge.plant import plant_model, substeps_per_sample
from granbeam.shaker_bridge.recorder import RecorderOptions
from granbeam.shaker_bridge.rig import Rig, RunOptions, run_scene
from granbeam.shaker_bridge.rig_log.reader import read_run
from granbeam.shaker_bridge.scene import (AmplifierSpec, GaugeSpec, ProgramSpec, default_scene, load_scene,
                                 parse_scene)
from granbeam.shaker_bridge.zenoh_config import NetworkOptions, free_port, loopback_endpoint, session_config

ROOT = Path(__file__).resolve().parents[1]

PLANT = """
[plant]
kind = "native"
preset = "experiment-h45"
order = 1.1
damping_ratio = 0.2
fractional = 0.1
step = 2.5e-6
"""

# every part present; levels of 0.30 and 0.40 V (3 and 4 N at the beam, A = 0.18 and 0.24)
FULL_SCENE = PLANT + """
[scene]
name = "full"

[program]
kind = "levels"
frequency = 260.4
amplitudes = [0.30, 0.40]
holds = [0.15, 0.15]

[daq]
sample_rate = 20000.0
block_size = 500

[amplifier]
gain = 1.0
bandwidth = 20000.0
clip = 5.0

[exciter]
force_constant = 10.0
force_limit = 45.0

[force_sensor]
sensitivity = 0.0225
noise = 1e-4

[gauges]
positions = [0.095, 0.110, 0.125]
gauge_factor = 2.0
excitation = 2.0
noise = 2e-7
adc_range = 0.01
adc_bits = 24

[rig]
prefix = "test/full"
"""

# no parts: the command (V) is the force (N) at the beam, 1 N/V
IDEAL_SCENE = PLANT + """
[scene]
name = "ideal"

[program]
kind = "levels"
frequency = 260.4
amplitudes = [1.6767, 3.3533]
holds = [0.1, 0.1]

[daq]
sample_rate = 40000.0
block_size = 1000

[rig]
prefix = "test/ideal"
"""


def _scene(text: str, **replace: str):
    for old, new in replace.items():
        text = text.replace(old, new)
    return parse_scene(text, "test.toml")


def _amplitude(t: np.ndarray, x: np.ndarray, frequency: float) -> float:
    """Least-squares amplitude of the sine at ``frequency`` (plus offset) in x(t)."""
    basis = np.column_stack([np.sin(2 * np.pi * frequency * t), np.cos(2 * np.pi * frequency * t),
                             np.ones_like(t)])
    coef, *_ = np.linalg.lstsq(basis, x, rcond=None)
    return float(np.hypot(coef[0], coef[1]))


# -- scenes -------------------------------------------------------------------------------
def test_scene_files_and_default_parse():
    scene = default_scene()
    assert scene.name == "route-to-chaos"
    assert scene.program.amplitudes == tuple(sorted(scene.program.amplitudes))  # rising levels
    assert scene.force_per_volt == pytest.approx(10.0)
    for path in sorted((ROOT / "scenes").glob("*.toml")):
        assert load_scene(path).name


@pytest.mark.parametrize("change, name, allowed", [
    (("gain = 1.0", "gian = 1.0"), "amplifier.gian", "gain, bandwidth, clip"),
    (("gain = 1.0", "gain = -2.0"), "amplifier.gain", "0.0 < amplifier.gain <= 1000.0"),
    (("adc_bits = 24", "adc_bits = 64"), "gauges.adc_bits", "an integer 8 .. 32"),
    (("sample_rate = 20000.0", "sample_rate = 500.0"), "program.frequency", "225 Hz"),
    (("holds = [0.15, 0.15]", "holds = [0.15]"), "program.holds", "one hold time per amplitude"),
    (("positions = [0.095, 0.110, 0.125]", "positions = [0.095, 0.3]"), "gauges.positions[1]", "0.22"),
    (('kind = "native"', 'kind = "hardware"'), "plant.kind", "native or fmu"),
    (("amplitudes = [0.30, 0.40]", 'amplitudes = [0.30, "loud"]'), "program.amplitudes[1]", "not a str"),
    # numeric strings are refused with the key and the type expected
    (("sample_rate = 20000.0", 'sample_rate = "20000"'), "daq.sample_rate", "a TOML float or integer"),
    (('prefix = "test/full"', 'prefix = "test/full"\nstatus_rate = "2"'), "rig.status_rate", "not a str"),
    (("force_limit = 45.0", 'force_limit = "45"'), "exciter.force_limit", "not a str"),
    (("block_size = 500", 'block_size = "500"'), "daq.block_size", "a TOML integer"),
    (("force_limit = 45.0", "force_limit = 45.0\nwatchdog_timeout = 0.001"), "exciter.watchdog_timeout",
     "0.01 <= exciter.watchdog_timeout <= 60.0"),
    (('prefix = "test/full"', 'prefix = "a//b"'), "rig.prefix", "joined by single /"),
    (('name = "full"', 'name = "sub/dir"'), "scene.name", "no /"),
    (('step = 2.5e-6', 'step = 2.5e-6\nfmu = "/etc/passwd"'), "plant.fmu", "ending in .fmu"),
    (("amplitudes = [0.30, 0.40]", "amplitudes = [0.30, 12.0]"), "program.amplitudes[1]", "<= 10.0"),
    (("noise = 1e-4", "noise = -1e-4"), "force_sensor.noise", "0.0 <= force_sensor.noise"),
])
def test_scene_refuses_bad_keys_with_name_and_range(change, name, allowed):
    with pytest.raises(ParameterError) as caught:
        _scene(FULL_SCENE, **{change[0]: change[1]})
    assert caught.value.name == name
    assert allowed in str(caught.value)


def test_unknown_section_is_refused():
    with pytest.raises(ParameterError, match="amplifer"):
        _scene(FULL_SCENE + "\n[amplifer]\ngain = 2.0\n")


# -- signal models ---------------------------------------------------------------------------
def test_amplifier_filter_is_exact_for_a_ramp():
    """tau i' + i = G v with v = t has i = G (t - tau (1 - exp(-t/tau))): the
    first-order-hold discretization is exact for inputs linear between samples."""
    fs, bandwidth, gain = 10000.0, 500.0, 2.0
    amp = Amplifier(AmplifierSpec(gain=gain, bandwidth=bandwidth, clip=None), fs)
    t = np.arange(400) / fs
    current = np.concatenate([amp.process(t[:150]), amp.process(t[150:])])  # state carries over blocks
    tau = 1.0 / (2 * np.pi * bandwidth)
    exact = gain * (t - tau * (1.0 - np.exp(-t / tau)))
    assert np.max(np.abs(current - exact)) < 1e-12 * gain  # round-off only
    assert np.array_equal(current, lfilter(*amp.coefficients, t))  # scipy's samples


def test_generator_phase_is_continuous_and_override_holds_until_next_level():
    program = ProgramSpec(frequency=100.0, amplitudes=(1.0, 2.0), holds=(0.05, 0.05))
    gen = Generator(program, 10000.0, 0.1)
    first = gen.next_block(300)
    setting = gen.override(0.5, None)
    assert setting.start == 300
    rest = [gen.next_block(300) for _ in range(3)]
    command = np.concatenate([first[1]] + [r[1] for r in rest])
    t = np.arange(command.size) / 1e4
    envelope = np.where(t < 0.03, 1.0, np.where(t < 0.05, 0.5, 2.0))
    assert np.max(np.abs(command - envelope * np.sin(2 * np.pi * 100.0 * t))) < 1e-9


def test_bridge_and_adc():
    strain = np.linspace(-2e-5, 2e-5, 11)
    v = bridge_voltage(strain, 2.1, 5.0)
    assert np.allclose(bridge_strain(v, 2.1, 5.0), strain, rtol=1e-12, atol=0)
    spec = GaugeSpec(positions=(0.11,), noise=0.0, adc_bits=12, adc_range=1e-4)
    gauges = StrainGauges(spec, seed=0)
    (out,) = gauges.transform((np.array([1e-5, 3e-4, -3e-4]),))
    step = 2e-4 / 4096
    assert abs(out[0] - bridge_voltage(np.array([1e-5]), 2.0, 2.0)[0]) <= step / 2
    assert out[1] == pytest.approx(1e-4) and out[2] == pytest.approx(-1e-4)  # clipped at full scale
    assert gauges.saturated == 2


# -- rig runs -----------------------------------------------------------------------------------
def test_overruns_of_the_first_blocks_are_counted_apart():
    """A node's overruns among the run's first START_BLOCKS blocks are also counted in
    ``start_overruns`` (and reported in its real-time status): a block released 1 s before
    it is finished (a block is 25 ms) is an overrun whatever the machine's speed."""
    scene = _scene(IDEAL_SCENE)
    spec = next(s for s in layout.nodes(scene) if s.name == "beam")
    ctx = NodeContext(scene=scene, network=NetworkOptions(auth=False), pacing=Pacing.REALTIME, duration=0.2,
                      peers=())
    node = Node(spec, ctx, None, [])
    for block in range(START_BLOCKS + 3):
        node.blocks = block + 1  # as after emitting it
        late = block in (0, START_BLOCKS - 1, START_BLOCKS, START_BLOCKS + 2)
        node.note_lateness(time.time() - (1.0 if late else 0.0))
    assert node.overruns == 4 and node.start_overruns == 2
    assert node.status()["detail"]["start_overruns"] == 2
    fast = Node(spec, dataclasses.replace(ctx, pacing=Pacing.FAST), None, [])
    assert "start_overruns" not in fast.status()["detail"]


def _zenoh_shm_mappings() -> set[str]:
    """The zenoh shared-memory segments (/dev/shm/*.zenoh) this process has mapped."""
    with open("/proc/self/maps") as maps:
        return {line.split()[-1] for line in maps if line.rstrip().endswith(".zenoh")}


@pytest.mark.integration
@pytest.mark.skipif(not Path("/proc/self/maps").exists(), reason="reads the process's memory map (Linux)")
@pytest.mark.parametrize("shared_memory", [None, pytest.param("true", marks=pytest.mark.skipif(
    not os.access("/dev/shm", os.W_OK), reason="zenoh's shared memory needs a writable /dev/shm"))])
def test_blocks_between_rig_sessions_go_over_tcp_not_shared_memory(shared_memory):
    """Two sessions of the rig's configuration exchange a block of 1000 float64 samples (the
    size zenoh's shared-memory transport would carry, > 3 KB): the block arrives and the
    process maps no zenoh shared-memory segment. The same exchange with shared memory turned
    back on (``shared_memory = "true"``) maps one, so the check sees it when it is used."""
    network = NetworkOptions(auth=False)
    listen = loopback_endpoint(free_port())
    configs = [session_config(network, listen, []), session_config(network, None, [listen])]
    if shared_memory is not None:
        for config in configs:
            config.insert_json5("transport/shared_memory/enabled", shared_memory)
    before = _zenoh_shm_mappings()
    block = Block("exciter/force", 0, 0, 5e-5, "N", np.linspace(0.0, 1.0, 1000))
    arrived = threading.Event()
    received = []
    sender, receiver = (zenoh.open(config) for config in configs)
    try:
        def on_sample(sample):
            received.append(Block.decode(sample.payload.to_bytes()))
            arrived.set()

        receiver.declare_subscriber("test/tcp/block", on_sample)
        out = publisher(sender, "test/tcp/block")
        deadline = time.monotonic() + 10.0
        while not arrived.is_set() and time.monotonic() < deadline:  # until the subscription reaches the sender
            out.put(block.encode(block.header()))
            arrived.wait(0.05)
    finally:
        sender.close()
        receiver.close()
    assert received and np.array_equal(received[0].samples, block.samples)
    mapped = _zenoh_shm_mappings() - before
    if shared_memory is None:
        assert not mapped
    else:
        assert mapped


@pytest.fixture(scope="module")
def full_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("full") / "full.mcap"
    scene = _scene(FULL_SCENE)
    result = run_scene(scene, out, RunOptions(pacing=Pacing.FAST))
    return scene, result, out


@pytest.mark.integration
def test_full_scene_channels_counts_rates_no_gaps(full_run):
    scene, result, out = full_run
    assert result.complete and result.gaps == 0 and not result.errors, result.warnings
    signals = read_signals(out, scene.rig.prefix)
    expected = {"generator/command", "amplifier/current", "exciter/force", "force_sensor/voltage",
                "beam/displacement", "beam/strain/0", "beam/strain/1", "beam/strain/2",
                "gauge/0", "gauge/1", "gauge/2"}
    assert set(signals) == expected
    n = round(scene.program.duration * scene.daq.sample_rate)
    for name, sig in signals.items():
        assert sig.samples.size == n, name
        assert sig.sample_rate == pytest.approx(scene.daq.sample_rate, rel=1e-12)
        assert sig.seqs == list(range(len(sig.seqs))), name  # contiguous, end of stream last
        assert np.allclose(np.diff(sig.time), 1.0 / scene.daq.sample_rate)
    assert result.samples == n * len(expected)
    # self-description for replay: units, parameters, scene, summary
    with out.open("rb") as stream:
        reader = make_reader(stream)
        summary = reader.get_summary()
        encodings = {s.name: s.encoding for s in summary.schemas.values()}
        assert encodings == {"granbeam.rig.SampleBlock": "protobuf", "granbeam.rig.LevelChange": "protobuf",
                             "google.protobuf.DoubleValue": "protobuf", "granbeam.NodeStatus": "jsonschema"}
        assert {c.message_encoding for c in summary.channels.values() if "/data/" in c.topic} == {"protobuf"}
        units = {c.topic.split("/data/")[-1]: c.metadata.get("unit") for c in summary.channels.values()
                 if "/data/" in c.topic}
        assert units["exciter/force"] == "N" and units["beam/displacement"] == "m"
        assert [a.name for a in reader.iter_attachments()] == ["full.toml"]
        assert all(c.compression == "zstd" for c in summary.chunk_indexes)
    meta = read_metadata(out)
    assert set(meta) >= {"scene", "parameters", "versions", "run", "summary"}
    assert "[amplifier]" in meta["scene"]["toml"]
    assert json.loads(meta["parameters"]["scene"])["exciter"]["force_constant"] == 10.0


@pytest.mark.integration
def test_samples_do_not_depend_on_pacing(full_run, tmp_path):
    """The same scene in real time gives bit-identical samples on every channel."""
    scene, _, fast_out = full_run
    out = tmp_path / "realtime.mcap"
    result = run_scene(scene, out, RunOptions(pacing=Pacing.REALTIME))
    assert result.complete and result.gaps == 0
    assert result.wall_s >= scene.program.duration  # it did wait for the wall clock
    fast, paced = read_signals(fast_out, scene.rig.prefix), read_signals(out, scene.rig.prefix)
    assert set(fast) == set(paced)
    for name in fast:
        assert np.array_equal(fast[name].samples, paced[name].samples), name


@pytest.mark.integration
def test_measured_force_follows_command_through_the_chain(full_run):
    """Sensor amplitude = command amplitude x gain |H(f)| x force constant x sensitivity.

    Tolerance 1e-3: the amplifier's first-order hold sees the sine as linear between
    samples, a relative amplitude error (omega dt)^2 / 12 = 5.6e-4 at 260 Hz and 20 kHz;
    the sensor noise (1e-4 V rms over 1500 samples) adds 3e-6 V to 0.07 V. The command's
    fitted amplitude is exact up to the log's fixed point: M samples each rounded by a
    uniform error of rms step / sqrt(12) give an amplitude error of rms
    step / sqrt(12) x sqrt(2 / M); 6 of those allowed."""
    scene, _, out = full_run
    s = read_signals(out, scene.rig.prefix)
    step = float(read_run(out).channels["generator/command"].metadata["adc_scale"])
    f = scene.program.frequency
    gain = abs(1.0 / complex(1.0, f / scene.amplifier.bandwidth)) * scene.amplifier.gain
    chain = gain * scene.exciter.force_constant * scene.force_sensor.sensitivity
    for start, amplitude in [(0.05, 0.30), (0.20, 0.40)]:  # after the 8 us amplifier transient
        window = (s["force_sensor/voltage"].time >= start) & (s["force_sensor/voltage"].time < start + 0.095)
        t = s["force_sensor/voltage"].time[window]
        measured = _amplitude(t, s["force_sensor/voltage"].samples[window], f)
        commanded = _amplitude(t, s["generator/command"].samples[window], f)
        assert commanded == pytest.approx(amplitude, rel=1e-12, abs=6.0 * step / np.sqrt(12.0) * np.sqrt(2.0 / t.size))
        assert measured / commanded == pytest.approx(chain, rel=1e-3)
    # the command channel carries the levels
    levels = [(x["start"], x["amplitude"]) for x in s["generator/command"].settings]
    assert sorted(set(levels)) == [(0, 0.30), (3000, 0.40)]


@pytest.mark.integration
def test_gauges_read_the_beam_strain(full_run):
    """Bridge inversion of the digitized gauges gives eps = factor x U to within the
    bridge noise: rms(eps_meas - eps_model) = 4 sigma / (GF V_ex) (within 10 %,
    the sampling spread of an rms over 6000 samples is 1 %)."""
    scene, _, out = full_run
    s = read_signals(out, scene.rig.prefix)
    _, system = plant_model(scene.plant, scene.gauges)
    g = scene.gauges
    u = s["beam/displacement"].samples
    for i, factor in enumerate(system.strain_factors()):
        eps = bridge_strain(s[f"gauge/{i}"].samples, g.gauge_factor, g.excitation)
        residual = np.sqrt(np.mean((eps - factor * u) ** 2))
        assert residual == pytest.approx(4 * g.noise / (g.gauge_factor * g.excitation), rel=0.1)
    assert np.max(np.abs(u)) > 1e-5  # the beam moved (tens of microns)


@pytest.mark.integration
@pytest.mark.parametrize("plant", ["native", pytest.param("fmu", marks=pytest.mark.slow)])
def test_beam_response_equals_direct_solver_run(tmp_path, plant):
    """The logged modal displacement equals Solver.run with a HarmonicDrive of the same
    levels (the ideal chain makes the force an exact sine).

    First level: the native plant holds the force linear between the 40 kHz samples, a
    relative force error (omega dt)^2 / 12 = 1.4e-4 (measured 1.5e-4; 3.6e-5 at 80 kHz:
    second order), so 3e-4; the FMU holds the interval's mean force, the same order. After the level change: the log's force ramps from one level to the
    next over the sample interval before the change where the reference jumps, an
    impulse of order dF dt / 2 whose transient is first order in dt (measured 8.9e-4 at
    40 kHz, 4.8e-4 at 80 kHz), so 1.5e-3 of the peak displacement."""
    scene = _scene(IDEAL_SCENE, **{'kind = "native"': f'kind = "{plant}"'})
    out = tmp_path / "ideal.mcap"
    result = run_scene(scene, out, RunOptions(pacing=Pacing.FAST))
    assert result.complete and result.gaps == 0
    s = read_signals(out, scene.rig.prefix)
    assert set(s) == {"generator/command", "beam/displacement"}  # absent parts cost nothing
    attachments = set(read_attachments(out))
    assert attachments == ({"ideal.toml", "modelDescription.xml"} if plant == "fmu" else {"ideal.toml"})
    oscillator, system = plant_model(scene.plant)
    fs = scene.daq.sample_rate
    sub = substeps_per_sample(scene.plant, fs)
    solver = Solver(oscillator, SolverOptions(step=1.0 / fs / sub, tolerance=scene.plant.tolerance))
    state = solver.initial_state()
    reference = [np.zeros(1)]
    omega = 2 * np.pi * scene.program.frequency
    n_level = round(0.1 * fs)
    for k, amplitude in enumerate(scene.program.amplitudes):
        steps = n_level - (1 if k == 0 else 0)
        trajectory = solver.run(state, steps * sub * solver.options.step,
                                HarmonicDrive(amplitude * system.drive_factor, omega), record_every=sub)
        reference.append(trajectory.displacement)
        state = trajectory.state
    reference = np.concatenate(reference)
    logged = s["beam/displacement"].samples
    assert logged.size == reference.size
    error = np.abs(logged - reference)
    assert np.max(error[:n_level]) < 3e-4 * np.max(np.abs(reference[:n_level]))
    assert np.max(error) < 1.5e-3 * np.max(np.abs(reference))


@pytest.mark.integration
def test_rig_keeps_the_process_objects_out_of_collections_during_its_run_only(tmp_path):
    """What the process held before the run is frozen (no full collection walks it while the
    nodes run) from start() to close(), and handed back to the collector after."""
    gc.unfreeze()
    held = []  # an object of the process from before the run (a list: the collector tracks it)
    gc.collect()
    rig = Rig(_scene(IDEAL_SCENE, **{'prefix = "test/ideal"': 'prefix = "test/gc"'}), tmp_path / "gc.mcap")
    try:
        rig.start()
        during = gc.get_freeze_count()
        tracked_during = any(o is held for o in gc.get_objects(generation=2))
        result = rig.wait()
    finally:
        rig.close()
    assert result.complete and result.gaps == 0
    assert during > 0 and not tracked_during
    assert gc.get_freeze_count() == 0


@pytest.mark.integration
def test_live_control_changes_the_logged_amplitude(tmp_path):
    scene = _scene(FULL_SCENE, **{"holds = [0.15, 0.15]": "holds = [1.2, 0.3]",
                                  'prefix = "test/full"': 'prefix = "test/live"'})
    out = tmp_path / "live.mcap"
    rig = Rig(scene, out, RunOptions(pacing=Pacing.REALTIME))
    try:
        rig.start()
        deadline = time.monotonic() + 20
        while rig.progress() < 0.3 and time.monotonic() < deadline:
            rig.nodes[0].thread.join(0.05)
        reply = rig.control(amplitude=0.55)
        status = rig.query("test/live/control/beam")
        with pytest.raises(GranbeamError, match="control.amplitude"):
            rig.control(amplitude="loud")
        result = rig.wait()
    finally:
        rig.close()
    assert status["node"] == "beam" and status["state"] == "running"
    assert result.complete and result.gaps == 0
    applied = reply["applied_at_s"]
    assert 0.3 <= applied < 1.0
    s = read_signals(out, scene.rig.prefix)
    assert {"start": round(applied * 20000), "amplitude": 0.55, "source": "control"}.items() <= \
        [x for x in s["generator/command"].settings if x["source"] == "control"][0].items()
    f = scene.program.frequency
    for name, expected in [("generator/command", 0.55),
                           ("force_sensor/voltage", 0.55 * 10.0 * 0.0225)]:
        sig = s[name]
        window = (sig.time >= applied + 0.02) & (sig.time < 1.2)
        assert _amplitude(sig.time[window], sig.samples[window], f) == pytest.approx(expected, rel=1e-3)
    # the program's next level takes over again; the log keeps the command in float32 (rounding
    # 2^-24 = 6e-8 relative a sample at most, averaged down by the fit), so 1e-7
    sig = s["generator/command"]
    window = sig.time >= 1.2
    assert _amplitude(sig.time[window], sig.samples[window], f) == pytest.approx(0.40, rel=1e-7)


@pytest.mark.integration
def test_slow_recorder_loses_nothing(tmp_path):
    """A recorder spending 20 ms on every message is the bottleneck: the generator is
    held back by its credit window (4 blocks ahead of what is written), so the run takes
    at least messages x 20 ms, nothing queues up beyond the window, and every block arrives.
    Status at 0.1 Hz: over this few-second run each node sends only its forced first and
    last status, which the bound counts; periodic ones at the default 2 Hz could coincide
    with the end-of-stream burst and are not flow controlled."""
    scene = _scene(FULL_SCENE, **{"holds = [0.15, 0.15]": "holds = [0.05, 0.05]",
                                  "block_size = 500": "block_size = 100",
                                  'prefix = "test/full"': 'prefix = "test/slow"\nstatus_rate = 0.1'})
    out = tmp_path / "slow.mcap"
    options = RunOptions(pacing=Pacing.FAST, recorder=RecorderOptions(message_delay=0.02), window=4)
    result = run_scene(scene, out, options)
    data_messages = 11 * (20 + 1)  # 11 channels x (20 blocks + end of stream)
    assert result.complete and result.gaps == 0
    assert result.samples == 11 * 2000
    assert result.recorder["wall_s"] >= data_messages * 0.02
    # window 4 blocks x 11 channels + end-of-stream and status messages
    assert result.recorder["inbox_peak"] <= 4 * 11 + 11 + 8
    assert result.nodes["generator"]["detail"]["credit_wait_s"] > 1.0  # it was held back
    s = read_signals(out, scene.rig.prefix)
    assert all(sig.seqs == list(range(21)) for sig in s.values())


def _realtime_scene_file(tmp_path: Path, prefix: str) -> Path:
    path = tmp_path / "long.toml"
    path.write_text(FULL_SCENE.replace("holds = [0.15, 0.15]", "holds = [3.0, 3.0]")
                    .replace('prefix = "test/full"', f'prefix = "{prefix}"'))
    return path


@pytest.mark.integration
@pytest.mark.slow
@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGKILL])
def test_recorder_process_signals(tmp_path, signum):
    """SIGTERM: the recorder process finishes a readable file with a summary. SIGKILL:
    the file has no summary, and salvage recovers every complete chunk (the recorder
    flushes a chunk at least every second, so about a second is at stake)."""
    scene = load_scene(_realtime_scene_file(tmp_path, f"test/sig{int(signum)}"))
    out = tmp_path / "rec.mcap"
    rig = Rig(scene, out, RunOptions(pacing=Pacing.REALTIME, recorder_process=True, handshake_timeout=10))
    try:
        rig.start()
        deadline = time.monotonic() + 20
        while rig.progress() < 1.6 and time.monotonic() < deadline:
            rig.nodes[0].thread.join(0.05)
        os.kill(rig.recorder_pid, signum)
        rig._process.wait(20)
        rig.stop()
        result = rig.wait()
    finally:
        rig.close()
    assert not result.complete
    if signum == signal.SIGTERM:
        report = info(out)
        assert report["recorder"]["finished_by"] == "stop requested"
        assert report["recorder"]["gaps"] == 0
        assert report["end_s"] >= 1.2  # it recorded the run up to the signal
        return
    with pytest.raises(GranbeamError, match="salvage"):
        info(out)
    fixed = tmp_path / "fixed.mcap"
    salvaged = salvage(out, fixed)
    assert salvaged.messages > 0 and salvaged.chunks >= 1 and salvaged.bad_chunks == 0
    signals = read_signals(fixed, scene.rig.prefix)
    assert len(signals) == 11
    for sig in signals.values():  # whole chunks only: every channel contiguous from block 0
        assert sig.seqs == list(range(len(sig.seqs)))
        assert sig.time[-1] >= 0.5  # 1.6 s had been played: at most about a second lost
    assert "scene" in read_metadata(fixed)


@pytest.mark.integration
@pytest.mark.slow
def test_cli_run_sigterm_finishes_the_file(tmp_path):
    scene_file = _realtime_scene_file(tmp_path, "test/cli")
    out = tmp_path / "cli.mcap"
    process = subprocess.Popen([sys.executable, "-m", "granbeam.analysis.cli", "run", str(scene_file), "--realtime",
                                "--out", str(out), "--json"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                               text=True)
    ready = threading.Event()
    deadline = time.monotonic() + 30
    deadline = time.monotonic() + 60
    while (not out.exists() or out.stat().st_size < 100_000) and time.monotonic() < deadline:
        ready.wait(0.1)  # the file appears when the recorder starts and holds data after its flushes
    ready.wait(1.0)
    process.send_signal(signal.SIGTERM)
    stdout, stderr = process.communicate(timeout=60)
    report = json.loads(stdout.strip().splitlines()[-1])
    assert process.returncode == 1 and not report["complete"], stderr  # cut short: says so
    assert report["interrupted_by"] == "SIGTERM" and "interrupted by SIGTERM" in report["exit_reasons"]
    assert report["gaps"] == 0
    assert 0.5 < report["duration_s"] < 6.0  # ended early, cleanly
    assert set(report) >= {"out", "messages", "samples", "gaps", "duration_s", "realtime_factor"}
    summary = info(out)
    assert summary["recorder"]["finished_by"] == "end of stream"
    assert summary["recorder"]["samples"] == report["samples"]


@pytest.mark.integration
@pytest.mark.slow
def test_default_run_shows_the_route_to_chaos(tmp_path):
    """``granbeam run`` without a scene: the logged beam goes period-1, period-2,
    period-4, then no period up to 8 (the section spreads over a band)."""
    from granbeam.analysis.classify import section_period

    out = tmp_path / "default.mcap"
    completed = subprocess.run([sys.executable, "-m", "granbeam.analysis.cli", "run", "--out", str(out), "--json"],
                               capture_output=True, text=True, timeout=120)
    assert completed.returncode == 0, completed.stderr
    report = json.loads(completed.stdout.strip().splitlines()[-1])
    assert report["out"] == str(out) and report["gaps"] == 0 and report["complete"]
    scene = default_scene()
    signals = read_signals(out, scene.rig.prefix)
    u, command = signals["beam/displacement"], signals["generator/command"]
    saddle = json.loads(read_metadata(out)["parameters"]["plant"])["saddle_amplitude_m"]
    period = 1.0 / scene.program.frequency
    starts = sorted({x["start"] for x in command.settings}) + [u.samples.size]
    labels = []
    for lo, hi in zip(starts[:-1], starts[1:]):
        t0, t1 = u.time[lo], u.time[hi - 1]
        times = np.arange(np.ceil((t0 + t1) / 2 / period) * period, t1, period)
        section = np.interp(times, u.time, u.samples) / saddle
        # 2e-3 of the saddle: the levels are held 0.25-0.8 s, transients have not all died
        labels.append(section_period(section, 1.0, max_period=8, tolerance=2e-3))
    assert labels == [1, 1, 2, 4, None]


@pytest.mark.integration
def test_foxglove_view_serves_decimated_previews(tmp_path):
    foxglove = pytest.importorskip("foxglove")
    from granbeam.shaker_bridge.live import FoxgloveView
    from granbeam.shaker_bridge.zenoh_config import free_port

    scene = _scene(FULL_SCENE, **{"holds = [0.15, 0.15]": "holds = [0.6, 0.4]",
                                  'prefix = "test/full"': 'prefix = "test/fox"'})
    context = foxglove.Context()
    preview = tmp_path / "preview.mcap"
    writer = foxglove.open_mcap(str(preview), context=context)
    rig = Rig(scene, tmp_path / "rig.mcap", RunOptions(pacing=Pacing.REALTIME))
    try:
        rig.start()
        view = FoxgloveView(rig, port=free_port(), preview_rate=1000.0, context=context)
        assert view.url.startswith("ws://127.0.0.1:")
        result = rig.wait()
        view.close()
    finally:
        rig.close()
        writer.close()
    assert result.complete and result.gaps == 0  # the viewer never holds the rig back
    counts, times = {}, {}
    with preview.open("rb") as stream:
        for _, channel, message in make_reader(stream).iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            times.setdefault(channel.topic, []).append(message.log_time)
    # the log's own topics and schemas (one Foxglove layout for both): previews, levels, statuses
    prefix = scene.rig.prefix
    assert {f"{prefix}/preview/gauge/1", f"{prefix}/status/beam", f"{prefix}/events/level"} <= set(counts)
    stride_ns = round(1e9 * 20 / 20000)  # 1000 points per second of a 20 kHz signal
    for topic in (f"{prefix}/preview/gauge/1", f"{prefix}/preview/force_sensor/voltage"):
        t = np.array(times[topic])
        assert np.all(t % stride_ns == 0) and np.all(np.diff(t) > 0)
        assert 300 <= counts[topic] <= 1000  # 1 s of signal, less what passed before the view joined


@pytest.mark.integration
def test_escape_over_the_saddle_is_reported_and_logged(tmp_path):
    """A level far past the chaos window (A = 0.57 > escape at 0.458) sends the beam over
    the saddle: the run reports it, the log holds the motion up to the escape and null after."""
    scene = _scene(IDEAL_SCENE, **{"amplitudes = [1.6767, 3.3533]": "amplitudes = [1.6767, 9.5]",
                                   "holds = [0.1, 0.1]": "holds = [0.1, 0.4]",
                                   'prefix = "test/ideal"': 'prefix = "test/escape"'})
    out = tmp_path / "escape.mcap"
    result = run_scene(scene, out, RunOptions(pacing=Pacing.FAST))
    assert result.escaped and 0.1 < result.t_escape < 0.5
    assert result.complete and result.gaps == 0
    u = read_signals(out, scene.rig.prefix)["beam/displacement"]
    saddle = json.loads(read_metadata(out)["parameters"]["plant"])["saddle_amplitude_m"]
    finite = np.isfinite(u.samples)
    assert np.all(finite[u.time < result.t_escape - 1e-3])
    assert not np.any(finite[u.time > result.t_escape + 1e-3])
    assert np.max(np.abs(u.samples[finite])) > saddle  # it went over


def test_salvage_skips_a_damaged_chunk_and_keeps_the_others(tmp_path):
    """64 bytes of b"x" in the middle of a chunk: zstd refuses the frame (ZstdError before
    any CRC is checked); salvage drops that chunk only, keeping every whole chunk before
    and after it with all their messages."""
    from mcap.records import Chunk as ChunkRecord
    from mcap.records import Message as MessageRecord
    from mcap.stream_reader import StreamReader, breakup_chunk

    from granbeam.shaker_bridge.direct_log import write_direct_log

    log = write_direct_log(_scene(FULL_SCENE), tmp_path / "log.mcap", chunk_size=32 * 1024)
    with open(log, "rb") as stream:
        summary = make_reader(stream).get_summary()
        chunks = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    with open(log, "rb") as stream:
        per_chunk = [sum(isinstance(r, MessageRecord) for r in breakup_chunk(record))
                     for record in StreamReader(stream, emit_chunks=True).records
                     if isinstance(record, ChunkRecord)]
    assert len(chunks) == len(per_chunk) >= 5
    k = len(chunks) // 2
    middle = chunks[k].chunk_start_offset + chunks[k].chunk_length // 2
    data = bytearray(log.read_bytes())
    data[middle:middle + 64] = b"x" * 64
    damaged = tmp_path / "damaged.mcap"
    damaged.write_bytes(bytes(data))
    fixed = tmp_path / "fixed.mcap"
    result = salvage(damaged, fixed)
    assert result.bad_chunks == 1 and result.chunks == len(chunks) - 1
    assert result.messages == sum(per_chunk) - per_chunk[k]
    assert result.stopped_by == "end of file" and result.lost_something  # past the damage, and says so
    with open(fixed, "rb") as stream:  # the salvaged file is a finished, readable MCAP
        kept = sum(1 for _ in make_reader(stream).iter_messages())
    assert kept == result.messages
    assert "scene" in read_metadata(fixed)
