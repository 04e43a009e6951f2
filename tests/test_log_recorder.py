"""The recorder as a receiver that trusts nothing, a file that survives a full disk and a
dead parent, and log names that never collide.

The producer here is a plain Zenoh session publishing blocks by the wire contract
(``messages.Block`` protobuf on ``P/data/<channel>``), not the rig's nodes, so what is
tested is the recorder alone: what it records, drops and counts."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from granbeam.shaker_bridge import layout
from granbeam.shaker_bridge.mcap_tools import info
from granbeam.shaker_bridge.messages import Block, end_of_stream
from granbeam.shaker_bridge.pacing import Pacing
from granbeam.shaker_bridge.recorder import Recorder, RecorderOptions
from granbeam.shaker_bridge.rig_log import read_run, salvage
from granbeam.shaker_bridge.scene import parse_scene
from granbeam.shaker_bridge.zenoh_config import NetworkOptions, free_port, loopback_endpoint, open_session
from scene_text import route_scene

ROOT = Path(__file__).parents[1]
SCENE = route_scene("recorded", [0.5], [0.1], """
[daq]
sample_rate = 10000.0
block_size = 100
[rig]
prefix = "test/recorder"
""")
CHANNELS = (("generator/command", "V"), ("beam/displacement", "m"))


class Producer:
    """A Zenoh session publishing on the rig's keys, connected to the recorder."""

    def __init__(self, prefix: str, endpoint: str) -> None:
        self.prefix = prefix
        self.session = open_session(NetworkOptions(auth=False), None, [endpoint])
        deadline = time.monotonic() + 20
        while not list(r for r in self.session.liveliness().get(layout.alive_key(prefix, layout.RECORDER),
                                                                 timeout=1.0) if r.ok is not None):
            assert time.monotonic() < deadline, "recorder token not seen"
        self.progress: list[int] = []
        self._sub = self.session.declare_subscriber(
            layout.progress_key(prefix), lambda s: self.progress.append(json.loads(s.payload.to_bytes())["next_seq"]))

    def put(self, channel: str, payload: bytes) -> None:
        self.session.put(f"{self.prefix}/data/{channel}", payload)

    def status(self, node: str, state: str, virtual_time: float) -> None:
        self.session.put(layout.status_key(self.prefix, node),
                         json.dumps({"node": node, "seq": 0, "state": state, "virtual_time": virtual_time,
                                     "blocks": 0, "detail": {"clipped": 7}}))

    def eos_confirmed(self, channel: str) -> bool:
        for reply in self.session.get(layout.eos_key(self.prefix), payload=json.dumps({"channel": channel}),
                                      timeout=10.0):
            if reply.ok is not None:
                return json.loads(reply.ok.payload.to_bytes())["complete"]
        return False

    def close(self) -> None:
        self.session.close()


@pytest.fixture()
def recording(tmp_path):
    scene = parse_scene(SCENE)
    endpoint = loopback_endpoint(free_port())
    out = tmp_path / "run.mcap"
    recorder = Recorder(scene, out, NetworkOptions(auth=False), endpoint, [], Pacing.FAST, 0.1,
                        RecorderOptions(flush_interval=0.05, timeout=60.0))
    with recorder:
        producer = Producer(scene.rig.prefix, endpoint)
        try:
            yield scene, recorder, producer, out
        finally:
            producer.close()


def _block(channel: str, unit: str, seq: int, samples: np.ndarray) -> Block:
    return Block(channel, seq, seq * 100, 1e-4, unit, samples)


@pytest.mark.integration
def test_recorder_drops_and_counts_what_its_producers_did_not_send(recording):
    """Garbage, an unexpected channel, a block whose index contradicts its seq, a duplicate
    and a forged end of stream (contradicted by the producer's next block) are dropped and
    counted by reason, noted once each; the unexpected channel never holds the credit back;
    the thread survives; every real block is in the file, and the nodes' final statuses too."""
    scene, recorder, producer, out = recording
    rng = np.random.default_rng(5)
    sent = {name: [] for name, _ in CHANNELS}
    for seq in range(10):
        for name, unit in CHANNELS:
            samples = rng.normal(size=100)
            sent[name].append(samples)
            producer.put(name, _block(name, unit, seq, samples).encode())
        if seq == 2:
            producer.put("generator/command", b"\xff\xfe garbage")
            producer.put("x", json.dumps({"channel": "x", "seq": 0}).encode())
            producer.put("bogus/channel", _block("bogus/channel", "V", 0, np.ones(100)).encode())
            producer.put("beam/displacement", Block("beam/displacement", 3, 12345, 1e-4, "m", np.ones(100)).encode())
            producer.put("generator/command", _block("generator/command", "V", 1, np.ones(100)).encode())
            producer.put("generator/command", end_of_stream("generator/command", 3, 300, 1e-4, "").encode())
    for name, _ in CHANNELS:
        producer.put(name, end_of_stream(name, 10, 1000, 1e-4, "").encode())
    for name, _ in CHANNELS:
        assert producer.eos_confirmed(name)
    producer.status("beam", "finished", 0.1)
    producer.status("generator", "finished", 0.1)
    result = recorder.wait(20.0)
    assert result is not None and result.complete and result.gaps == 0
    assert result.dropped == {"undecodable": 2, "unexpected_channel": 1, "mismatched_channel": 0,
                              "inconsistent": 1, "duplicate": 1, "withdrawn_eos": 1, "bad_status": 0, "error": 0}
    assert len(result.drop_notes) == 5 and not result.ok
    assert any("dropped" in line for line in result.why)
    assert max(producer.progress) == 11  # all ten blocks and the end of stream, both channels
    run = read_run(out)
    assert set(run.channels) == {name for name, _ in CHANNELS}
    for name, _ in CHANNELS:  # the producers' float64, rounded to the log's fixed point by the recorder
        step = float(run.channels[name].metadata["adc_scale"])
        np.testing.assert_array_equal(run.channels[name].samples, np.rint(np.concatenate(sent[name]) / step) * step)
    assert {(s["node"], s["state"]) for s in run.statuses} == {("beam", "finished"), ("generator", "finished")}
    assert result.final_statuses == ["beam", "generator"]
    recorded = info(out)["recorder"]
    assert recorded["dropped"]["inconsistent"] == 1 and recorded["drop_notes"] == result.drop_notes


@pytest.fixture()
def tiny_disk(tmp_path):
    """A real 160 KiB file system (tmpfs), mounted for the test; skipped where mount is not allowed."""
    mount = tmp_path / "disk"
    mount.mkdir()
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=160k", "tmpfs", str(mount)], capture_output=True)
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {done.stderr.decode().strip()}")
    try:
        yield mount
    finally:
        subprocess.run(["umount", "-l", str(mount)], check=False)


@pytest.mark.integration
def test_a_full_disk_is_reported_at_once_and_the_file_salvages(tiny_disk, tmp_path):
    """Blocks of incompressible samples until the 160 KiB file system is full: the recorder
    stops within a second of the failed write, says 'disk full' with the OS's reason, drops
    its liveliness token (so no producer waits for its credit), and the chunks written
    before the failure salvage."""
    scene = parse_scene(SCENE.replace("holds = [0.1]", "holds = [100.0]"))
    endpoint = loopback_endpoint(free_port())
    out = tiny_disk / "full.mcap"
    recorder = Recorder(scene, out, NetworkOptions(auth=False), endpoint, [], Pacing.FAST, 100.0,
                        RecorderOptions(flush_interval=0.01, chunk_size=8 * 1024, timeout=60.0))
    with recorder:
        producer = Producer(scene.rig.prefix, endpoint)
        try:
            token_dropped = threading.Event()
            producer.session.liveliness().declare_subscriber(
                layout.alive_key(scene.rig.prefix, layout.RECORDER),
                lambda sample: token_dropped.set() if sample.kind == zenoh.SampleKind.DELETE else None)
            rng = np.random.default_rng(1)
            seq = 0
            started = time.monotonic()
            while not recorder.done.is_set() and time.monotonic() - started < 30:
                for name, unit in CHANNELS:
                    producer.put(name, _block(name, unit, seq, rng.normal(size=100)).encode())
                seq += 1
                if seq - max(producer.progress, default=0) > 16:  # the credit window, as the generator keeps it
                    time.sleep(0.01)
            assert recorder.done.wait(1.0)
            result = recorder.result
            # the undeclaration reaches the producer's session asynchronously: a second bounds it
            assert token_dropped.wait(1.0), "the recorder's liveliness token was not dropped"
        finally:
            producer.close()
    assert result.finished_by == "disk full" and "No space left" in result.error
    assert not result.complete and not result.ok
    fixed = tmp_path / "fixed.mcap"
    saved = salvage(out, fixed)
    assert saved.messages > 0 and read_run(fixed).channels["beam/displacement"].samples.size >= 100


@pytest.mark.integration
def test_recorder_process_finishes_its_file_when_its_parent_dies(tmp_path):
    """A parent starts ``python -m granbeam.shaker_bridge.recorder_process`` and is SIGKILLed (as the OOM
    killer would): the orphaned recorder finishes a readable file and exits within 5 s."""
    scene_file = tmp_path / "scene.toml"
    scene_file.write_text(SCENE)
    out = tmp_path / "orphan.mcap"
    parent = subprocess.Popen([sys.executable, "-c", textwrap.dedent(f"""
        import subprocess, sys, time
        child = subprocess.Popen([sys.executable, "-m", "granbeam.shaker_bridge.recorder_process", "--scene", {str(scene_file)!r},
                                  "--out", {str(out)!r}, "--duration", "0.1",
                                  "--listen", "tcp/127.0.0.1:{free_port()}", "--no-auth"], stdout=subprocess.PIPE, text=True)
        print(child.stdout.readline().strip(), flush=True)
        time.sleep(600)
    """)], stdout=subprocess.PIPE, text=True, env=dict(os.environ, PYTHONPATH=str(ROOT)))
    ready = json.loads(parent.stdout.readline())
    assert ready["ready"]
    parent.send_signal(signal.SIGKILL)
    parent.wait(10)
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline:
        try:
            os.kill(ready["pid"], 0)
        except ProcessLookupError:
            break
        time.sleep(0.05)
    else:
        os.kill(ready["pid"], signal.SIGKILL)
        pytest.fail("the orphaned recorder kept running")
    assert info(out)["recorder"]["finished_by"] == "stop requested"


def _run(cwd: Path, *argv: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "granbeam.analysis.cli", "run", *argv, "--json"], cwd=cwd,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=dict(os.environ, PYTHONPATH=str(ROOT)))


@pytest.mark.integration
def test_two_runs_in_one_folder_never_share_a_file(tmp_path):
    scene_file = tmp_path / "scene.toml"
    scene_file.write_text(SCENE.replace('prefix = "test/recorder"', 'prefix = "test/same-second"'))
    runs = [_run(tmp_path, str(scene_file)) for _ in range(2)]
    outs = []
    for run in runs:
        stdout, stderr = run.communicate(timeout=300)
        assert run.returncode == 0, stderr
        outs.append(json.loads(stdout)["out"])
    assert outs[0] != outs[1]
    for out in outs:
        assert read_run(tmp_path / out).channels["beam/displacement"].samples.size == 1000


@pytest.mark.integration
def test_an_existing_log_is_not_overwritten_without_force(tmp_path):
    scene_file = tmp_path / "scene.toml"
    scene_file.write_text(SCENE.replace('prefix = "test/recorder"', 'prefix = "test/force"'))
    out = tmp_path / "kept.mcap"
    out.write_bytes(b"an earlier recording")
    run = _run(tmp_path, str(scene_file), "--out", str(out))
    _, stderr = run.communicate(timeout=300)
    assert run.returncode == 2 and len(stderr.strip().splitlines()) == 1 and "--force" in stderr
    assert out.read_bytes() == b"an earlier recording"
    run = _run(tmp_path, str(scene_file), "--out", str(out), "--force")
    _, stderr = run.communicate(timeout=300)
    assert run.returncode == 0, stderr
    assert read_run(out).version == 2


@pytest.mark.integration
def test_final_statuses_are_in_the_log_so_clipping_shows(tmp_path):
    """0.7 V into a 0.5 A clip: the amplifier's final status (its clip count) arrives after
    the streams end, and the recorder waits for it before finishing the file."""
    from granbeam.analysis.replay import read_log
    from granbeam.shaker_bridge.rig import RunOptions, run_scene

    scene = parse_scene(SCENE.replace("amplitudes = [0.5]", "amplitudes = [0.7]")
                        .replace('prefix = "test/recorder"', 'prefix = "test/clip"')
                        + "[amplifier]\nclip = 0.5\n[exciter]\nforce_constant = 10.0\n")
    out = tmp_path / "clip.mcap"
    result = run_scene(scene, out, RunOptions(pacing=Pacing.FAST))
    assert result.complete
    log = read_log(out)
    final = log.final_status("amplifier")
    assert final["state"] == "finished" and final["detail"]["clipped"] > 0
    assert {s["node"] for s in log.statuses if s["state"] == "finished"} == {n.name for n in layout.nodes(scene)}
