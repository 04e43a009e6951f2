"""A rig log of a scene played in this process, without Zenoh (tests and benchmarks).

The rig proper is ``granbeam run`` (``shaker_bridge.rig``): nodes over Zenoh and a
recorder. This writes the same file without the network: the nodes of
``layout.nodes(scene)`` in data-flow order, each with the signal model the rig
gives it (``chain``; the beam from ``plant.make_plant``), map each block as the
nodes do, and every block goes through the log's one writer
(``rig_log.RigLogWriter``). Blocks named in ``drop`` are left out, to make a
log with a gap.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from . import layout
from .chain import Amplifier, Exciter, ForceSensor, Generator, StrainGauges
from .messages import Block, end_of_stream
from .metadata import strain_factors
from .pacing import Pacing
from .plant import make_plant
from .rig_log import RigLogWriter
from .rig_log.channels import codings
from .scene import Scene


def _models(scene: Scene, plant) -> dict:
    """The signal model of every processing node (as ``nodes.build_node`` makes them)."""
    seed, fs = scene.rig.seed, scene.daq.sample_rate
    out = {"amplifier": Amplifier(scene.amplifier, fs), "exciter": Exciter(scene.exciter), "beam": plant}
    if scene.force_sensor is not None:
        out["force_sensor"] = ForceSensor(scene.force_sensor, seed * 7919 + 1)
    if scene.gauges is not None:
        factors = strain_factors(scene)
        if layout.strain_channels(scene):  # the gauges read the beam's strain channels
            factors = (1.0,) * len(scene.gauges.positions)
        out["gauges"] = StrainGauges(scene.gauges, factors, seed * 7919 + 2)
    return out


def _outputs(result) -> list[np.ndarray]:
    """A model's outputs as one array per output channel (plants: deflection, then strains)."""
    if hasattr(result, "midspan"):
        return [result.midspan, *result.strains]
    return result if isinstance(result, list) else [result]


def write_direct_log(scene: Scene, out: str | Path, drop: dict[str, set[int]] | None = None,
                     chunk_size: int = 512 * 1024, replace: bool = True) -> Path:
    """Play ``scene``'s whole program and write the log to ``out``; ``drop``: channel ->
    block seqs not written. Stops after the block in which the beam escapes, as the rig does."""
    out = Path(out)
    drop = drop or {}
    fs = scene.daq.sample_rate
    dt = 1.0 / fs
    plant = make_plant(scene.plant, fs, scene.gauges, out.parent)
    models = _models(scene, plant)
    nodes = layout.nodes(scene)
    units = {spec.name: spec.unit for spec in layout.channels(scene)}
    coding = codings(scene)
    seqs = dict.fromkeys(units, 0)
    generator = Generator(scene.program, fs, scene.program.duration)
    with RigLogWriter(out, scene, Pacing.FAST, scene.program.duration,
                      {"writer": "shaker_bridge.direct_log (no Zenoh)"}, chunk_size=chunk_size, replace=replace,
                      library="granbeam shaker_bridge.direct_log") as log:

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
                model = models[node.name]
                if len(node.sources) > 1:
                    results = [model.process_one(i, values[s]) for i, s in enumerate(node.sources)]
                else:
                    results = _outputs(model.process(values[node.source]))
                for name, samples in zip(node.outputs, results):
                    values[name] = put(name, index, samples)
            position = index + command.size
            if getattr(plant, "escaped", False):
                break
        for name in units:
            log.add_block(end_of_stream(name, seqs[name], position, dt, units[name]).encode())
        log.finish({"messages": sum(seqs.values()) + len(seqs), "gaps": sum(len(v) for v in drop.values()),
                    "complete": True, "finished_by": "end of stream"})
    if hasattr(plant, "close"):
        plant.close()
    return out
