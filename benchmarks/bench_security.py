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
factor, best of the repeats), plus the start-up time (opening every session).
"""

from __future__ import annotations

import argparse
import json
import queue
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from shaker_bridge.pacing import Pacing  # noqa: E402
from shaker_bridge.rig import Rig, RunOptions  # noqa: E402
from shaker_bridge.scene import load_scene  # noqa: E402
from shaker_bridge.security import make_lab  # noqa: E402
from shaker_bridge.zenoh_config import NetworkOptions, free_port  # noqa: E402

SCENE = ROOT / "scenes" / "bench-20k.toml"
SETUPS = ("peers, no auth", "peers, secret", "tcp router, no auth", "tcp router, auth + ACL",
          "tls router, mTLS + auth + ACL")


class RouterProcess:
    """``python -m shaker_bridge.router`` on a free loopback port, until ``close``."""

    def __init__(self, proto: str, lab: Path | None, secure: bool) -> None:
        self.endpoint = f"{proto}/127.0.0.1:{free_port()}"
        command = [sys.executable, "-m", "shaker_bridge.router", "--scene", str(SCENE), "--listen",
                   self.endpoint, "--timeout", "7200"]
        command += ["--tls", str(lab)] if secure else ["--insecure"]
        self.process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        lines: queue.Queue = queue.Queue()
        threading.Thread(target=lambda: lines.put(self.process.stdout.readline()), daemon=True).start()
        try:
            line = lines.get(timeout=180)
        except queue.Empty:
            line = ""
        if not line.startswith("{"):
            self.process.kill()
            raise RuntimeError(f"router did not start: {self.process.stderr.read()[-2000:]}")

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


def bench(realtime_s: float, fast_s: float, repeats: int) -> dict:
    scene = load_scene(SCENE)
    results: dict[str, dict[str, list[dict]]] = {s: {"realtime": [], "fast": []} for s in SETUPS}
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
        try:
            run_once(scene, networks["peers, no auth"], Pacing.FAST, 0.5, workdir / "warm.mcap")  # compile
            for k in range(repeats):
                for setup in SETUPS:
                    for pacing, seconds, kind in ((Pacing.REALTIME, realtime_s, "realtime"),
                                                  (Pacing.FAST, fast_s, "fast")):
                        row = run_once(scene, networks[setup], pacing, seconds, workdir / f"{kind}.mcap")
                        results[setup][kind].append(row)
                        print(f"{setup:32s} {kind:8s} #{k}: {json.dumps(row)}", file=sys.stderr, flush=True)
        finally:
            for router in routers.values():
                router.close()
    return results


def markdown(results: dict, command: str, realtime_s: float, fast_s: float, repeats: int) -> str:
    base_fast = max(r["rtf"] for r in results[SETUPS[0]]["fast"])
    lines = ["## Security: what authentication, TLS and access control cost (issue 15)", "",
             f"Command: `{command}` (2-core machine shared with other jobs; numbers vary with their load).",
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
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--realtime-s", type=float, default=10.0)
    parser.add_argument("--fast-s", type=float, default=10.0)
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--write", type=Path, help="write the Markdown here")
    args = parser.parse_args()
    results = bench(args.realtime_s, args.fast_s, args.repeats)
    command = "python benchmarks/bench_security.py " + " ".join(sys.argv[1:])
    text = markdown(results, command.strip(), args.realtime_s, args.fast_s, args.repeats)
    print(text)
    print(json.dumps(results), file=sys.stderr)
    if args.write:
        args.write.write_text(text)


if __name__ == "__main__":
    main()
