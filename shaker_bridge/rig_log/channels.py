"""Which coding, preview and metadata each channel of a scene gets in the log.

The coding follows the channel's kind (its name pattern), so a channel a new
plant publishes gets its kind's coding (docs/logs.md, "Samples"):

- instrument channels the DAQ's ADC digitises (``gauge/<i>``): the ADC counts
  themselves, delta-coded, scale = one LSB (V), offset 0, lossless;
- the generator, amplifier, exciter and force sensor channels (V, A, N):
  fixed point at 2**-20 of the channel's nominal peak at the program's largest
  level (a 24-bit DAQ with 16x headroom): 1e-6 relative, 100x below the 1e-4
  the replay's level finder and force fit resolve, and 600x below the force
  sensor's own noise (1e-4 V) on the default scene;
- the beam's channels (``beam/displacement``, ``beam/strain/<i>``): fixed point
  at 2**-22 of the saddle (the beam escapes beyond it) in metres, or of the
  strain the first mode gives at the saddle at that gauge: 2e-7 of the default
  scene's deflection, 400x below the 1e-4 period tolerance of the replay's
  noise-free classification (analysis/classify.py);
- anything else, or a scale the scene cannot give: float32 (6e-8 relative).

No channel needs float64: the replay fits, classifies and takes spectra at
1e-4 .. 1e-6; only tests compared values at 1e-9 (they now allow the step).
"""

from __future__ import annotations

import re

from .. import layout
from ..scene_beam import plant_model
from ..scene import Scene
from .codec import F32, Coding, SampleCoding

PREVIEW_RATE_HZ = 1000.0
CHAIN_STEP = 2.0**-20  # of the channel's nominal peak at the largest level
BEAM_STEP = 2.0**-22  # of the saddle (m) or the first mode's strain there

_STRAIN = re.compile(r"beam/strain/(\d+)$")


def _fixed(step: float) -> Coding:
    return Coding(SampleCoding.COUNTS, scale=step, quantise=True) if step > 0.0 else F32


def chain_peaks(scene: Scene) -> dict[str, float]:
    """Nominal peak of each generator / amplifier / exciter / force sensor channel at the
    program's largest level (V, A, N, V)."""
    volts = max(abs(a) for a in scene.program.amplitudes)
    peaks = {"generator/command": volts}
    if scene.amplifier is not None:
        peaks["amplifier/current"] = volts * scene.amplifier.gain
    if scene.exciter is not None:
        peaks["exciter/force"] = volts * scene.force_per_volt
    if scene.force_sensor is not None:
        peaks["force_sensor/voltage"] = volts * scene.force_per_volt * scene.force_sensor.sensitivity
    return peaks


def codings(scene: Scene) -> dict[str, Coding]:
    """Channel name -> how its samples are stored (see the module docstring)."""
    peaks = chain_peaks(scene)
    oscillator, system = plant_model(scene.plant, scene.gauges)
    saddle = oscillator.saddle_amplitude
    factors = system.strain_factors() if scene.gauges is not None else ()
    out: dict[str, Coding] = {}
    for spec in layout.channels(scene):
        name = spec.name
        strain = _STRAIN.match(name)
        if name.startswith("gauge/") and scene.gauges is not None:
            out[name] = Coding(SampleCoding.COUNTS, scale=scene.gauges.adc_step, offset=0.0)
        elif name in peaks:
            out[name] = _fixed(CHAIN_STEP * peaks[name])
        elif name == "beam/displacement":
            out[name] = _fixed(BEAM_STEP * saddle)
        elif strain is not None and int(strain.group(1)) < len(factors):
            out[name] = _fixed(BEAM_STEP * saddle * abs(factors[int(strain.group(1))]))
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
