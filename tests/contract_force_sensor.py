"""A force sensor written from docs/wire-contract.md alone (no granbeam import; its schema file).

Joins a rig through its TLS router as identity ``force_sensor``, reads the force
channel, publishes ``force_sensor/voltage`` = sensitivity x force block for block,
ends its stream and waits for the recorder's confirmation. The block encoding is
``decode``/``encode`` only: protobuf ``SampleBlock`` payloads from the contract's schema file, a
JSON header as the attachment.

    python tests/contract_force_sensor.py '{"router": ..., "lab": ..., "prefix": ...,
        "source": "exciter/force", "sensitivity": 0.0225, "timeout": 120}'
"""

from __future__ import annotations

import json
import queue
import sys
import time
from pathlib import Path

import numpy as np
import zenoh
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

IDENTITY = "force_sensor"
OUTPUT = "force_sensor/voltage"


SCHEMA = Path(__file__).resolve().parent.parent / "shaker_bridge" / "rig_log" / "schemas" / "granbeam_rig.desc"


def _sample_block():
    """granbeam.rig.SampleBlock from the contract's schema file (a FileDescriptorSet of granbeam_rig.proto)."""
    files = descriptor_pb2.FileDescriptorSet.FromString(SCHEMA.read_bytes())
    pool = descriptor_pool.DescriptorPool()
    for file in files.file:
        pool.Add(file)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName("granbeam.rig.SampleBlock"))


SampleBlock = _sample_block()


def decode(payload: bytes, attachment: bytes | None) -> tuple[dict, np.ndarray]:
    """A block's (header, samples): the header from the JSON attachment, the samples from the
    protobuf payload in whichever of f64, f32 or counts_delta it carries (missing = NaN)."""
    block = SampleBlock.FromString(payload)
    header = json.loads(attachment)
    if block.f64:
        samples = np.array(block.f64, dtype=float)
    elif block.f32:
        samples = np.array(block.f32, dtype=np.float32).astype(float)
    elif block.counts_delta:
        samples = block.offset + block.scale * np.cumsum(np.array(block.counts_delta, dtype=np.int64))
        samples[list(block.missing)] = np.nan
    else:
        samples = np.zeros(0)
    return header, samples


def encode(header: dict, samples: np.ndarray) -> tuple[bytes, bytes]:
    """(payload, attachment) of a block: SampleBlock with the samples as f64, the header as JSON."""
    block = SampleBlock(channel=header["channel"], seq=header["seq"], index=header["index"], dt=header["dt"],
                        unit=header["unit"], count=int(samples.size), eos=header["eos"],
                        wall_time=header["wall_time"], origin_time=header["origin_time"])
    block.f64.extend(float(v) for v in samples)
    return block.SerializeToString(), json.dumps(header).encode()


def session_config(cfg: dict) -> zenoh.Config:
    lab = Path(cfg["lab"])
    passwords = dict(line.split(":", 1) for line in (lab / "passwords.txt").read_text().split())
    config = zenoh.Config()
    for key, value in {"mode": "client", "connect/endpoints": [cfg["router"]], "listen/endpoints": [],
                       "scouting/multicast/enabled": False, "scouting/gossip/enabled": False,
                       "transport/auth/usrpwd/user": IDENTITY,
                       "transport/auth/usrpwd/password": passwords[IDENTITY],
                       "transport/link/tls/root_ca_certificate": str(lab / "ca.pem"),
                       "transport/link/tls/enable_mtls": True,
                       "transport/link/tls/connect_certificate": str(lab / f"{IDENTITY}.pem"),
                       "transport/link/tls/connect_private_key": str(lab / f"{IDENTITY}.key")}.items():
        config.insert_json5(key, json.dumps(value))
    return config


def main(cfg: dict) -> dict:
    p, sensitivity = cfg["prefix"], float(cfg["sensitivity"])
    session = zenoh.open(session_config(cfg))
    inbox: queue.Queue = queue.Queue()
    status = {"node": IDENTITY, "seq": 0, "state": "starting", "virtual_time": 0.0, "blocks": 0,
              "overruns": 0, "max_lateness_s": 0.0, "error": None, "warnings": [], "detail": {}}

    def publish_status(state: str) -> None:
        status.update(state=state, wall_time=time.time())
        status_publisher.put(json.dumps(status))
        status["seq"] += 1

    def on_block(sample: zenoh.Sample) -> None:
        attachment = sample.attachment
        inbox.put((sample.payload.to_bytes(), attachment.to_bytes() if attachment is not None else None))

    subscriber = session.declare_subscriber(f"{p}/data/{cfg['source']}", on_block)
    data = session.declare_publisher(f"{p}/data/{OUTPUT}", congestion_control=zenoh.CongestionControl.BLOCK,
                                     reliability=zenoh.Reliability.RELIABLE, priority=zenoh.Priority.DATA)
    status_publisher = session.declare_publisher(f"{p}/status/{IDENTITY}")
    control = session.declare_queryable(f"{p}/control/{IDENTITY}",
                                        lambda query: query.reply(query.key_expr, json.dumps(status)))
    token = session.liveliness().declare_token(f"{p}/alive/{IDENTITY}")  # last: subscriptions first
    expected, confirmed, last_status = 0, False, 0.0
    deadline = time.monotonic() + float(cfg["timeout"])
    while time.monotonic() < deadline:
        try:
            header, force = decode(*inbox.get(timeout=0.2))
        except queue.Empty:
            continue
        if header["seq"] != expected:
            status["warnings"].append(f"seq {header['seq']}, expected {expected}")
        expected = header["seq"] + 1
        out = {"channel": OUTPUT, "seq": header["seq"], "index": header["index"], "t0": header["t0"],
               "dt": header["dt"], "count": 0, "unit": "V", "eos": header["eos"], "wall_time": time.time(),
               "origin_time": header["origin_time"]}
        if header["eos"]:
            payload, attachment = encode(out, np.zeros(0))
            data.put(payload, attachment=attachment)
            request = json.dumps({"channel": OUTPUT, "eos_seq": header["seq"]})
            for reply in session.get(f"{p}/recorder/eos", payload=request, timeout=60.0):
                if reply.ok is not None and json.loads(reply.ok.payload.to_bytes()).get("complete"):
                    confirmed = True
            break
        voltage = sensitivity * force
        out["count"] = int(voltage.size)
        payload, attachment = encode(out, voltage)
        data.put(payload, attachment=attachment)
        status["blocks"] += 1
        status["virtual_time"] = (header["index"] + header["count"]) * header["dt"]
        if status["state"] == "starting" or time.monotonic() - last_status >= 1.0 / cfg.get("status_rate", 2.0):
            publish_status("running")  # once blocks flow the recorder is there to hear it
            last_status = time.monotonic()
    publish_status("finished" if confirmed else "failed")
    token.undeclare()
    for entity in (subscriber, control, data, status_publisher):
        entity.undeclare()
    session.close()
    return {"blocks": status["blocks"], "confirmed": confirmed, "warnings": status["warnings"]}


if __name__ == "__main__":
    print(json.dumps(main(json.loads(sys.argv[1]))), flush=True)
