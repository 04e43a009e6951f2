"""Only the rig's own peers join it: run secrets, refused intruders, lab certificates.

Real runs, real sessions on 127.0.0.1, and the intruder a separate process that
imports zenoh only (no granbeam code), as a hostile local user's would be.
"""

from __future__ import annotations

import json
import os
import stat
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from granbeam.analysis.cli import main as cli_main
from granbeam.fmu_model.errors import GranbeamError, ParameterError
from granbeam.shaker_bridge import layout
from granbeam.shaker_bridge.mcap_tools import read_signals
from granbeam.shaker_bridge.rig import Rig, RunOptions
from granbeam.shaker_bridge.scene import load_scene
from granbeam.shaker_bridge.security import (CA_FILE, IDENTITIES, PASSWORDS_FILE, ROUTER, Credentials, Keyring,
                                    cert_file, key_file, make_lab, private_directory)
from granbeam.shaker_bridge.zenoh_config import NetworkOptions, open_session, session_config

ROOT = Path(__file__).resolve().parents[1]

# what the hostile local user did, bounded: read everything, query the generator,
# forge force blocks and an end of stream, send garbage, forge a recorder token
INTRUDER = r"""
import json, sys, time, zenoh
cfg = json.loads(sys.argv[1])
p = cfg["prefix"]
c = zenoh.Config()
c.insert_json5("mode", '"peer"')
c.insert_json5("scouting/multicast/enabled", "false")
c.insert_json5("scouting/gossip/enabled", "false")
c.insert_json5("listen/endpoints", "[]")
c.insert_json5("connect/endpoints", json.dumps(cfg["endpoints"]))
if cfg.get("user"):
    c.insert_json5("transport/auth/usrpwd/user", json.dumps(cfg["user"]))
    c.insert_json5("transport/auth/usrpwd/password", json.dumps(cfg["password"]))
s = zenoh.open(c)
seen = {"data": 0, "alive": 0, "replies": 0, "liveliness_replies": 0}
forged_token = p + "/alive/recorder"
def on_data(sample): seen["data"] += 1
def on_alive(sample): seen["alive"] += str(sample.key_expr) != forged_token  # the others' tokens
sub = s.declare_subscriber(p + "/**", on_data, allowed_origin=zenoh.Locality.REMOTE)
alive = s.liveliness().declare_subscriber(p + "/alive/*", on_alive, history=True)
token = s.liveliness().declare_token(forged_token)
forged = {"channel": "exciter/force", "seq": 0, "index": 0, "t0": 0.0, "dt": 5e-05, "count": 1000,
          "unit": "N", "samples": [1e4] * 1000}
end = time.monotonic() + cfg["seconds"]
rounds = 0
while time.monotonic() < end and rounds < 200:
    for seq in range(3):
        s.put(p + "/data/exciter/force", json.dumps(dict(forged, seq=seq)))
    s.put(p + "/data/exciter/force", json.dumps(dict(forged, seq=3, count=0, samples=[], eos=True)))
    s.put(p + "/data/x", b"\x00not json")
    for reply in s.get(p + "/control/generator", payload=json.dumps({"amplitude": 10}), timeout=0.3):
        seen["replies"] += 1
    for reply in s.liveliness().get(p + "/alive/**", timeout=0.3):
        seen["liveliness_replies"] += reply.ok is not None and str(reply.ok.key_expr) != forged_token
    rounds += 1
seen["rounds"] = rounds
seen["peers"] = len(list(s.info.peers_zid()))
s.close()
print(json.dumps(seen))
"""


def _scene(tmp_path: Path, name: str, prefix: str, **replace) -> object:
    text = (ROOT / "scenes" / name).read_text()
    for old, new in replace.items():
        assert old in text
        text = text.replace(old, new)
    text += f'\n[rig]\nprefix = "{prefix}"\n'
    path = tmp_path / name
    path.write_text(text)
    return load_scene(path)


def _mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


def test_run_secret_is_private_and_off_the_command_line(tmp_path):
    """The run's passwords sit in a 0600 dictionary in a 0700 directory; the recorder
    process gets the path of its own 0600 credentials file, and no password appears in
    its command line or environment."""
    scene = _scene(tmp_path, "ideal-chain.toml", "test/secret")
    rig = Rig(scene, tmp_path / "secret.mcap", RunOptions(recorder_process=True))
    try:
        rig.start()
        run_dir = Path(rig._tmp.name)
        passwords = [rig.keyring.credentials(name).password for name in rig.keyring.identities]
        cmdline = Path(f"/proc/{rig.recorder_pid}/cmdline").read_bytes().decode()
        environ = Path(f"/proc/{rig.recorder_pid}/environ").read_bytes().decode()
        result = rig.wait()
        modes = {"dir": _mode(run_dir), "dictionary": _mode(rig.keyring.dictionary),
                 "recorder": _mode(run_dir / "recorder.credentials")}
        handed = json.loads((run_dir / "recorder.credentials").read_text())
    finally:
        rig.close()
    assert result.complete and result.gaps == 0 and not result.errors
    assert modes == {"dir": 0o700, "dictionary": 0o600, "recorder": 0o600}
    assert len(set(passwords)) == len(IDENTITIES) and all(len(p) >= 32 for p in passwords)
    assert not any(p in cmdline or p in environ for p in passwords)
    assert f"GRANBEAM_RIG_CREDENTIALS={run_dir / 'recorder.credentials'}" in environ
    assert handed["identity"] == "recorder"  # the child gets its own identity only
    assert not run_dir.exists()  # the secrets go with the run


def test_session_without_credentials_is_not_opened():
    with pytest.raises(GranbeamError, match="no credentials"):
        session_config(NetworkOptions(), "tcp/127.0.0.1:1", [])
    with pytest.raises(ParameterError, match="--router"):
        Rig(load_scene(ROOT / "scenes" / "ideal-chain.toml"), "x.mcap",
            RunOptions(network=NetworkOptions(router="tcp/127.0.0.1:7447")))
    directory = private_directory()
    try:
        keyring = Keyring.for_run(Path(directory.name))
        credentials = keyring.credentials("beam")
        assert credentials.password not in repr(credentials)
        with pytest.raises(ParameterError, match="password"):
            Credentials("beam", "short")
    finally:
        directory.cleanup()


def _intruder(endpoints, prefix, seconds, user=None, password=None) -> subprocess.Popen:
    config = {"endpoints": list(endpoints), "prefix": prefix, "seconds": seconds, "user": user,
              "password": password}
    return subprocess.Popen([sys.executable, "-c", INTRUDER, json.dumps(config)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def _listening_ports(pid: int) -> list[int]:
    """The 127.0.0.1 TCP ports process ``pid`` listens on (what ``ss -ltnp`` shows)."""
    inodes = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        try:
            link = os.readlink(fd)
        except OSError:
            continue
        if link.startswith("socket:["):
            inodes.add(link[len("socket:["):-1])
    ports = []
    for line in Path("/proc/net/tcp").read_text().splitlines()[1:]:
        fields = line.split()
        if fields[3] == "0A" and fields[9] in inodes and fields[1].startswith("0100007F:"):
            ports.append(int(fields[1].split(":")[1], 16))
    return sorted(ports)


@pytest.mark.integration
def test_local_process_without_the_secret_can_do_nothing(tmp_path):
    """``granbeam run --realtime`` while two hostile local processes, one without credentials
    and one with a guessed password, find its ports as an attacker on the machine would and try what
    it did: the transport refuses them (no peer, nothing read, no query answered), and the run
    records its whole duration, exit code 0, complete, without gaps, errors or a live change."""
    duration = 4.0
    scene = _scene(tmp_path, "bench-20k.toml", "test/intruded")
    scene_file = tmp_path / "bench-20k.toml"
    out = tmp_path / "intruded.mcap"
    run = subprocess.Popen([sys.executable, "-m", "granbeam.analysis.cli", "run", str(scene_file), "--realtime",
                            "--duration", repr(duration), "--out", str(out), "--json"],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    listeners = len(layout.nodes(scene)) + 1  # every node and the recorder
    deadline = time.monotonic() + 120
    ports: list[int] = []
    while len(ports) < listeners and time.monotonic() < deadline and run.poll() is None:
        time.sleep(0.05)  # polling another process's sockets: there is nothing to wait on
        ports = _listening_ports(run.pid)
    assert len(ports) == listeners, (ports, run.poll())
    endpoints = [f"tcp/127.0.0.1:{port}" for port in ports]
    prefix = scene.rig.prefix
    intruders = [_intruder(endpoints, prefix, 2.5),
                 _intruder(endpoints, prefix, 2.5, user="operator", password="guessed-" + "x" * 24)]
    reports = []
    for intruder in intruders:
        stdout, stderr = intruder.communicate(timeout=60)
        assert intruder.returncode == 0, stderr[-2000:]
        reports.append(json.loads(stdout.strip().splitlines()[-1]))
    stdout, stderr = run.communicate(timeout=300)
    assert run.returncode == 0, (stdout[-2000:], stderr[-2000:])
    result = json.loads(stdout.strip().splitlines()[-1])
    for report in reports:
        assert report["rounds"] >= 2  # it kept trying during the run
        assert {k: report[k] for k in ("peers", "data", "alive", "replies", "liveliness_replies")} == \
            dict.fromkeys(("peers", "data", "alive", "replies", "liveliness_replies"), 0)
    assert result["complete"] and result["gaps"] == 0 and not result["errors"], result
    assert result["duration_s"] == pytest.approx(duration)
    fs = scene.daq.sample_rate
    assert set(result["recorder"]["channels"]) == {c.name for c in layout.channels(scene)}  # no data/x
    for name, channel in result["recorder"]["channels"].items():
        assert channel["samples"] == round(duration * fs) and channel["gaps"] == 0, name
    s = read_signals(out, prefix)
    force = s["exciter/force"]
    assert list(force.seqs) == list(range(len(force.seqs)))
    assert np.max(np.abs(force.samples)) < scene.exciter.force_limit  # no 1e4 N block
    assert all(x["source"] == "program" for x in s["generator/command"].settings)  # no live change


def test_admitted_peer_with_the_secret_is_heard(tmp_path):
    """The same connection with the run's password is admitted (the refusal above is the
    password's doing, not the way the intruder connects)."""
    directory = private_directory()
    try:
        keyring = Keyring.for_run(Path(directory.name))
        port = __import__("granbeam.shaker_bridge.zenoh_config", fromlist=["free_port"]).free_port()
        listen = f"tcp/127.0.0.1:{port}"
        listener = open_session(NetworkOptions().as_identity(keyring.credentials("recorder")), listen)
        try:
            received = []
            sub = listener.declare_subscriber("test/heard/**", lambda s: received.append(bytes(s.payload.to_bytes())))
            beam = keyring.credentials("beam")
            intruder = _intruder([listen], "test/heard", 1.0, user="beam", password=beam.password)
            stdout, stderr = intruder.communicate(timeout=60)
            assert intruder.returncode == 0, stderr[-2000:]
            report = json.loads(stdout.strip().splitlines()[-1])
            sub.undeclare()
        finally:
            listener.close()
    finally:
        directory.cleanup()
    assert report["peers"] == 1
    assert received and report["rounds"] >= 1
    # the listener answers no query and holds no token: what the intruder saw is the data it sent
    assert json.loads(received[0])["channel"] == "exciter/force"


def test_rig_certs_makes_a_lab(tmp_path, capsys):
    from cryptography import x509
    from cryptography.x509.oid import NameOID

    lab = tmp_path / "lab"
    assert cli_main(["rig", "certs", str(lab), "--host", "127.0.0.1", "--host", "rig.lab", "--json"]) == 0
    written = json.loads(capsys.readouterr().out)["files"]
    assert len(written) == 2 + 2 * (len(IDENTITIES) + 1) + 1
    assert _mode(lab) == 0o700
    ca = x509.load_pem_x509_certificate((lab / CA_FILE).read_bytes())
    for identity in (ROUTER, *IDENTITIES):
        cert = x509.load_pem_x509_certificate(cert_file(lab, identity).read_bytes())
        cert.verify_directly_issued_by(ca)
        assert cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == identity
        assert _mode(key_file(lab, identity)) == 0o600
    router = x509.load_pem_x509_certificate(cert_file(lab, ROUTER).read_bytes())
    names = router.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert [str(a) for a in names.get_values_for_type(x509.IPAddress)] == ["127.0.0.1"]
    assert names.get_values_for_type(x509.DNSName) == ["rig.lab"]
    assert _mode(lab / PASSWORDS_FILE) == 0o600
    keyring = Keyring.from_lab(lab)
    assert set(keyring.identities) == {ROUTER, *IDENTITIES}
    # never overwritten; a one-line error and exit 2
    with pytest.raises(SystemExit) as exit_info:
        cli_main(["rig", "certs", str(lab)])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert "DIR" in err and "empty directory" in err and "Traceback" not in err


def test_lab_passwords_must_be_private(tmp_path):
    lab = tmp_path / "lab"
    make_lab(lab, identities=("beam",))
    os.chmod(lab / PASSWORDS_FILE, 0o644)
    with pytest.raises(ParameterError, match="chmod 600"):
        Keyring.from_lab(lab)


def test_default_session_config_is_authenticated_peers_on_loopback():
    directory = private_directory()
    try:
        keyring = Keyring.for_run(Path(directory.name))
        network = NetworkOptions().as_identity(keyring.credentials("beam"))
        config = session_config(network, "tcp/127.0.0.1:7001", ["tcp/127.0.0.1:7002"])
        get = lambda key: json.loads(config.get_json(key))  # noqa: E731
        assert get("mode") == "peer"
        assert get("scouting/multicast/enabled") is False and get("scouting/gossip/enabled") is False
        assert get("listen/endpoints") == ["tcp/127.0.0.1:7001"]
        assert get("connect/endpoints") == ["tcp/127.0.0.1:7002"]
        assert get("transport/link/protocols") == ["tcp"]
        assert get("transport/auth/usrpwd/user") == "beam"
        assert get("transport/auth/usrpwd/dictionary_file") == str(keyring.dictionary)
    finally:
        directory.cleanup()


def test_access_rights_give_each_key_to_its_owner_only():
    """From the layout alone: a channel is published only by its node, a control answered only
    by its node and queried by the operator (the generator's also by the beam, to stop on an
    escape), a liveliness token declared only by its owner."""
    import zenoh

    from granbeam.shaker_bridge.zenoh_config import PUT, QUERY, QUERYABLE, TOKEN, access_rights

    scene = load_scene(ROOT / "scenes" / "bench-20k.toml")
    rights = access_rights(scene)
    p = scene.rig.prefix

    def allowed(message: str, key: str, flow: str = "ingress") -> set[str]:
        return {who for who, flows in rights.items()
                if any(zenoh.KeyExpr(rule).includes(zenoh.KeyExpr(key))
                       for rule in flows.get(flow, {}).get(message, []))}

    for channel in layout.channels(scene):
        assert allowed(PUT, f"{p}/data/{channel.name}") == {channel.node}, channel.name
    assert allowed(PUT, f"{p}/recorder/progress") == {"recorder"}
    assert allowed(PUT, f"{p}/data/x") == set()
    for node in [n.name for n in layout.nodes(scene)] + ["recorder"]:
        assert allowed(QUERYABLE, f"{p}/control/{node}") == {node}
        assert allowed(TOKEN, f"{p}/alive/{node}") == {node}
    assert allowed(QUERY, f"{p}/control/generator") == {"operator", "beam"}
    assert allowed(QUERY, f"{p}/control/exciter") == {"operator"}
    assert allowed(QUERYABLE, f"{p}/recorder/eos") == {"recorder"}
