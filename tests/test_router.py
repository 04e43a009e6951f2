"""A rig spread over processes through a real zenoh router.

The router is a zenoh session in router mode in its own process
(``python -m granbeam.shaker_bridge.router``: mutual TLS, the lab's passwords, access
control from the scene) on 127.0.0.1; the rig's nodes run in two
``granbeam run --router`` processes.
"""

from __future__ import annotations

import json
import queue
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from granbeam.shaker_bridge import layout
from granbeam.shaker_bridge.mcap_tools import read_signals
from granbeam.shaker_bridge.rig import RunOptions, run_scene
from granbeam.shaker_bridge.scene import load_scene
from granbeam.shaker_bridge.security import CA_FILE, Credentials, Keyring, cert_file, key_file, make_lab
from granbeam.shaker_bridge.zenoh_config import NetworkOptions, free_port, open_session

ROOT = Path(__file__).resolve().parents[1]
PREFIX = "test/routed"
READY_S = 120.0  # the router process imports the package (numba, scipy) on a loaded machine
RUN_S = 300.0

pytestmark = pytest.mark.integration


def _scene_file(directory: Path) -> Path:
    text = (ROOT / "scenes" / "bench-20k.toml").read_text() + f'\n[rig]\nprefix = "{PREFIX}"\n'
    path = directory / "routed.toml"
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    directory = tmp_path_factory.mktemp("lab") / "lab"
    make_lab(directory)
    return directory


@pytest.fixture(scope="module")
def router(lab, tmp_path_factory):
    """(endpoint, scene file) of a router process serving the routed scene."""
    scene_file = _scene_file(tmp_path_factory.mktemp("scene"))
    for attempt in range(3):  # another job may take the free port before the router binds it
        endpoint = f"tls/127.0.0.1:{free_port()}"
        process = subprocess.Popen([sys.executable, "-m", "granbeam.shaker_bridge.router", "--scene", str(scene_file),
                                    "--listen", endpoint, "--tls", str(lab), "--timeout", "1800"],
                                   stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        lines: queue.Queue = queue.Queue()
        threading.Thread(target=lambda: lines.put(process.stdout.readline()), daemon=True).start()
        try:
            line = lines.get(timeout=READY_S)
        except queue.Empty:
            line = ""
        if line.startswith("{"):
            break
        process.kill()
        error = process.stderr.read()[-2000:]
        if "Address already in use" not in error or attempt == 2:
            pytest.fail(f"router did not start: {error}")
    assert json.loads(line)["ready"] is True
    yield endpoint, scene_file
    process.terminate()
    try:
        process.wait(30)
    except subprocess.TimeoutExpired:
        process.kill()


def _granbeam(*args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "granbeam.analysis.cli", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def test_rig_split_over_two_processes_through_the_router_loses_nothing(router, lab, tmp_path):
    """Generator, amplifier and recorder in one ``granbeam run``, exciter, force sensor,
    beam and gauges in another, all through the TLS router: both exit 0, every channel
    is complete without gaps, and every sample equals a run of peers in one process."""
    endpoint, scene_file = router
    duration = 1.0
    out = tmp_path / "routed.mcap"
    common = [str(scene_file), "--router", endpoint, "--tls", str(lab), "--duration", repr(duration), "--json"]
    upstream = _granbeam("run", *common, "--nodes", "generator,amplifier", "--out", str(out))
    downstream = _granbeam("run", *common, "--nodes", "exciter,force_sensor,beam,gauges", "--no-record",
                           "--out", str(tmp_path / "unused.mcap"))
    reports = []
    for process in (upstream, downstream):
        stdout, stderr = process.communicate(timeout=RUN_S)
        assert process.returncode == 0, (stdout[-2000:], stderr[-2000:])
        reports.append(json.loads(stdout.strip().splitlines()[-1]))
    recorded, remote = reports
    assert not remote["errors"] and remote["recorder"]["recorded_by"] == "another process"
    assert recorded["complete"] and recorded["gaps"] == 0 and not recorded["errors"]
    assert not (tmp_path / "unused.mcap").exists()
    scene = load_scene(scene_file)
    n = round(duration * scene.daq.sample_rate)
    reference = run_scene(scene, tmp_path / "peers.mcap", RunOptions(duration=duration))
    assert reference.complete and reference.gaps == 0
    routed, peers = read_signals(out, PREFIX), read_signals(tmp_path / "peers.mcap", PREFIX)
    assert set(routed) == set(peers) == {c.name for c in layout.channels(scene)}
    for name in peers:
        assert routed[name].samples.size == n, name
        assert list(routed[name].seqs) == list(peers[name].seqs), name
        assert np.array_equal(routed[name].samples, peers[name].samples), name  # bit for bit


def _open(endpoint: str, credentials: Credentials) -> zenoh.Session:
    return open_session(NetworkOptions(router=endpoint, tls_dir=credentials.tls_dir).as_identity(credentials))


def test_peer_without_a_valid_certificate_or_password_is_refused(router, lab, tmp_path):
    endpoint, _ = router
    keyring = Keyring.from_lab(lab)
    beam = keyring.credentials("beam")
    foreign = tmp_path / "foreign"
    make_lab(foreign, identities=("beam",))  # another CA's certificate for the same name
    forged = tmp_path / "forged"
    forged.mkdir(mode=0o700)
    shutil.copy(lab / CA_FILE, forged / CA_FILE)  # trusts the real router, presents the foreign cert
    shutil.copy(cert_file(foreign, "beam"), cert_file(forged, "beam"))
    shutil.copy(key_file(foreign, "beam"), key_file(forged, "beam"))
    cases = {"foreign certificate": Credentials("beam", beam.password, None, forged),
             "wrong password": Credentials("beam", "x" * 32, None, lab),
             "other identity's password": Credentials("beam", keyring.credentials("exciter").password, None, lab)}
    for case, credentials in cases.items():
        with pytest.raises(zenoh.ZError, match="Unable to connect"):
            _open(endpoint, credentials).close()
            pytest.fail(f"{case}: admitted")
    # no client certificate at all (plain TLS client, the lab's password)
    config = zenoh.Config()
    config.insert_json5("mode", '"client"')
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("connect/endpoints", json.dumps([endpoint]))
    config.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(str(lab / CA_FILE)))
    config.insert_json5("transport/auth/usrpwd/user", '"beam"')
    config.insert_json5("transport/auth/usrpwd/password", json.dumps(beam.password))
    with pytest.raises(zenoh.ZError, match="Unable to connect"):
        zenoh.open(config).close()
    _open(endpoint, beam).close()  # the real credentials are admitted


def test_admitted_identity_cannot_use_another_nodes_keys(router, lab):
    """The gauges' valid certificate and password: publishing on the exciter's force,
    querying the generator's control or answering for it are all dropped by the router;
    the owners' own messages pass."""
    endpoint, _ = router
    keyring = Keyring.from_lab(lab)
    sessions = {name: _open(endpoint, keyring.credentials(name))
                for name in ("beam", "exciter", "gauges", "generator", "operator")}
    force_key = f"{PREFIX}/data/exciter/force"
    control_key = f"{PREFIX}/control/generator"
    try:
        received: queue.Queue = queue.Queue()
        sub = sessions["beam"].declare_subscriber(force_key, lambda s: received.put(s.payload.to_bytes()))
        real = sessions["generator"].declare_queryable(control_key, lambda q: q.reply(control_key, b"real"))
        fake = sessions["gauges"].declare_queryable(control_key, lambda q: q.reply(control_key, b"fake"))
        time.sleep(0.5)  # declarations reach the router
        sessions["gauges"].put(force_key, b"forged by gauges")
        sessions["exciter"].put(force_key, b"from the exciter")
        first = received.get(timeout=10.0)
        sessions["gauges"].put(force_key, b"forged again")
        sessions["exciter"].put(force_key, b"end")
        second = received.get(timeout=10.0)
        extra = [] if received.empty() else [received.get_nowait()]
        by_gauges = [r for r in sessions["gauges"].get(control_key, payload=b'{"amplitude": 10}', timeout=2.0,
                                                       allowed_destination=zenoh.Locality.REMOTE)]
        by_operator = [r.ok.payload.to_bytes() for r in sessions["operator"].get(control_key, timeout=5.0)
                       if r.ok is not None]
        sub.undeclare(), real.undeclare(), fake.undeclare()
    finally:
        for session in sessions.values():
            session.close()
    assert (first, second, extra) == (b"from the exciter", b"end", [])
    assert by_gauges == []
    assert by_operator == [b"real"]


def _validator(definition: str):
    jsonschema = pytest.importorskip("jsonschema")
    schema = json.loads((ROOT / "docs" / "wire" / "granbeam-wire-1.schema.json").read_text())
    return jsonschema.Draft202012Validator({"$ref": f"#/$defs/{definition}", "$defs": schema["$defs"]})


def test_force_sensor_replaced_by_a_process_written_from_the_contract(router, lab, tmp_path):
    """The force sensor is tests/contract_force_sensor.py (zenoh and numpy only, written from
    docs/wire-contract.md), joining through the router with its own certificate; every other
    node runs in a ``granbeam run`` process. The log holds the same samples, bit for bit, as a
    run of the package's own nodes, and every message in it fits the contract's schemas."""
    from mcap.reader import make_reader

    endpoint, routed_file = router
    duration = 1.0
    # the same layout and prefix as the router's scene; a noiseless sensor, so that any
    # implementation of v = S F gives the same numbers
    scene_file = tmp_path / "contract.toml"
    scene_file.write_text(routed_file.read_text().replace("noise = 1e-4", "noise = 0.0"))
    scene = load_scene(scene_file)
    assert scene.force_sensor.noise == 0.0
    out = tmp_path / "contract.mcap"
    rig = _granbeam("run", str(scene_file), "--router", endpoint, "--tls", str(lab), "--duration", repr(duration),
                    "--nodes", "generator,amplifier,exciter,beam,gauges", "--out", str(out), "--json")
    sensor_config = {"router": endpoint, "lab": str(lab), "prefix": PREFIX, "source": layout.force_channel(scene),
                     "sensitivity": scene.force_sensor.sensitivity, "timeout": RUN_S}
    sensor = subprocess.Popen([sys.executable, str(ROOT / "tests" / "contract_force_sensor.py"),
                               json.dumps(sensor_config)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    stdout, stderr = rig.communicate(timeout=RUN_S)
    assert rig.returncode == 0, (stdout[-2000:], stderr[-2000:])
    report = json.loads(stdout.strip().splitlines()[-1])
    sensor_out, sensor_err = sensor.communicate(timeout=RUN_S)
    assert sensor.returncode == 0, sensor_err[-2000:]
    sensor_report = json.loads(sensor_out.strip().splitlines()[-1])
    assert sensor_report == {"blocks": round(duration * scene.daq.sample_rate / scene.daq.block_size),
                             "confirmed": True, "warnings": []}
    assert report["complete"] and report["gaps"] == 0 and not report["errors"]
    reference = run_scene(scene, tmp_path / "package.mcap", RunOptions(duration=duration))
    assert reference.complete
    replaced, package = read_signals(out, PREFIX), read_signals(tmp_path / "package.mcap", PREFIX)
    assert set(replaced) == set(package) == {c.name for c in layout.channels(scene)}
    for name in package:
        assert list(replaced[name].seqs) == list(package[name].seqs), name
        assert np.array_equal(replaced[name].samples, package[name].samples), name
    # statuses are JSON (NodeStatus); blocks are the contract's protobuf SampleBlock, decoded with
    # the contract's own schema file and consistent with their channel and the DAQ clock
    from contract_force_sensor import SampleBlock

    statuses = _validator("NodeStatus")
    seen = set()
    with open(out, "rb") as stream:
        for _, channel, message in make_reader(stream).iter_messages():
            seen.add(channel.topic)
            if "/status/" in channel.topic:
                statuses.validate(json.loads(message.data))
            elif "/data/" in channel.topic:
                block = SampleBlock.FromString(message.data)
                assert channel.topic == f"{PREFIX}/data/{block.channel}"
                assert block.dt == pytest.approx(1.0 / scene.daq.sample_rate, rel=1e-12)
                assert block.eos or block.count == scene.daq.block_size
    assert f"{PREFIX}/status/force_sensor" in seen and f"{PREFIX}/data/force_sensor/voltage" in seen
