"""The scene most rig tests run: the default scene's scaled route to chaos, with levels of their own."""

from __future__ import annotations

from collections.abc import Sequence

ROUTE_FREQUENCY = 260.4  # Hz: Omega = 0.8 of the beam's first mode, as in shaker_bridge/default_scene.toml


def route_scene(name: str, amplitudes: Sequence[float], holds: Sequence[float], sections: str = "",
                frequency: float = ROUTE_FREQUENCY) -> str:
    """Scene TOML named ``name``: the default scene's plant (the study's scaled damping, bead
    coefficient and order on the rig's beam: 2 zeta = 0.4, b = 0.1, q = 1.1, docs/model.md
    section 6) driven at ``frequency`` (Hz) through generator levels ``amplitudes`` (V) held
    ``holds`` (s), then ``sections``: the TOML of the other parts (daq, chain, gauges, rig)."""
    return (f'[scene]\nname = "{name}"\n[plant]\norder = 1.1\ndamping_ratio = 0.2\nfractional = 0.1\n'
            f"[program]\nfrequency = {frequency}\namplitudes = {list(amplitudes)}\nholds = {list(holds)}\n"
            + sections)
