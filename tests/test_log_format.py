"""The rig log format (granbeam.shaker_bridge.rig_log): bytes checked against the protobuf library and
the mcap library (independent readers), codings round-trip, version 1 logs still read."""

from __future__ import annotations

import io
import json
import shutil
import subprocess
from contextlib import redirect_stdout
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from granbeam.analysis.cli import main as granbeam
from granbeam.shaker_bridge.direct_log import write_direct_log
from granbeam.shaker_bridge.mcap_tools import info
from granbeam.shaker_bridge.messages import Block, end_of_stream
from granbeam.shaker_bridge.rig_log import PROFILE, read_run, salvage
from granbeam.shaker_bridge.rig_log.codec import (
    F32,
    Coding,
    DecodeError,
    SampleCoding,
    decode_raw,
    decode_samples,
    decode_varints,
    encode_block,
    encode_varints,
    recode,
    unzigzag,
    zigzag,
)
from granbeam.shaker_bridge.rig_log.preview import TAPS_PER_STEP, Decimator, low_pass_taps
from granbeam.shaker_bridge.rig_log.schemas import message_class
from granbeam.shaker_bridge.scene import parse_scene
from scene_text import route_scene

DATA = Path(__file__).parent / "data"
V1_LOG = DATA / "v1-rig.mcap"
SCHEMAS = Path(__file__).parents[1] / "shaker_bridge" / "rig_log" / "schemas"

SMALL_SCENE = route_scene("small", [0.6707, 0.7379], [0.05, 0.05], """
[daq]
sample_rate = 20000.0
block_size = 500
[amplifier]
bandwidth = 20000.0
clip = 5.0
[exciter]
force_constant = 10.0
force_limit = 45.0
[force_sensor]
[gauges]
""")


def _cli(*argv: str) -> tuple[int, str]:
    out = io.StringIO()
    with redirect_stdout(out):
        try:
            code = granbeam(list(argv))
        except SystemExit as exit_:
            code = exit_.code
    return code, out.getvalue()


@pytest.fixture(scope="module")
def small_log(tmp_path_factory):
    scene = parse_scene(SMALL_SCENE)
    return scene, write_direct_log(scene, tmp_path_factory.mktemp("log") / "small.mcap", chunk_size=16 * 1024)


# ----------------------------------------------------------------------------- the codec


def test_varints_and_zigzag_against_python_integers():
    """Vectorised varints equal the byte-by-byte definition (protobuf encoding spec), 0 .. 2^64-1."""
    rng = np.random.default_rng(3)
    values = np.array([0, 1, 127, 128, 16383, 16384, 2**63, 2**64 - 1] + rng.integers(0, 2**63, 200).tolist(),
                      dtype=np.uint64)
    reference = bytearray()
    for v in values.tolist():
        while v > 0x7F:
            reference.append((v & 0x7F) | 0x80)
            v >>= 7
        reference.append(v)
    assert encode_varints(values) == bytes(reference)
    assert np.array_equal(decode_varints(bytes(reference)), values)
    signed = np.array([0, -1, 1, -2, 2**62, -(2**62), 2**63 - 1, -(2**63)], dtype=np.int64)
    assert zigzag(signed).tolist() == [0, 1, 2, 3, 2**63, 2**63 - 1, 2**64 - 2, 2**64 - 1]
    assert np.array_equal(unzigzag(zigzag(signed)), signed)


def test_count_deltas_kernel_equals_the_vectorised_varints():
    """The encoder's one-pass kernel writes the zigzag varints of the differences, as the
    numpy varints (checked above against the definition) do, up to counts of 2**62."""
    from granbeam.shaker_bridge.rig_log.block_kernels import deltas_to_varints

    rng = np.random.default_rng(4)
    counts = np.concatenate([rng.integers(-2**62, 2**62, 300), rng.integers(-300, 300, 300),
                             [0, -1, 2**62, -(2**62), 5]]).astype(np.int64)
    out = np.empty(10 * counts.size, dtype=np.uint8)
    size = deltas_to_varints(counts, out)
    assert out[:size].tobytes() == encode_varints(zigzag(np.diff(counts, prepend=np.int64(0))))
    assert np.array_equal(np.cumsum(unzigzag(decode_varints(out[:size].tobytes()))), counts)


@pytest.mark.parametrize("coding", [Coding(), F32, Coding(SampleCoding.COUNTS, scale=2.0**-24 * 0.02)])
def test_blocks_decode_with_the_protobuf_library(coding):
    """What the hand-written codec writes is what protobuf itself reads, field by field."""
    step = 2.0**-24 * 0.02
    samples = np.round(np.sin(np.arange(300) * 0.1) * 1e-3 / step) * step
    samples[7] = np.nan
    block = Block("gauge/1", 5, 1500, 5e-5, "V", samples, settings=({"start": 1500, "amplitude": 0.7,
                  "frequency": 260.4, "sweep_rate": 0.0, "source": "control"},), origin_time=12.5, coding=coding)
    payload = block.encode()
    message = message_class("granbeam.rig.SampleBlock").FromString(payload)
    assert (message.channel, message.seq, message.index, message.dt, message.unit, message.count) == \
        ("gauge/1", 5, 1500, 5e-5, "V", 300)
    assert message.settings[0].source == "control" and message.settings[0].start == 1500
    if coding.kind is SampleCoding.COUNTS:
        counts = np.cumsum(np.asarray(message.counts_delta, dtype=np.int64))
        values = message.offset + message.scale * counts.astype(float)
        values[list(message.missing)] = np.nan
        np.testing.assert_array_equal(values, samples)  # exact: the samples are on the ADC grid
    elif coding.kind is SampleCoding.F32:
        np.testing.assert_array_equal(np.asarray(message.f32), samples.astype(np.float32))
    else:
        np.testing.assert_array_equal(np.asarray(message.f64), samples)
    back = Block.decode(payload)
    expected = samples.astype(np.float32).astype(float) if coding.kind is SampleCoding.F32 else samples
    np.testing.assert_array_equal(back.samples, expected)
    assert back.settings == block.settings and back.origin_time == 12.5


def test_counts_off_the_adc_grid_fall_back_to_float64():
    coding = Coding(SampleCoding.COUNTS, scale=1e-6)
    samples = np.array([1e-6, 2.5e-6, 3e-6])
    raw = decode_raw(Block("gauge/0", 0, 0, 1e-3, "V", samples, coding=coding).encode())
    assert raw.kind is SampleCoding.F64
    np.testing.assert_array_equal(decode_samples([raw]), samples)


def test_fixed_point_model_channels_round_to_the_step_and_read_as_counts():
    """A quantising coding rounds model values to the nearest step (at most half a step off,
    NaN kept as missing); generic protobuf readers see plain ADC counts with scale and offset."""
    step = 2.0**-20 * 7.6
    samples = 7.6 * np.sin(np.arange(1000) * 0.082) + 1e-9
    samples[3] = np.nan
    coding = Coding(SampleCoding.COUNTS, scale=step, quantise=True)
    payload = Block("exciter/force", 0, 0, 5e-5, "N", samples, coding=coding).encode()
    raw = decode_raw(payload)
    assert raw.kind is SampleCoding.COUNTS and raw.scale == step
    back = decode_samples([raw])
    good = np.isfinite(samples)
    assert np.isnan(back[3]) and np.all(np.isfinite(back[good]))
    error = np.abs(back[good] - samples[good])
    assert np.max(error) <= 0.5 * step * (1 + 1e-9) and np.max(error) > 0.4 * step  # rounded, not exact
    message = message_class("granbeam.rig.SampleBlock").FromString(payload)
    counts = np.cumsum(np.asarray(message.counts_delta, dtype=np.int64))
    np.testing.assert_array_equal(message.scale * counts[good].astype(float), back[good])
    assert coding.as_metadata()["sample_coding"] == "counts" and "quantised" in coding.as_metadata()


@pytest.mark.parametrize("payload", [b"", b"\xff" * 20, b"\x0a\x50abc", json.dumps({"seq": 1}).encode(),
                                     Block("x", 0, 0, 1.0, "V", np.ones(3)).encode()[:-5]],
                         ids=["empty", "all-ones-bytes", "truncated-field", "json", "cut-block"])
def test_malformed_payloads_raise_decode_errors(payload):
    with pytest.raises((DecodeError, ValueError)):
        decode_raw(payload)


@pytest.mark.parametrize("coding", [Coding(SampleCoding.COUNTS, scale=2.0**-20, offset=0.25, quantise=True),
                                    Coding(SampleCoding.COUNTS, scale=1e-3), F32])
@pytest.mark.parametrize("missing", [True, False])
@pytest.mark.parametrize("with_payload", [True, False])
def test_recoding_gives_what_decoding_its_payload_gives(coding, missing, with_payload):
    """The recorder recodes a float64 block into the log's coding without parsing the result:
    its RawBlock and samples are those decode_raw and decode_samples read from the payload (a
    missing sample, a setting; off-grid samples without quantise fall back to float64). Given
    the original payload (the kernel that keeps the header's bytes), the payload is the one
    ``encode_block`` writes."""
    samples = np.sin(np.arange(500) * 0.07)
    if missing:
        samples[7] = np.nan
    setting = {"start": 0, "amplitude": 0.7, "frequency": 260.4, "sweep_rate": 0.0, "source": "program"}
    block = Block("exciter/force", 2, 1000, 5e-5, "N", samples, settings=(setting,), origin_time=12.5)
    header = block.header()
    original = block.encode(header)
    raw = decode_raw(original)
    payload, recoded, values = recode(raw, coding, original if with_payload else None)
    parsed = decode_raw(payload)
    for mine, theirs in zip(recoded, parsed, strict=True):
        assert (bytes(mine) == bytes(theirs)) if isinstance(mine, memoryview | bytes) else mine == theirs
    np.testing.assert_array_equal(values, decode_samples([parsed]))
    assert payload == encode_block(header, samples, coding)


def test_end_of_stream_round_trip():
    raw = decode_raw(end_of_stream("beam/displacement", 12, 6000, 5e-5, "").encode())
    assert raw.eos and raw.seq == 12 and raw.index == 6000 and raw.count == 0


def test_descriptor_set_is_the_compiled_proto(tmp_path):
    """granbeam_rig.desc is protoc's output for granbeam_rig.proto (regenerated here)."""
    protoc = pytest.importorskip("grpc_tools.protoc")
    out = tmp_path / "rig.desc"
    assert protoc.main(["protoc", f"-I{SCHEMAS}", f"--descriptor_set_out={out}",
                        str(SCHEMAS / "granbeam_rig.proto")]) == 0
    assert out.read_bytes() == (SCHEMAS / "granbeam_rig.desc").read_bytes()


# ----------------------------------------------------------------------------- the file


def test_log_is_read_by_the_mcap_library_and_decodes_with_protobuf(small_log):
    """Another MCAP reader sees every message, the embedded schemas decode every payload."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    scene, path = small_log
    decoded = {}
    with open(path, "rb") as stream:
        reader = make_reader(stream)
        assert reader.get_header().profile == PROFILE
        classes = {}
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            if schema.encoding != "protobuf":
                continue
            if schema.id not in classes:
                pool = descriptor_pool.DescriptorPool()
                for file in descriptor_pb2.FileDescriptorSet.FromString(schema.data).file:
                    pool.Add(file)
                classes[schema.id] = message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))
            decoded.setdefault(channel.topic, []).append(classes[schema.id].FromString(message.data))
    run = read_run(path)
    prefix = scene.rig.prefix
    for name, channel in run.channels.items():
        messages = decoded[f"{prefix}/data/{name}"]
        assert sum(m.count for m in messages) == channel.samples.size
    # previews: about 1 kHz, one value a message, their log times on a uniform grid
    preview = decoded[f"{prefix}/preview/gauge/1"]
    assert len(preview) == pytest.approx(scene.program.duration * 1000, abs=20)
    levels = decoded[f"{prefix}/events/level"]
    assert [m.amplitude for m in levels] == list(scene.program.amplitudes)


@pytest.mark.parametrize("step", [2, 5, 20, 80])
def test_low_pass_taps_are_scipys_firwin_design(step):
    """The previews' filter design equals scipy.signal.firwin with its defaults (Hamming
    window, unit gain at 0 Hz) to rounding: a few ulp of the largest tap."""
    from scipy.signal import firwin

    count, cutoff = 2 * TAPS_PER_STEP * step + 1, 0.8 / step
    taps = low_pass_taps(count, cutoff)
    assert np.max(np.abs(taps - firwin(count, cutoff))) <= 8 * np.finfo(float).eps * np.max(taps)


def test_previews_follow_the_signal_without_aliasing():
    """Decimating 20 kHz to 1 kHz: a 260 Hz sine (pass band) comes through at the preview
    times within the filter's ripple (0.5 %: Hamming-windowed sinc, 161 taps), while a 9.7 kHz sine, which
    would alias to 300 Hz, is attenuated below 1e-3; the block boundaries do not show."""
    fs, n = 20000.0, 20000
    t = np.arange(n) / fs

    def previews(x):
        decimator = Decimator(fs, 1000.0)
        indices, values = [], []
        for start in range(0, n, 700):  # blocks that do not line up with the decimation step
            i, v = decimator.process(start, x[start:start + 700])
            indices.append(i)
            values.append(v)
        indices = np.concatenate(indices)
        assert np.all(indices % decimator.step == 0) and np.all(np.diff(indices) == decimator.step)
        settled = indices > 2 * decimator.delay
        return indices[settled], np.concatenate(values)[settled]

    wanted = np.sin(2 * np.pi * 260.0 * t + 0.3)
    indices, values = previews(wanted)
    assert np.max(np.abs(values - wanted[indices])) < 5e-3
    _, aliased = previews(np.sin(2 * np.pi * 9700.0 * t))
    assert np.max(np.abs(aliased)) < 1e-3


def test_scene_and_replay_parameters_come_from_the_log(small_log):
    scene, path = small_log
    run = read_run(path)
    assert run.version == 2 and run.scene == scene
    assert run.plant["gauge_positions_m"] == list(scene.gauges.positions)
    assert len(run.plant["strain_factors_per_m"]) == 3
    meta = run.channels["gauge/0"].metadata
    assert meta["sample_coding"] == "counts" and float(meta["adc_scale"]) == scene.gauges.adc_step
    # model channels in fixed point (rig_log/channels.py): the beam at 2**-22 of the saddle,
    # the generator at 2**-20 of the program's largest level
    beam = run.channels["beam/displacement"].metadata
    assert beam["sample_coding"] == "counts" and "quantised" in beam
    assert float(beam["adc_scale"]) == pytest.approx(2.0**-22 * run.plant["saddle_amplitude_m"], rel=1e-12)
    command = run.channels["generator/command"].metadata
    assert command["sample_coding"] == "counts"
    assert float(command["adc_scale"]) == pytest.approx(2.0**-20 * max(scene.program.amplitudes), rel=1e-12)


def test_a_v2_log_with_float_channels_still_reads(small_log):
    """tests/data/v2-float.mcap: SMALL_SCENE written by the writer before the model channels
    went to fixed point (float32 and float64 blocks). It reads as it did, and each channel
    equals today's log of the same scene: the ADC counts exactly, the model channels within
    half today's step (plus float32's half ulp, 2**-24 relative, where it was float32)."""
    scene, path = small_log
    old, new = read_run(DATA / "v2-float.mcap"), read_run(path)
    assert old.version == 2 and old.scene == scene and not old.gaps
    kinds = {name: c.metadata["sample_coding"] for name, c in old.channels.items()}
    assert kinds["beam/displacement"] == kinds["exciter/force"] == "f64"
    assert kinds["generator/command"] == kinds["force_sensor/voltage"] == "f32"
    assert set(old.channels) == set(new.channels)
    for name, channel in old.channels.items():
        meta = new.channels[name].metadata
        a, b = channel.samples, new.channels[name].samples
        if "quantised" not in meta:
            np.testing.assert_array_equal(a, b, err_msg=name)
            continue
        ulp = 2.0**-24 * np.abs(a) if kinds[name] == "f32" else 0.0
        assert np.all(np.abs(a - b) <= 0.5 * float(meta["adc_scale"]) * (1 + 1e-9) + ulp), name


def test_existing_file_is_refused_unless_replaced(small_log, tmp_path):
    from granbeam.fmu_model.errors import ParameterError

    scene, path = small_log
    target = tmp_path / "exists.mcap"
    target.write_bytes(b"keep me")
    with pytest.raises(ParameterError, match="does not exist yet"):
        write_direct_log(scene, target, replace=False)
    assert target.read_bytes() == b"keep me"
    write_direct_log(scene, target, replace=True)
    assert read_run(target).version == 2


# ----------------------------------------------------------------------------- v1 logs


def _expected() -> dict:
    return json.loads((DATA / "v1-rig.expected.json").read_text())


# the replay reads the chain's final statuses now, and says why a run that escaped found no chaos
ADDED_SINCE_V1 = {"chain_status", "why_no_chaos"}
ADDED_PER_LEVEL = {"amplifier_clipped_samples", "exciter_limited_samples"}  # clipping shows per level


def _as_recorded(value, recorded) -> bool:
    """``value`` equals ``recorded``: numbers to 1e-12 (absolute below 1), the rest exactly. Values
    read off the log agree to the last digit on one machine, but FFT rounding differs with the
    CPU's vector unit: a gauge phase difference of 0.047 degrees (two phases of ~1e2 degrees
    subtracted) moved by 1.3e-14 degrees on another machine."""
    if isinstance(recorded, float):
        return value == pytest.approx(recorded, rel=1e-12, abs=1e-12)
    if isinstance(recorded, list):
        return (isinstance(value, list) and len(value) == len(recorded)
                and all(_as_recorded(v, r) for v, r in zip(value, recorded)))
    if isinstance(recorded, dict):
        return (isinstance(value, dict) and set(value) == set(recorded)
                and all(_as_recorded(value[k], r) for k, r in recorded.items()))
    return value == recorded


def _same_as_before(report: dict, expected: dict) -> None:
    """Everything the v1 code reported on the fixture is reported the same (``_as_recorded``); the
    only differences are the keys the replay has added since. The Melnikov numbers (closed forms
    of the scene's parameters, not of the log) hold to 1e-14: zeta(q + 1) and Gamma(2 - q) are now
    evaluated by granbeam.analysis.melnikov itself, within 8 ulp of the scipy values recorded."""
    assert set(report) - set(expected) <= ADDED_SINCE_V1 and set(expected) <= set(report)
    for key in expected:
        if key not in ("levels", "melnikov"):
            assert _as_recorded(report[key], expected[key]), (key, report[key], expected[key])
    theory, recorded = report["melnikov"], expected["melnikov"]
    assert set(theory) == set(recorded)
    for key, value in recorded.items():
        assert theory[key] == (pytest.approx(value, rel=1e-14) if isinstance(value, float) else value), key
    for level, old in zip(report["levels"], expected["levels"], strict=True):
        for key, value in old.items():
            assert _as_recorded(level[key], value), (key, level[key], value)
        assert set(level) - set(old) <= ADDED_PER_LEVEL


def test_v1_log_analyses_as_before():
    """analyze on the v1 fixture gives the JSON the v1 code recorded, number for number."""
    code, out = _cli("analyze", str(V1_LOG), "--json")
    assert code == 0
    report = json.loads(out)
    report.pop("file")
    _same_as_before(report, _expected()["analyze"])
    assert report["chain_status"]["amplifier"]["clipped"] == 0


def test_v1_log_info_as_before():
    report = info(V1_LOG)
    report.pop("file")
    assert report == _expected()["info"]


def test_v1_log_salvages_as_before(tmp_path):
    source = tmp_path / "v1.mcap"
    shutil.copy(V1_LOG, source)
    result = salvage(source, tmp_path / "out.mcap").as_dict()
    expected = _expected()["salvage"]
    assert {k: result[k] for k in expected} == expected
    code, out = _cli("analyze", str(tmp_path / "out.mcap"), "--json")
    report = json.loads(out)
    report.pop("file")
    _same_as_before(report, _expected()["analyze"])


def test_v1_log_reads_with_the_fixture_scene():
    run = read_run(V1_LOG)
    assert run.version == 1 and run.scene is not None and run.scene.name == "v1-fixture"
    assert {c.samples.size for c in run.channels.values()} == {3000}
    assert run.channels["gauge/0"].metadata["strain_per_modal_m"] != "nan"  # v1: gauges read U


@pytest.mark.skipif(shutil.which("node") is None, reason="node is not installed")
def test_typescript_mcap_reader_decodes_the_protobuf_blocks(small_log, tmp_path):
    """@mcap/core (the TypeScript reader Foxglove uses) and protobufjs read every block and
    sum the same sample counts (tests/js: npm install on first use, from the npm registry)."""
    scene, path = small_log
    js = Path(__file__).parent / "js"
    if not (js / "node_modules" / "@mcap" / "core").exists():
        done = subprocess.run(["npm", "install", "--no-audit", "--no-fund", "--silent"], cwd=js,
                              capture_output=True, text=True, timeout=300)
        if done.returncode != 0:
            pytest.skip(f"npm install failed: {done.stderr[-300:]}")
    done = subprocess.run(["node", str(js / "read_log.mjs"), str(path)], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr
    counts = json.loads(done.stdout)
    run = read_run(path)
    assert counts["samples"] == {f"{scene.rig.prefix}/data/{n}": c.samples.size for n, c in run.channels.items()}
    assert counts["gauge1_first"] == pytest.approx(run.channels["gauge/1"].samples[:5].tolist(), rel=1e-12)
