"""A rig log of a scene played in this process, without Zenoh (tests and benchmarks).

The rig proper is ``granbeam run`` (``granbeam.shaker_bridge.rig``): nodes over Zenoh and a
recorder. This writes the same file without the network: the nodes of
``layout.nodes(scene)`` in data-flow order, each with the signal model the rig
gives it (``chain.build_element``; the beam from ``plant.make_plant``), map each block as the
nodes do, and every block goes through the log's one writer
(``rig_log.RigLogWriter``). Blocks named in ``drop`` are left out, to make a
log with a gap.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from . import layout
from .chain import Generator, build_element
from .messages import Block, end_of_stream
from .pacing import Pacing
from .plant import make_plant
from .rig_log import RigLogWriter
from .rig_log.channels import codings
from .scene import Scene


def write_direct_log(scene: Scene, out: str | Path, drop: dict[str, set[int]] | None = None,
                     chunk_size: int = 512 * 1024, replace: bool = True) -> Path:
    """Play ``scene``'s whole program and write the log to ``out``; ``drop``: channel ->
    block seqs not written. Stops after the block in which the beam escapes, as the rig does."""
    out = Path(out)
    drop = drop or {}
    fs = scene.daq.sample_rate
    dt = 1.0 / fs
    plant = make_plant(scene.plant, fs, scene.gauges, out.parent)
    nodes = layout.nodes(scene)
    elements = {node.name: build_element(node.role, scene, plant) for node in nodes[1:]}
    units = {spec.name: spec.unit for spec in layout.channels(scene)}
    coding = codings(scene)
    seqs = dict.fromkeys(units, 0)
    generator = Generator(scene.program, fs, scene.program.duration)
    with RigLogWriter(out, scene, Pacing.FAST, scene.program.duration,
                      {"writer": "granbeam.shaker_bridge.direct_log (no Zenoh)"}, chunk_size=chunk_size, replace=replace,
                      library="granbeam granbeam.shaker_bridge.direct_log") as log:

        def put(name: str, index: int, samples: np.ndarray, settings=()) -> np.ndarray:
            seq = seqs[name]
            seqs[name] = seq + 1
            if seq not in drop.get(name, ()):
                log.add_block(Block(name, seq, index, dt, units[name], samples, settings=settings,
                                    coding=coding[name]).encode())
            return samples

        position = 0
        while not generator.finished:
            index, command, settings = generator.next_block(scene.daq.block_size)
            values = {"generator/command": put("generator/command", index, command,
                                               tuple(s.as_dict() for s in settings))}
            for node in nodes[1:]:
                results = elements[node.name].transform(tuple(values[s] for s in node.sources))
                for name, samples in zip(node.outputs, results, strict=True):
                    values[name] = put(name, index, samples)
            position = index + command.size
            if plant.escaped:
                break
        for name in units:
            log.add_block(end_of_stream(name, seqs[name], position, dt, units[name]).encode())
        log.finish({"messages": sum(seqs.values()) + len(seqs), "gaps": sum(len(v) for v in drop.values()),
                    "complete": True, "finished_by": "end of stream"})
    plant.close()
    return out
