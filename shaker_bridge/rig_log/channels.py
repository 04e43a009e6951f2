"""Which coding, preview and metadata each channel of a scene gets in the log.

Instrument channels (the gauges: digitized by the DAQ's ADC) are stored as
integer ADC counts, delta-coded, scale = one LSB (V), offset 0. Model channels
are float32 where that resolution (6e-8 relative) is far below what the
replay resolves (the generator command, the amplifier current, the force
sensor's voltage with its 1e-4 V noise), and float64 where the replay needs
the exact value: the beam's deflection and strains (compared with the solver
at 1e-9 relative) and the force into the beam (the plant is re-run from it).
"""

from __future__ import annotations

from .. import layout
from ..scene import Scene
from .codec import F32, F64, Coding, SampleCoding

PREVIEW_RATE_HZ = 1000.0


def codings(scene: Scene) -> dict[str, Coding]:
    """Channel name -> how its samples are stored (see the module docstring)."""
    force = layout.force_channel(scene)
    out: dict[str, Coding] = {}
    for spec in layout.channels(scene):
        name = spec.name
        if name.startswith("gauge/") and scene.gauges is not None:
            out[name] = Coding(SampleCoding.COUNTS, scale=scene.gauges.adc_step, offset=0.0)
        elif name == force or name.startswith("beam/"):
            out[name] = F64
        else:
            out[name] = F32
    return out


def instruments(scene: Scene) -> tuple[str, ...]:
    """Channels read by the rig's instruments (the previewed ones): gauges and force sensor."""
    return tuple(s.name for s in layout.channels(scene)
                 if s.name.startswith("gauge/") or s.name == "force_sensor/voltage")


def preview_topic(prefix: str, channel: str) -> str:
    return f"{prefix}/preview/{channel}"


def level_topic(prefix: str) -> str:
    return f"{prefix}/events/level"
