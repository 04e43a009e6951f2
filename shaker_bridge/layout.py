"""Which nodes and channels a scene has, and their key expressions.

Keys under the rig prefix P:

    P/data/<channel>     blocks of samples (``messages.Block``), e.g. P/data/gauge/1
    P/status/<node>      low-rate node status (``messages`` STATUS_SCHEMA)
    P/control/<node>     queryable: read status; the generator also takes settings
    P/alive/<node>       liveliness token of each node (and of the recorder)
    P/recorder/eos       queryable of the end-of-stream handshake
    P/recorder/progress  blocks of every channel the recorder has written (the generator's credit)
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

from .scene import Scene

RECORDER = "recorder"


@dataclass(frozen=True)
class ChannelSpec:
    """One recorded signal: ``name`` (also its key under P/data), producing
    ``node``, SI ``unit``, what it ``means``, and conversion notes for replay."""

    name: str
    node: str
    unit: str
    means: str
    metadata: tuple[tuple[str, str], ...] = ()


class NodeRole(enum.Enum):
    """Which instrument a node plays (its name on the rig is the value)."""

    GENERATOR = "generator"
    AMPLIFIER = "amplifier"
    EXCITER = "exciter"
    FORCE_SENSOR = "force_sensor"
    BEAM = "beam"
    GAUGES = "gauges"


@dataclass(frozen=True)
class NodeSpec:
    """A node: its ``role``, the channels it consumes (``sources``, none for the generator)
    and the channels it makes (``outputs``). Each block of the outputs comes from the blocks
    of the sources with the same ``seq``."""

    role: NodeRole
    sources: tuple[str, ...]
    outputs: tuple[str, ...]

    @property
    def name(self) -> str:
        return self.role.value


def strain_channels(scene: Scene) -> tuple[str, ...]:
    """Bending strain at each gauge (m/m), published by the beam whenever the scene has gauges."""
    if scene.gauges is None:
        return ()
    return tuple(f"beam/strain/{i}" for i in range(len(scene.gauges.positions)))


def data_key(prefix: str, channel: str) -> str:
    return f"{prefix}/data/{channel}"


def status_key(prefix: str, node: str) -> str:
    return f"{prefix}/status/{node}"


def control_key(prefix: str, node: str) -> str:
    return f"{prefix}/control/{node}"


def alive_key(prefix: str, node: str) -> str:
    return f"{prefix}/alive/{node}"


def eos_key(prefix: str) -> str:
    return f"{prefix}/recorder/eos"


def progress_key(prefix: str) -> str:
    return f"{prefix}/recorder/progress"


def force_channel(scene: Scene) -> str:
    """The channel holding the force into the beam (N), or its ideal stand-in upstream."""
    if scene.exciter is not None:
        return "exciter/force"
    if scene.amplifier is not None:
        return "amplifier/current"
    return "generator/command"


def nodes(scene: Scene) -> list[NodeSpec]:
    """Nodes in data-flow order."""
    out = [NodeSpec(NodeRole.GENERATOR, (), ("generator/command",))]
    upstream = "generator/command"
    if scene.amplifier is not None:
        out.append(NodeSpec(NodeRole.AMPLIFIER, (upstream,), ("amplifier/current",)))
        upstream = "amplifier/current"
    if scene.exciter is not None:
        out.append(NodeSpec(NodeRole.EXCITER, (upstream,), ("exciter/force",)))
    force = force_channel(scene)
    if scene.force_sensor is not None:
        out.append(NodeSpec(NodeRole.FORCE_SENSOR, (force,), ("force_sensor/voltage",)))
    strains = strain_channels(scene)
    out.append(NodeSpec(NodeRole.BEAM, (force,), ("beam/displacement", *strains)))
    if scene.gauges is not None:
        out.append(NodeSpec(NodeRole.GAUGES, strains, gauge_channels(scene)))
    return out


def gauge_channels(scene: Scene) -> tuple[str, ...]:
    """The digitized bridge output of each gauge (V)."""
    if scene.gauges is None:
        return ()
    return tuple(f"gauge/{i}" for i in range(len(scene.gauges.positions)))


def producer(scene: Scene, channel: str) -> str:
    """The name of the node that publishes ``channel``."""
    return next(n.name for n in nodes(scene) if channel in n.outputs)


def channels(scene: Scene) -> list[ChannelSpec]:
    """Every recorded channel with its unit and meaning."""
    fs = scene.daq.sample_rate
    common = (("sample_rate_hz", repr(fs)), ("sample_interval_s", repr(1.0 / fs)),
              ("time_base", "virtual DAQ clock, t = index * sample_interval_s from run start"))
    out = [ChannelSpec("generator/command", "generator", "V",
                       "signal generator output; settings[] lists amplitude (V peak) and frequency (Hz)",
                       common)]
    if scene.amplifier is not None:
        a = scene.amplifier
        out.append(ChannelSpec("amplifier/current", "amplifier", "A",
                               "power amplifier output current (current mode)",
                               common + (("gain_A_per_V", repr(a.gain)),
                                         ("bandwidth_hz", repr(a.bandwidth)), ("clip_A", repr(a.clip)))))
    if scene.exciter is not None:
        e = scene.exciter
        out.append(ChannelSpec("exciter/force", "exciter", "N",
                               "force pushed into the beam at the drive position (true value)",
                               common + (("force_constant_N_per_A", repr(e.force_constant)),
                                         ("force_limit_N", repr(e.force_limit)))))
    if scene.force_sensor is not None:
        s = scene.force_sensor
        out.append(ChannelSpec("force_sensor/voltage", "force_sensor", "V",
                               "measured force: force = voltage / sensitivity",
                               common + (("sensitivity_V_per_N", repr(s.sensitivity)),
                                         ("noise_V_rms", repr(s.noise)))))
    modes = scene.plant.modes
    out.append(ChannelSpec("beam/displacement", "beam", "m",
                           f"midspan deflection w(L/2) = sum_n sin(n pi / 2) U_n of the {modes} mode(s)",
                           common + (("force_channel", force_channel(scene)), ("modes", str(modes)),
                                     ("quantity", "midspan deflection"))))
    for i, name in enumerate(strain_channels(scene)):
        out.append(ChannelSpec(name, "beam", "m/m",
                               f"bending strain at gauge {i} (bottom surface, true value), "
                               f"summed over the {modes} mode(s)",
                               common + (("position_m", repr(scene.gauges.positions[i])),
                                         ("modes", str(modes)))))
    if scene.gauges is not None:
        g = scene.gauges
        for i, x in enumerate(g.positions):
            out.append(ChannelSpec(
                f"gauge/{i}", "gauges", "V",
                "quarter-bridge output of beam/strain/i, digitized; strain = 4 v / (GF (V_ex - 2 v))",
                common + (("position_m", repr(x)), ("gauge_factor", repr(g.gauge_factor)),
                          ("excitation_V", repr(g.excitation)), ("noise_V_rms", repr(g.noise)),
                          ("adc_range_V", repr(g.adc_range)), ("adc_bits", repr(g.adc_bits)),
                          ("input", f"beam/strain/{i}"))))
    return out


SAMPLE_BYTES = 8  # a sample as float64, the widest coding (ADC counts and compression only shrink it)
BLOCK_OVERHEAD_BYTES = 96  # a block's header, message record and index entry
SCENE_COPIES = 5  # the scene's TOML and description in the log's metadata and attachments
FIXED_LOG_BYTES = 1 << 18  # schemas, channel metadata, status messages, summary, footer


def estimated_log_bytes(scene: Scene, duration: float) -> int:
    """An upper estimate of the log ``duration`` seconds of ``scene`` write (bytes): every
    channel's samples at the widest coding, the blocks' overhead and the scene's copies."""
    samples = duration * scene.daq.sample_rate
    blocks = math.ceil(samples / scene.daq.block_size)
    per_channel = samples * SAMPLE_BYTES + blocks * BLOCK_OVERHEAD_BYTES
    text = len(scene.source.encode("utf-8")) + len(scene.description.encode("utf-8"))
    return int(len(channels(scene)) * per_channel + SCENE_COPIES * text + FIXED_LOG_BYTES)
