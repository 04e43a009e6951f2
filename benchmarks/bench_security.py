"""What authentication, TLS and access control cost the rig; not collected by pytest.

    .venv/bin/python benchmarks/bench_security.py [--realtime-s 10] [--fast-s 10] [--repeats 2]
        [--write benchmarks/RESULTS-security.md]

Five network set-ups of the same bench-20k scene (20 kHz, seven channels), measured
in the same run and interleaved (set-up by set-up, repeat after repeat) so the
shared machine's load falls on all alike:

- peers on 127.0.0.1 without authentication (the rig before issue 15);
- peers with the run's secret (user/password; the default);
- a plain tcp router in its own process, no authentication (the router hop alone);
- a tcp router with the lab's passwords and access control;
- a tls router with mutual TLS, passwords and access control (a rig across hosts).

For each: the real-time run (gaps, overruns, lateness, end-to-end latency from the
generator's release to the recorder) and the fast run's throughput (real-time
factor, best of the repeats), plus the start-up time (opening every session); and
the transport alone, three sessions in one process with the rig's identities and
keys (exciter -> beam -> recorder, one 1000-sample JSON block a message): latency
of the two hops (median over ``--pings``) and throughput (``--blocks`` blocks
pushed as fast as the BLOCK congestion control lets them).
"""

from __future__ import annotations

import argparse
import json
import os
import queue
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import orjson

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from granbeam.shaker_bridge.pacing import Pacing  # noqa: E402
from granbeam.shaker_bridge.rig import Rig, RunOptions  # noqa: E402
from granbeam.shaker_bridge.scene import load_scene  # noqa: E402
from granbeam.shaker_bridge.nodes import publisher  # noqa: E402
from granbeam.shaker_bridge.security import Keyring, make_lab, private_directory  # noqa: E402
from granbeam.shaker_bridge.zenoh_config import NetworkOptions, free_port, loopback_endpoint, open_session  # noqa: E402

SCENE = ROOT / "scenes" / "bench-20k.toml"
SETUPS = ("peers, no auth", "peers, secret", "tcp router, no auth", "tcp router, auth + ACL",
          "tls router, mTLS + auth + ACL")


class RouterProcess:
    """``python -m granbeam.shaker_bridge.router`` on a free loopback port, until ``close``."""

    def __init__(self, proto: str, lab: Path | None, secure: bool, attempts: int = 3) -> None:
        for _ in range(attempts):  # another job may take the free port before the router binds it
            self.endpoint = f"{proto}/127.0.0.1:{free_port()}"
            command = [sys.executable, "-m", "granbeam.shaker_bridge.router", "--scene", str(SCENE), "--listen",
                       self.endpoint, "--timeout", "7200"]
            command += ["--tls", str(lab)] if secure else ["--insecure"]
            self.process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            lines: queue.Queue = queue.Queue()
            threading.Thread(target=lambda: lines.put(self.process.stdout.readline()), daemon=True).start()
            try:
                line = lines.get(timeout=180)
            except queue.Empty:
                line = ""
            if line.startswith("{"):
                return
            self.process.kill()
            error = self.process.stderr.read()[-2000:]
            if "Address already in use" not in error:
                break
        raise RuntimeError(f"router did not start: {error}")

    def close(self) -> None:
        self.process.terminate()
        try:
            self.process.wait(30)
        except subprocess.TimeoutExpired:
            self.process.kill()


def run_once(scene, network: NetworkOptions, pacing: Pacing, seconds: float, out: Path) -> dict:
    rig = Rig(scene, out, RunOptions(pacing=pacing, duration=seconds, network=network))
    try:
        started = time.perf_counter()
        rig.start()
        startup = time.perf_counter() - started
        result = rig.wait()
    finally:
        rig.close()
    assert result.complete and not result.errors, (result.errors, result.warnings)
    latency = result.recorder.get("latency_s", {})
    return {"startup_s": startup, "wall_s": result.wall_s, "rtf": result.realtime_factor, "gaps": result.gaps,
            "samples": result.samples, "overruns": result.overruns, "max_lateness_ms": 1e3 * result.max_lateness_s,
            "latency_median_ms": 1e3 * latency.get("median", float("nan")),
            "latency_p99_ms": 1e3 * latency.get("p99", float("nan")),
            "latency_max_ms": 1e3 * latency.get("max", float("nan"))}


def transport(network: NetworkOptions, keyring: Keyring | None, pings: int, blocks: int) -> dict:
    """Exciter -> beam -> recorder on the rig's keys: two-hop latency and throughput."""
    prefix = "granbeam/rig"  # the bench scene's prefix (the routers' access control)
    force, displacement = f"{prefix}/data/exciter/force", f"{prefix}/data/beam/displacement"
    routed = network.router is not None
    ports = {name: None if routed else loopback_endpoint(free_port()) for name in ("recorder", "beam")}

    def session(identity: str, listen: str | None, connect: list[str]):
        credentials = keyring.credentials(identity) if keyring else None
        return open_session(network.as_identity(credentials), listen, connect)

    recorder = session("recorder", ports["recorder"], [])
    beam = session("beam", ports["beam"], [] if routed else [ports["recorder"]])
    exciter = session("exciter", None, [] if routed else [ports["recorder"], ports["beam"]])
    arrived: queue.Queue = queue.Queue()
    try:
        out = publisher(beam, displacement)
        forward = beam.declare_subscriber(force, lambda s: out.put(s.payload.to_bytes()))
        sink = recorder.declare_subscriber(displacement, lambda s: arrived.put(time.perf_counter()))
        send = publisher(exciter, force)
        payload = orjson.dumps({"samples": np.linspace(-1.0, 1.0, 1000)}, option=orjson.OPT_SERIALIZE_NUMPY)
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:  # until the path is up
            send.put(payload)
            try:
                arrived.get(timeout=0.2)
                break
            except queue.Empty:
                continue
        while not arrived.empty():
            arrived.get_nowait()
        latency = []
        for _ in range(pings):
            sent = time.perf_counter()
            send.put(payload)
            latency.append(arrived.get(timeout=30) - sent)
        started = time.perf_counter()
        for _ in range(blocks):
            send.put(payload)
        for _ in range(blocks):
            last = arrived.get(timeout=60)
        elapsed = last - started
        forward.undeclare(), sink.undeclare()
    finally:
        for s in (exciter, beam, recorder):
            s.close()
    return {"latency_median_ms": 1e3 * float(np.median(latency)),
            "latency_p99_ms": 1e3 * float(np.quantile(latency, 0.99)),
            "blocks_per_s": blocks / elapsed, "MB_per_s": blocks * len(payload) / elapsed / 1e6,
            "payload_bytes": len(payload)}


def bench(realtime_s: float, fast_s: float, repeats: int, pings: int = 300, blocks: int = 2000) -> dict:
    scene = load_scene(SCENE)
    results: dict[str, dict[str, list[dict]]] = {s: {"realtime": [], "fast": [], "transport": []} for s in SETUPS}
    with tempfile.TemporaryDirectory(prefix="bench-security-") as tmp:
        workdir = Path(tmp)
        lab = workdir / "lab"
        make_lab(lab)
        routers = {"tcp router, no auth": RouterProcess("tcp", None, secure=False),
                   "tcp router, auth + ACL": RouterProcess("tcp", lab, secure=True),
                   "tls router, mTLS + auth + ACL": RouterProcess("tls", lab, secure=True)}
        networks = {"peers, no auth": NetworkOptions(auth=False), "peers, secret": NetworkOptions(),
                    "tcp router, no auth": NetworkOptions(router=routers["tcp router, no auth"].endpoint,
                                                          auth=False),
                    "tcp router, auth + ACL": NetworkOptions(router=routers["tcp router, auth + ACL"].endpoint,
                                                             tls_dir=lab),
                    "tls router, mTLS + auth + ACL": NetworkOptions(
                        router=routers["tls router, mTLS + auth + ACL"].endpoint, tls_dir=lab)}
        secret = private_directory()
        keyrings = {"peers, no auth": None, "peers, secret": Keyring.for_run(Path(secret.name)),
                    "tcp router, no auth": None, "tcp router, auth + ACL": Keyring.from_lab(lab),
                    "tls router, mTLS + auth + ACL": Keyring.from_lab(lab)}
        try:
            run_once(scene, networks["peers, no auth"], Pacing.FAST, 0.5, workdir / "warm.mcap")  # compile
            for k in range(repeats):
                for setup in SETUPS:
                    row = transport(networks[setup], keyrings[setup], pings, blocks)
                    results[setup]["transport"].append(row)
                    print(f"{setup:32s} transport #{k}: {json.dumps(row)}", file=sys.stderr, flush=True)
                    for pacing, seconds, kind in ((Pacing.REALTIME, realtime_s, "realtime"),
                                                  (Pacing.FAST, fast_s, "fast")):
                        row = run_once(scene, networks[setup], pacing, seconds, workdir / f"{kind}.mcap")
                        results[setup][kind].append(row)
                        print(f"{setup:32s} {kind:8s} #{k}: {json.dumps(row)}", file=sys.stderr, flush=True)
        finally:
            for router in routers.values():
                router.close()
            secret.cleanup()
    return results


def markdown(results: dict, command: str, realtime_s: float, fast_s: float, repeats: int,
             load: tuple[float, float]) -> str:
    base_fast = max(r["rtf"] for r in results[SETUPS[0]]["fast"])
    lines = ["## Security: what authentication, TLS and access control cost (issue 15)", "",
             f"Command: `{command}` (2-core machine shared with other jobs; numbers vary with their load: "
             f"1-minute load average {load[0]:.1f} at the start, {load[1]:.1f} at the end).",
             f"Scene scenes/bench-20k.toml (20 kHz, 7 channels, blocks of 1000 samples = 50 ms). Each set-up "
             f"ran {repeats} x ({realtime_s:g} s real time + {fast_s:g} s fast), interleaved with the others "
             "in the same run; the routers are separate processes on 127.0.0.1.", "",
             "### Real time (20 kHz)", "",
             "| set-up | gaps | overruns | max lateness (ms) | latency median (ms) | p99 (ms) | max (ms) |",
             "|---|---|---|---|---|---|---|"]
    for setup in SETUPS:
        rows = results[setup]["realtime"]
        lines.append(f"| {setup} | {sum(r['gaps'] for r in rows)} | {' / '.join(str(r['overruns']) for r in rows)} | "
                     f"{max(r['max_lateness_ms'] for r in rows):.1f} | "
                     f"{np.median([r['latency_median_ms'] for r in rows]):.2f} | "
                     f"{np.median([r['latency_p99_ms'] for r in rows]):.1f} | "
                     f"{max(r['latency_max_ms'] for r in rows):.1f} |")
    lines += ["", "Latency: generator release -> recorder reception of each block, median and p99 of each run "
              "(median over the runs), max over all runs.", "",
              "### Throughput (fast mode) and start-up", "",
              "| set-up | real-time factor, best | / peers without auth | start-up (s), median |",
              "|---|---|---|---|"]
    for setup in SETUPS:
        rows = results[setup]["fast"] + results[setup]["realtime"]
        best = max(r["rtf"] for r in results[setup]["fast"])
        lines.append(f"| {setup} | {best:.2f} | {best / base_fast:.2f} | "
                     f"{np.median([r['startup_s'] for r in rows]):.2f} |")
    base = results[SETUPS[0]]["transport"]
    base_latency = np.median([r["latency_median_ms"] for r in base])
    base_rate = max(r["blocks_per_s"] for r in base)
    payload = base[0]["payload_bytes"]
    lines += ["", f"### Transport alone: exciter -> beam -> recorder, {payload / 1e3:.1f} kB JSON blocks", "",
              "| set-up | two-hop latency median (ms) | p99 (ms) | / peers without auth | blocks/s, best | MB/s | "
              "/ peers without auth |", "|---|---|---|---|---|---|---|"]
    for setup in SETUPS:
        rows = results[setup]["transport"]
        latency = np.median([r["latency_median_ms"] for r in rows])
        rate = max(r["blocks_per_s"] for r in rows)
        lines.append(f"| {setup} | {latency:.3f} | {np.median([r['latency_p99_ms'] for r in rows]):.2f} | "
                     f"{latency / base_latency:.2f} | {rate:.0f} | {rate * payload / 1e6:.0f} | "
                     f"{rate / base_rate:.2f} |")
    lines += ["", "The rig at 20 kHz needs 7 channels x 20 blocks/s = 140 blocks/s on its busiest link (the "
              "recorder's)."]
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--realtime-s", type=float, default=10.0)
    parser.add_argument("--fast-s", type=float, default=10.0)
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--pings", type=int, default=300)
    parser.add_argument("--blocks", type=int, default=2000)
    parser.add_argument("--write", type=Path, help="write the Markdown here")
    args = parser.parse_args()
    load_start = os.getloadavg()[0]
    results = bench(args.realtime_s, args.fast_s, args.repeats, args.pings, args.blocks)
    command = "python benchmarks/bench_security.py " + " ".join(sys.argv[1:])
    text = markdown(results, command.strip(), args.realtime_s, args.fast_s, args.repeats,
                    (load_start, os.getloadavg()[0]))
    print(text)
    print(json.dumps(results), file=sys.stderr)
    if args.write:
        args.write.write_text(text)


if __name__ == "__main__":
    main()
