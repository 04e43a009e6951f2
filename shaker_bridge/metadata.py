"""What a log says about itself: scene, every derived parameter, versions (MCAP metadata)."""

from __future__ import annotations

import dataclasses
import json
import platform
from importlib import metadata as importlib_metadata

from . import layout
from .pacing import Pacing
from .scene_beam import plant_modal_system, plant_model, substeps_per_sample
from .scene import Scene

PACKAGES = ("granbeam", "numpy", "scipy", "numba", "eclipse-zenoh", "mcap", "fmpy", "zstandard")


def versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for name in PACKAGES:
        try:
            out[name] = importlib_metadata.version(name)
        except importlib_metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def plant_parameters(scene: Scene) -> dict:
    """The oscillator the plant integrates, its scaled form and the beam geometry (SI)."""
    oscillator, system = plant_model(scene.plant, scene.gauges)
    scaled = oscillator.scaled()
    substeps = substeps_per_sample(scene.plant, scene.daq.sample_rate)
    return {
        "modal_oscillator": dataclasses.asdict(oscillator),
        "scaled_oscillator": dataclasses.asdict(scaled),
        "natural_frequency_rad_s": oscillator.natural_frequency,
        "saddle_amplitude_m": oscillator.saddle_amplitude,
        "drive_position_m": system.drive_position,
        "drive_factor": system.drive_factor,
        "mode": system.mode,
        "beam": dataclasses.asdict(system.beam),
        "gauge_positions_m": list(system.gauge_positions),
        "strain_factors_per_m": list(system.strain_factors()),
        "solver_step_s": 1.0 / scene.daq.sample_rate / substeps,
        "substeps_per_sample": substeps,
        "memory": "fast",
        "tolerance": scene.plant.tolerance,
        "force_hold": "linear between DAQ samples",
    } | _modes_parameters(scene)


def _modes_parameters(scene: Scene) -> dict:
    """The modal system the plant integrates (N modes, one included) and what its beam
    channels hold."""
    modal, _, projection = plant_modal_system(scene.plant, scene.gauges)
    return {
        "modes": modal.n_modes,
        "modal_system": {
            "modal_mass": modal.modal_mass.tolist(), "modal_damping": modal.modal_damping.tolist(),
            "modal_stiffness": modal.modal_stiffness.tolist(),
            "natural_frequencies_rad_s": modal.natural_frequencies.tolist(),
            "fractional_coefficient": modal.fractional_coefficient, "order": modal.order,
            "drive_factors": modal.drive_factors.tolist(),
            "cubic_coupling_1111": float(modal.cubic_coupling[0, 0, 0, 0])},
        "midspan_factors": projection.midspan_factors.tolist(),
        "modal_strain_factors_per_m": projection.strain_factors.tolist(),
        "beam_channel": "beam/displacement = midspan deflection w(L/2) (m), summed over the modes",
        "strain_channels": list(layout.strain_channels(scene)),
        "gauge_input": "gauge/i digitizes beam/strain/i (m/m)",
    }


def run_metadata(scene: Scene, pacing: Pacing, duration: float, extra: dict | None = None) -> dict[str, dict[str, str]]:
    """MCAP metadata records: name -> {key: string}."""
    program_levels = [{"amplitude_V": a, "hold_s": h, "force_N": a * scene.force_per_volt, "frequency_hz": f}
                      for a, h, f in zip(scene.program.amplitudes, scene.program.holds,
                                         scene.program.level_frequencies())]
    run = {"pacing": pacing.value, "duration_s": repr(duration), "prefix": scene.rig.prefix,
           "time_base": "log_time = virtual DAQ time in ns from the start of the run",
           "sample_rate_hz": repr(scene.daq.sample_rate), "block_size": str(scene.daq.block_size),
           "force_per_volt_N_per_V": repr(scene.force_per_volt),
           "program_levels": json.dumps(program_levels),
           "channels": json.dumps([c.name for c in layout.channels(scene)]),
           "nodes": json.dumps([n.name for n in layout.nodes(scene)])}
    if extra:
        run.update({k: v if isinstance(v, str) else json.dumps(v) for k, v in extra.items()})
    return {
        "scene": {"name": scene.name, "description": scene.description, "toml": scene.source},
        "parameters": {"scene": json.dumps(scene.to_dict()), "plant": json.dumps(plant_parameters(scene))},
        "versions": versions(),
        "run": run,
    }
