"""Long rig logs written quickly from synthetic signals, through the log's one writer.

``write_synthetic_log`` writes the default scene's full chain (its 11 channels at its DAQ
rate, previews included) for ``duration`` s of stepped levels without running the plant:
every channel is a sine at the drive frequency, scaled with the level's amplitude, plus
white noise of a few ADC steps, on the channel's own coding. The drive frequency is rounded
so that a block holds whole periods, so each channel's sine is made once a level and a block
costs its noise, its encoding and the writer. What the replay finds
on it: period 1 at every level, the gauges in phase. It is for measuring the reader and the
replay on logs of hours (benchmarks/bench_replay.py, tests of bounded memory), not physics.
"""

from __future__ import annotations

import math
import re
from importlib import resources
from pathlib import Path

import numpy as np

from .. import layout
from ..messages import Block, end_of_stream
from ..pacing import Pacing
from ..scene import DEFAULT_SCENE_FILE, Scene, parse_scene
from .channels import codings
from .codec import SampleCoding
from .writer import RigLogWriter

def synthetic_scene(duration: float, levels: int = 10, frequency: float = 260.0,
                    block_size: int | None = None) -> Scene:
    """The default scene with ``levels`` equal holds over ``duration`` s at about ``frequency`` Hz
    (rounded so a DAQ block holds whole drive periods), amplitudes rising 0.60 .. 0.75 V;
    ``block_size`` samples a block (default: the scene's)."""
    text = resources.files("granbeam.shaker_bridge").joinpath(DEFAULT_SCENE_FILE).read_text(encoding="utf-8")
    if block_size is not None:
        text = re.sub(r"block_size = \d+", f"block_size = {int(block_size)}", text, count=1)
    base = parse_scene(text, DEFAULT_SCENE_FILE)
    block = base.daq.block_size / base.daq.sample_rate
    f = max(1, round(frequency * block)) / block
    amplitudes = [round(0.60 + 0.15 * k / max(1, levels - 1), 6) for k in range(levels)]
    program = (f"[program]\nkind = \"levels\"\nfrequency = {f!r}\namplitudes = {amplitudes}\n"
               f"holds = {[duration / levels] * levels}\n\n")
    text = re.sub(r"\[program\]\n.*?(?=\n\[)", program.rstrip("\n") + "\n", text, count=1, flags=re.S)
    text = re.sub(r'name = "[^"]*"', 'name = "synthetic"', text, count=1)
    return parse_scene(text, "synthetic scene")


def write_synthetic_log(path: str | Path, duration: float, levels: int = 10, frequency: float = 260.0,
                        seed: int = 1, replace: bool = True, block_size: int | None = None) -> Path:
    """Write ``duration`` s of the synthetic full chain (module docstring) to ``path``."""
    path = Path(path)
    scene = synthetic_scene(duration, levels, frequency, block_size)
    fs, size = scene.daq.sample_rate, scene.daq.block_size
    dt = 1.0 / fs
    f = scene.program.frequency
    rng = np.random.default_rng(seed)
    specs = layout.channels(scene)
    coding = codings(scene)
    phase = 2.0 * math.pi * f * np.arange(size) / fs
    sine = np.sin(phase)
    largest = max(scene.program.amplitudes)
    holds = [int(round(h * fs / size)) for h in scene.program.holds]  # blocks a level
    starts = np.concatenate(([0], np.cumsum(holds)))
    sines: dict[str, list[np.ndarray]] = {}
    steps: dict[str, float] = {}
    for spec in specs:
        c = coding[spec.name]
        steps[spec.name] = c.scale if c.kind is SampleCoding.COUNTS else 1e-6
        peak = steps[spec.name] * (2**12 if spec.name.startswith("gauge") else 2**19)
        sines[spec.name] = [peak * amplitude / largest * sine for amplitude in scene.program.amplitudes]
    units = {spec.name: spec.unit for spec in specs}
    total = int(starts[-1])
    with RigLogWriter(path, scene, Pacing.FAST, total * size * dt, {"writer": "rig_log.synthetic"},
                      replace=replace, library="granbeam rig_log.synthetic") as log:
        for seq in range(total):
            level = int(np.searchsorted(starts, seq, side="right")) - 1
            setting = {"start": int(starts[level]) * size, "amplitude": scene.program.amplitudes[level],
                       "frequency": f, "sweep_rate": 0.0, "source": "program"}
            noise = rng.standard_normal((len(specs), size))
            for k, spec in enumerate(specs):
                c, step = coding[spec.name], steps[spec.name]
                samples = sines[spec.name][level] + 2.0 * step * noise[k]
                if c.kind is SampleCoding.COUNTS:  # on the channel's grid (lossless gauges need it)
                    samples = c.offset + c.scale * np.rint((samples - c.offset) / c.scale)
                settings = (setting,) if spec.name == "generator/command" else ()
                log.add_block(Block(spec.name, seq, seq * size, dt, units[spec.name], samples, settings=settings,
                                    coding=coding[spec.name]).encode())
        for spec in specs:
            log.add_block(end_of_stream(spec.name, total, total * size, dt, units[spec.name]).encode())
        log.finish({"messages": (total + 1) * len(specs), "gaps": 0, "complete": True,
                    "finished_by": "end of stream"})
    return path
