"""Faults of the virtual rig: bad scene values, signals, an unreachable
router, forged and broken messages, a killed generator.

Everything is real: ``granbeam run`` as a process sent real signals, Zenoh sessions on
127.0.0.1 (free ports), a node in a process of its own killed with SIGKILL. Every wait is
bounded.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from granbeam.shaker_bridge import layout
from granbeam.shaker_bridge.mcap_tools import info, read_signals
from granbeam.shaker_bridge.messages import Block, end_of_stream
from granbeam.shaker_bridge.nodes import NodeContext, build_node
from granbeam.shaker_bridge.pacing import Pacing
from granbeam.shaker_bridge.rig import Rig, RunOptions
from granbeam.shaker_bridge.scene import parse_scene
from granbeam.shaker_bridge.zenoh_config import NetworkOptions, free_port, loopback_endpoint, open_session

from test_bridge import FULL_SCENE, IDEAL_SCENE, _scene

CLI = [sys.executable, "-m", "granbeam.analysis.cli"]


def _run_cli(args: list[str], cwd: Path, timeout: float = 60.0) -> subprocess.CompletedProcess:
    return subprocess.run(CLI + args, cwd=cwd, capture_output=True, text=True, timeout=timeout)


# -- bad scene values: one line, exit 2, before any work ---------------------------------------
@pytest.mark.parametrize("old, new, key", [
    ("sample_rate = 20000.0", 'sample_rate = "20000"', "daq.sample_rate"),
    ('prefix = "test/full"', 'prefix = "test/full"\nstatus_rate = "2"', "rig.status_rate"),
    ("force_limit = 45.0", 'force_limit = "45"', "exciter.force_limit"),
    ('prefix = "test/full"', 'prefix = "a//b"', "rig.prefix"),
    ('name = "full"', 'name = "sub/dir"', "scene.name"),
    ('kind = "native"', 'kind = "fmu"\nfmu = "/etc/passwd"', "plant.fmu"),
    ('kind = "native"', 'kind = "fmu"\nfmu = "/etc/passwd.fmu"', "plant.fmu"),
    ("step = 2.5e-6", "step = 1e-9", "plant.step"),  # over 3 s of signal (below)
])
def test_bad_scene_values_exit_2_with_one_line(tmp_path, old, new, key):
    """Each is refused before the rig is built (no cost line, so no plant, node or session was
    made), leaves no log, and says which key."""
    scene = tmp_path / "bad.toml"
    assert old in FULL_SCENE
    scene.write_text(FULL_SCENE.replace(old, new).replace("holds = [0.15, 0.15]", "holds = [1.5, 1.5]"))
    done = _run_cli(["run", str(scene), "--out", str(tmp_path / "x.mcap")], tmp_path)
    assert done.returncode == 2, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and key in lines[0] and "Traceback" not in done.stderr, done.stderr
    assert "plant:" not in done.stderr and "log: up to" not in done.stderr  # refused before the rig
    assert not list(tmp_path.glob("*.mcap"))


def test_plant_step_refusal_says_what_it_would_cost(tmp_path):
    """plant.step = 1e-9 over 60 s at 20 kHz is 6e10 solver steps: refused with the count,
    the hours and the smallest step the rig takes."""
    scene = _scene(FULL_SCENE, **{"holds = [0.15, 0.15]": "holds = [30.0, 30.0]", "step = 2.5e-6": "step = 1e-9"})
    with pytest.raises(Exception) as caught:
        Rig(scene, tmp_path / "x.mcap")
    message = str(caught.value)
    assert "plant.step = 1e-09" in message and "solver steps" in message and " h;" in message
    assert not (tmp_path / "x.mcap").exists()


def test_non_utf8_scene_exit_2(tmp_path):
    scene = tmp_path / "latin1.toml"
    scene.write_bytes(FULL_SCENE.replace('name = "full"', 'name = "caf\xe9"').encode("latin-1"))
    done = _run_cli(["run", str(scene), "--out", str(tmp_path / "x.mcap")], tmp_path)
    assert done.returncode == 2 and len(done.stderr.strip().splitlines()) == 1, done.stderr
    assert "UTF-8" in done.stderr


@pytest.mark.integration
def test_unreachable_router_exits_2_within_seconds(tmp_path):
    """Refused where the options are checked, before the rig is built: no session waited for a
    router that is not there."""
    scene = tmp_path / "s.toml"
    scene.write_text(FULL_SCENE)
    done = _run_cli(["run", str(scene), "--router", "tcp/127.0.0.1:1"], tmp_path)
    assert done.returncode == 2 and "router" in done.stderr, done.stderr
    assert len(done.stderr.strip().splitlines()) == 1
    assert "plant:" not in done.stderr  # refused before the rig was built, not after a session timed out
    assert not list(tmp_path.glob("*.mcap"))  # no unfinished log


# -- signals -----------------------------------------------------------------------------------
def _start_run(tmp_path: Path, scene_text: str) -> tuple[subprocess.Popen, Path]:
    scene = tmp_path / "run.toml"
    scene.write_text(scene_text)
    out = tmp_path / "run.mcap"
    process = subprocess.Popen(CLI + ["run", str(scene), "--realtime", "--out", str(out), "--json"],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path)
    return process, out


def _wait_for_data(out: Path, process: subprocess.Popen, timeout: float = 60.0) -> float:
    """Until the log holds more than its header: 100 kB, a second or two of the full scene's
    11 channels in zstd chunks (the recorder flushes a chunk every second). Returns how long
    the run took to start (until its log file appeared): the machine's load in this run."""
    started = time.monotonic()
    deadline = started + timeout
    appeared = None
    while (not out.exists() or out.stat().st_size < 100_000) and time.monotonic() < deadline \
            and process.poll() is None:
        if appeared is None and out.exists():
            appeared = time.monotonic()
        time.sleep(0.05)
    assert process.poll() is None, process.stderr.read()
    return (appeared or time.monotonic()) - started


def _reaction_allowance(budget: float, start_up: float) -> float:
    """The time a signal may take to end the run: the design's ``budget`` on an idle machine,
    plus this run's own start-up time (interpreter, imports, nodes), which stretches with the
    machine's load by as much as the reaction does: a busy machine is no user-visible fault."""
    return budget + start_up


@pytest.mark.integration
@pytest.mark.slow
def test_two_ctrl_c_leave_at_once_with_a_finished_file(tmp_path):
    """Two SIGINTs 30 ms apart in a real-time run: the run ends with a finished log within
    1 s plus this run's start-up time (the machine's load, measured), the process is gone 2 s
    later, exits non-zero and reports complete = false with less than half the program recorded."""
    process, out = _start_run(tmp_path, FULL_SCENE.replace("holds = [0.15, 0.15]", "holds = [10.0, 10.0]"))
    start_up = _wait_for_data(out, process)
    process.send_signal(signal.SIGINT)
    time.sleep(0.03)
    sent = time.monotonic()
    process.send_signal(signal.SIGINT)
    line = process.stdout.readline()  # the run's JSON: printed once the log is finished
    reported = time.monotonic() - sent
    process.wait(30)
    gone = time.monotonic() - sent
    assert process.returncode == 1
    report = json.loads(line)
    assert report["complete"] is False and report["interrupted_by"] == "SIGINT"
    assert report["duration_s"] < 10.0  # it left: less than half of the 20-s program recorded
    # the design: a finished log within 1 s of the signals, the interpreter's exit about a second more
    assert reported < _reaction_allowance(1.0, start_up), (reported, start_up)
    assert gone < _reaction_allowance(3.0, start_up), (gone, start_up)
    summary = info(out)  # a finished file: summary and metadata readable without salvage
    assert summary["recorder"]["finished_by"] in ("stop requested", "end of stream")
    assert summary["messages"] > 0


@pytest.mark.integration
@pytest.mark.slow
def test_sigterm_interrupts_a_long_block_within_a_second(tmp_path):
    """plant.step = 1e-9 (50000 solver steps a sample: one 1000-sample block takes about 3 s at
    55 ns a step, the fastest machine seen; at 2e-8 it took 0.14 s there and the run ended before
    the signal): SIGTERM while the beam is inside its first block ends the run within 1.5 s of
    the signal (STOP_GRACE_S = 0.5 s, then the plant checks between chunks planned at 0.25 s,
    2 samples), not after the block: the run says it stopped inside the block, and its report
    comes within 1.5 s plus the run's own start-up time (the machine's load, measured)."""
    text = (FULL_SCENE.replace("step = 2.5e-6", "step = 1e-9")
            .replace("block_size = 500", "block_size = 1000")
            .replace("holds = [0.15, 0.15]", "holds = [0.1, 0.1]"))
    process, out = _start_run(tmp_path, text)
    launched = time.monotonic()
    deadline = launched + 60
    while not out.exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    start_up = time.monotonic() - launched
    time.sleep(0.5)
    header = out.stat().st_size  # the recorder's metadata; data follows at its first flush
    while out.stat().st_size < header + 2000 and time.monotonic() < deadline and process.poll() is None:
        time.sleep(0.05)
    time.sleep(0.5)  # the generator's first block is out: the beam is inside it (seconds long)
    assert process.poll() is None
    sent = time.monotonic()
    process.send_signal(signal.SIGTERM)
    line = process.stdout.readline()  # the run's JSON: printed once the log is finished
    reported = time.monotonic() - sent
    process.wait(30)
    report = json.loads(line)
    assert process.returncode == 1 and report["complete"] is False
    # the block was abandoned, not finished: the signal was honoured inside it
    assert any("stopped inside a block" in w for w in report["warnings"]), report["warnings"]
    # STOP_GRACE_S + a chunk + the end on an idle machine, stretched by this run's load
    assert reported < _reaction_allowance(1.5, start_up), (reported, start_up)
    assert info(out)["recorder"]["finished_by"] in ("stop requested", "end of stream")


# -- forged and broken messages from an admitted peer --------------------------------------------
@pytest.mark.integration
def test_forged_messages_are_dropped_and_counted_and_the_stream_completes(tmp_path):
    """A generator and a beam node (no recorder) on loopback, and a third session that
    publishes on the beam's source key: a non-JSON payload, a block whose channel field
    names another channel, a forged end of stream with a wrong seq, one with the right seq
    but the wrong sample index, and a block far ahead. The beam drops each (counted by
    reason), is still running after them, and ends with the genuine end of stream having
    published every genuine sample."""
    scene = _scene(IDEAL_SCENE, **{"holds = [0.1, 0.1]": "holds = [0.6, 0.6]", "test/ideal": "test/forge"})
    specs = {s.name: s for s in layout.nodes(scene)}
    ctx = NodeContext(scene=scene, network=NetworkOptions(auth=False), pacing=Pacing.REALTIME, duration=1.2,
                      peers=("generator", "beam", "observer"))  # the nodes start when it is up
    from granbeam.shaker_bridge.plant import NativePlant

    plant = NativePlant(scene.plant, scene.daq.sample_rate, scene.gauges)
    listen = [loopback_endpoint(free_port()) for _ in range(2)]
    generator = build_node(specs["generator"], ctx, listen[0], [])
    beam = build_node(specs["beam"], ctx, listen[1], [listen[0]], plant=plant)
    key = layout.data_key(scene.rig.prefix, "generator/command")
    received: list[Block] = []
    with generator, beam, open_session(NetworkOptions(auth=False), None, listen) as attacker:
        sub = attacker.declare_subscriber(layout.data_key(scene.rig.prefix, "beam/displacement"),
                                          lambda s: received.append(Block.decode(s.payload.to_bytes())))
        token = attacker.liveliness().declare_token(layout.alive_key(scene.rig.prefix, "observer"))
        forged = attacker.declare_publisher(key)
        deadline = time.monotonic() + 30
        while generator.blocks < 10 and time.monotonic() < deadline:
            time.sleep(0.02)
        seq = generator.blocks
        dt = scene.daq.sample_interval
        forged.put(b"\x00not json")
        forged.put(Block("exciter/force", seq, seq * 1000, dt, "N", np.full(1000, 1e4)).encode())
        forged.put(end_of_stream("generator/command", 10_000, seq * 1000, dt, "V").encode())
        forged.put(end_of_stream("generator/command", seq + 1, 5, dt, "V").encode())
        forged.put(Block("generator/command", seq + 500, 0, dt, "V", np.full(1000, 1e4)).encode())
        time.sleep(0.3)
        assert beam.thread.is_alive() and beam.state == "running"
        assert generator.join(30) and beam.join(30)
        sub.undeclare()
        token.undeclare()
    assert generator.state == beam.state == "finished", (generator.error, beam.error)
    assert set(beam.dropped) == {"undecodable", "channel does not match its key",
                                 "end of stream out of sequence", "block out of sequence"}
    assert beam.dropped["end of stream out of sequence"] == 2
    data = [b for b in received if not b.eos]
    assert [b.seq for b in data] == list(range(len(data))) and len(data) == generator.blocks
    assert sum(b.count for b in data) == round(1.2 * scene.daq.sample_rate)
    forces = np.concatenate([b.samples for b in data])
    assert np.all(np.isfinite(forces)) and np.max(np.abs(forces)) < 1e-3  # no 1e4 N block got in
    assert received[-1].eos and received[-1].seq == generator.blocks


# -- the exciter's watchdog -------------------------------------------------------------------
@pytest.mark.integration
@pytest.mark.slow
def test_watchdog_brings_the_force_to_zero_after_the_generator_is_killed(tmp_path):
    """The generator runs in a process of its own (``python -m granbeam.shaker_bridge.nodes``) and is
    killed with SIGKILL after 0.5 s of real-time signal. The exciter's last force block must
    end at exactly 0 N, reach this test within watchdog_timeout (0.3 s) + one poll + one block
    (+ 0.3 s of scheduling) of the kill, and the exciter's status must say the watchdog tripped. The run then ends
    (the amplifier ends its streams when its source has been gone for 5 s) with a finished
    log and a non-zero verdict."""
    timeout = 0.3
    text = (FULL_SCENE.replace("holds = [0.15, 0.15]", "holds = [5.0, 5.0]")
            .replace("force_limit = 45.0", f"force_limit = 45.0\nwatchdog_timeout = {timeout}")
            .replace('prefix = "test/full"', 'prefix = "test/watchdog"'))
    scene = parse_scene(text, "watchdog.toml")
    scene_file = tmp_path / "watchdog.toml"
    scene_file.write_text(text)
    out = tmp_path / "watchdog.mcap"
    options = RunOptions(pacing=Pacing.REALTIME, external_nodes=("generator",), handshake_timeout=10.0)
    forces: list[tuple[float, Block]] = []
    with Rig(scene, out, options) as rig:
        listener = open_session(rig.options.network, None, list(rig.endpoints))
        listener.declare_subscriber(layout.data_key(scene.rig.prefix, "exciter/force"),
                                    lambda s: forces.append((time.monotonic(), Block.decode(s.payload.to_bytes()))))
        command = [sys.executable, "-m", "granbeam.shaker_bridge.nodes", "--scene", str(scene_file), "--node",
                   "generator", "--duration", "10", "--pacing", "realtime"]
        for endpoint in rig.endpoints:
            command += ["--connect", endpoint]
        generator = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                     env=rig.child_environment("generator"))  # the run's secret, not argv
        try:
            deadline = time.monotonic() + 40
            while (not forces or forces[-1][1].index * scene.daq.sample_interval < 0.5) \
                    and time.monotonic() < deadline:
                time.sleep(0.01)
            assert forces, generator.stderr.read() if generator.poll() is not None else "no force"
            generator.kill()
            killed = time.monotonic()
            generator.wait(10)
        finally:
            if generator.poll() is None:
                generator.kill()
        deadline = time.monotonic() + 10

        def first_zero() -> int | None:
            return next((k for k, (_, b) in enumerate(forces) if b.count and b.samples[-1] == 0.0), None)

        while first_zero() is None and time.monotonic() < deadline:
            time.sleep(0.01)
        k = first_zero()
        arrived, last = forces[k]
        exciter = next(n for n in rig.nodes if n.name == "exciter")
        result = rig.wait()
        listener.close()
    block_s = scene.daq.block_size * scene.daq.sample_interval
    assert last.samples[-1] == 0.0 and abs(forces[k - 1][1].samples[-1]) > 0.1  # ramped from a real force
    assert all(np.all(b.samples == 0.0) for _, b in forces[k + 1:])  # and off from then on
    # timeout + one poll + one block, plus the lateness the force blocks showed in this run
    # before the kill (arrival against the real-time schedule of their sample index): the
    # machine's scheduling delay measured, not guessed
    before = [(t, b) for t, b in forces[:k] if t < killed]
    schedule = [t - b.index * scene.daq.sample_interval for t, b in before]
    lateness = max(schedule) - min(schedule) if schedule else 0.0
    assert arrived - killed <= timeout + 0.2 + block_s + lateness + 0.1, (arrived - killed, lateness)
    watchdog = exciter.status()["detail"]["watchdog"]
    assert watchdog["tripped"] and watchdog["silent_s"] >= timeout
    assert any("watchdog" in w for w in result.warnings)
    assert result.exit_reasons  # a killed generator is not a clean run
    s = read_signals(out, scene.rig.prefix)  # the log is finished and readable
    assert s["exciter/force"].samples[-1] == 0.0


@pytest.mark.integration
def test_a_process_that_leaves_its_sessions_open_still_exits():
    """zenoh serves callbacks on threads the interpreter joins at exit, which end only with
    their session: a process whose error path left sessions with a callback subscriber, a
    liveliness subscriber and a queryable open exits with its own status instead of hanging."""
    script = textwrap.dedent("""
        import time
        from granbeam.shaker_bridge.zenoh_config import NetworkOptions, free_port, loopback_endpoint, open_session
        endpoint = loopback_endpoint(free_port())
        listening = open_session(NetworkOptions(auth=False), endpoint, [])
        dialling = open_session(NetworkOptions(auth=False), None, [endpoint])
        token = listening.liveliness().declare_token("leak/alive/a")
        seen = dialling.liveliness().declare_subscriber("leak/alive/*", lambda sample: None, history=True)
        data = dialling.declare_subscriber("leak/**", lambda sample: None)
        answers = listening.declare_queryable("leak/q", lambda query: None)
        dialling.put("leak/x", b"1")
        time.sleep(0.3)
        raise SystemExit(3)
    """)
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, timeout=120)  # the guard against a hang
    assert done.returncode == 3, done.stderr.decode()  # its own status: it exited, not the timeout


def test_exit_reasons_name_every_fault():
    """The rule of ``granbeam run``'s exit status (rig.RunResult.exit_reasons): clean only with
    a complete log, no gaps, nothing dropped or counted out of order, no signal, no error."""
    from granbeam.shaker_bridge.rig import RunResult

    clean = dict(out="x.mcap", messages=10, samples=100, gaps=0, duration_s=1.0, wall_s=1.0,
                 realtime_factor=1.0, overruns=0, max_lateness_s=0.0, complete=True, escaped=False,
                 t_escape=None, warnings=[], errors=[], nodes={}, recorder={"complete": True})
    assert RunResult(**clean).exit_reasons == []
    faults = {"gaps": ({"gaps": 3}, "3 samples missing in gaps"),
              "signal": ({"interrupted_by": "SIGTERM", "complete": False}, "interrupted by SIGTERM"),
              "log": ({"recorder": {"complete": False}}, "end of stream"),
              "recorder": ({"recorder": {"complete": True, "out_of_order": 2}}, "2 messages out of order"),
              "node": ({"dropped": {"beam": {"undecodable": 2, "block out of sequence": 1}}},
                       "beam dropped 3 messages"),
              "error": ({"errors": ["beam: failed"]}, "1 error(s)")}
    for name, (change, expected) in faults.items():
        reasons = RunResult(**(clean | change)).exit_reasons
        assert len(reasons) == 1 and expected in reasons[0], (name, reasons)
        assert RunResult(**(clean | change)).as_dict()["exit_reasons"] == reasons


@pytest.mark.integration
def test_end_of_stream_questions_go_out_together_and_a_bad_answer_is_dropped(tmp_path):
    """The beam node asks the recorder to confirm each of its outputs. A session that stands in
    for the recorder answers only once it holds every question, so one question after another
    would never get its answers: the node must ask them together. Its answer to the first
    channel is not a JSON object: dropped, counted, and that channel reported unconfirmed; the
    others are confirmed, all within one handshake timeout."""
    scene = _scene(FULL_SCENE, **{"test/full": "test/eos"})
    spec = next(s for s in layout.nodes(scene) if s.name == "beam")
    assert len(spec.outputs) >= 2
    from granbeam.shaker_bridge.plant import NativePlant

    ctx = NodeContext(scene=scene, network=NetworkOptions(auth=False), pacing=Pacing.FAST, duration=0.1,
                      peers=("beam", layout.RECORDER), handshake_timeout=20.0)
    listen = loopback_endpoint(free_port())
    questions: dict[str, object] = {}
    all_asked = threading.Event()

    def on_query(query):
        questions[json.loads(query.payload.to_bytes())["channel"]] = query  # kept: answered below
        if set(questions) == set(spec.outputs):
            all_asked.set()

    beam = build_node(spec, ctx, listen, [], plant=NativePlant(scene.plant, scene.daq.sample_rate, scene.gauges))
    with open_session(NetworkOptions(auth=False), None, [listen]) as recorder:
        queryable = recorder.declare_queryable(layout.eos_key(scene.rig.prefix), on_query)
        token = recorder.liveliness().declare_token(layout.alive_key(scene.rig.prefix, layout.RECORDER))
        beam.open()
        try:
            deadline = time.monotonic() + 20
            while not beam.alive(layout.RECORDER) and time.monotonic() < deadline:
                time.sleep(0.01)
            asking = threading.Thread(target=beam._confirm_streams)
            asking.start()
            assert all_asked.wait(10.0), f"questions seen: {sorted(questions)} of {spec.outputs}"
            first, *rest = spec.outputs
            questions[first].reply(questions[first].key_expr, b"[1, 2]")
            for channel in rest:
                questions[channel].reply(questions[channel].key_expr, json.dumps({"channel": channel, "complete": True}))
            for query in questions.values():
                query.drop()
            asking.join(ctx.handshake_timeout)
            assert not asking.is_alive()  # done within one handshake timeout: it did not wait one out
        finally:
            beam._close_session()
            queryable.undeclare()
            token.undeclare()
    assert beam.dropped == {"bad recorder reply": 1}
    unconfirmed = [w for w in beam.warnings if "did not confirm" in w]
    assert unconfirmed == [f"recorder did not confirm {first}"], beam.warnings
