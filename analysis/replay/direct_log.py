"""A granbeam log of a scene played in this process, without Zenoh (tests and benchmarks).

The rig proper is ``granbeam run`` (shaker_bridge.rig): nodes over Zenoh and a
recorder. This writes the same file without the network: the scene's own
signal models (``shaker_bridge.chain``: generator, amplifier, exciter, force
sensor, gauges; ``shaker_bridge.plant.make_plant``: the beam) are chained block
by block, and every block is written with the mcap ``Writer`` in the
recorder's layout (channel keys ``P/data/<channel>``, ``granbeam.SampleBlock``
JSON, the recorder's metadata records from ``shaker_bridge.metadata``). Blocks
named in ``drop`` are left out, to make a log with a gap.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from mcap.writer import CompressionType, Writer

from shaker_bridge import layout
from shaker_bridge.chain import Amplifier, Exciter, ForceSensor, Generator, StrainGauges
from shaker_bridge.messages import BLOCK_SCHEMA, BLOCK_SCHEMA_NAME, Block, end_of_stream, schema_bytes
from shaker_bridge.metadata import run_metadata
from shaker_bridge.pacing import Pacing
from shaker_bridge.plant import make_plant
from shaker_bridge.scene import Scene

PROFILE = "granbeam-rig"


def write_direct_log(scene: Scene, out: str | Path, drop: dict[str, set[int]] | None = None,
                     chunk_size: int = 512 * 1024) -> Path:
    """Play ``scene``'s whole program and write the log to ``out``; ``drop``: channel ->
    block seqs not written. Stops after the block in which the beam escapes, as the rig does."""
    out = Path(out)
    drop = drop or {}
    fs = scene.daq.sample_rate
    dt = 1.0 / fs
    seed = scene.rig.seed
    generator = Generator(scene.program, fs, scene.program.duration)
    amplifier = Amplifier(scene.amplifier, fs) if scene.amplifier is not None else None
    exciter = Exciter(scene.exciter) if scene.exciter is not None else None
    sensor = ForceSensor(scene.force_sensor, seed * 7919 + 1) if scene.force_sensor is not None else None
    gauges = StrainGauges(scene.gauges, seed * 7919 + 2) if scene.gauges is not None else None
    plant = make_plant(scene.plant, fs, scene.gauges, out.parent)
    specs = layout.channels(scene)
    prefix = scene.rig.prefix
    with open(out, "wb") as stream:
        writer = Writer(stream, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        writer.start(profile=PROFILE, library="granbeam analysis.replay.direct_log")
        for name, record in run_metadata(scene, Pacing.FAST, scene.program.duration,
                                         {"writer": "analysis.replay.direct_log (no Zenoh)"}).items():
            writer.add_metadata(name, record)
        schema = writer.register_schema(BLOCK_SCHEMA_NAME, "jsonschema", schema_bytes(BLOCK_SCHEMA))
        ids = {}
        for spec in specs:
            meta = {"unit": spec.unit, "node": spec.node, "means": spec.means, **dict(spec.metadata)}
            ids[spec.name] = writer.register_channel(layout.data_key(prefix, spec.name), "json", schema, meta)
        units = {spec.name: spec.unit for spec in specs}
        seqs = {name: 0 for name in ids}

        def put(name: str, index: int, samples: np.ndarray, settings=()) -> None:
            seq = seqs[name]
            seqs[name] = seq + 1
            if seq in drop.get(name, ()):
                return
            block = Block(name, seq, index, dt, units[name], samples, settings=settings)
            t = int(round(index * dt * 1e9))
            writer.add_message(ids[name], t, block.encode(), t, seq)

        position = 0
        while not generator.finished:
            index, command, settings = generator.next_block(scene.daq.block_size)
            put("generator/command", index, command, tuple(s.as_dict() for s in settings))
            force = command
            if amplifier is not None:
                force = amplifier.process(force)
                put("amplifier/current", index, force)
            if exciter is not None:
                force = exciter.process(force)
                put("exciter/force", index, force)
            if sensor is not None:
                put("force_sensor/voltage", index, sensor.process(force))
            beam = plant.process(force)
            put("beam/displacement", index, beam.midspan)
            for name, strain in zip(layout.strain_channels(scene), beam.strains, strict=True):
                put(name, index, strain)
            if gauges is not None:
                for name, v in zip(layout.gauge_channels(scene), gauges.transform(beam.strains), strict=True):
                    put(name, index, v)
            position = index + command.size
            if plant.escaped:
                break
        for name in ids:
            eos = end_of_stream(name, seqs[name], position, dt, units[name])
            t = int(round(position * dt * 1e9))
            writer.add_message(ids[name], t, eos.encode(), t, seqs[name])
        writer.finish()
    return out
