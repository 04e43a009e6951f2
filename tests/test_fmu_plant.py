"""The rig's FMU plant (``plant.kind = "fmu"``): the native FMU by default, ``PlantOutputs`` for every N.

Reference: the Python fast solver called directly (``reference_check.native_outputs``) with the
plant's own FMU values (``fmu_parameters``) and its force hold (the mean of the two
samples of each DAQ interval), so agreement is to round-off (1e-10 of each peak).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from granbeam.fmu_model.fmu.reference_check import default_values, native_outputs
from granbeam.shaker_bridge.fmu_plant import FmuPlant, fmu_parameters
from granbeam.shaker_bridge.plant_protocol import PlantOutputs
from granbeam.shaker_bridge.scene import PlantKind, default_scene

pytestmark = pytest.mark.integration

SAME_CALLS = 1e-10


@pytest.fixture(scope="module")
def prebuilt(default_fmu):
    return default_fmu("native")


def scene_plant(n_modes: int, fmu=None):
    scene = default_scene()
    spec = dataclasses.replace(scene.plant, kind=PlantKind.FMU, modes=n_modes,
                               drive_position=0.06 if n_modes > 1 else None, fmu=None if fmu is None else str(fmu))
    return scene, spec


@pytest.mark.parametrize("n_modes", [1, 3])
def test_plant_outputs_equal_the_solver_for_every_mode_count(tmp_path, prebuilt, n_modes):
    """One mode builds the FMU for the run (the native one, by default); three use a prebuilt one."""
    scene, spec = scene_plant(n_modes, None if n_modes == 1 else prebuilt)
    fs = scene.daq.sample_rate
    force = 6.0 * np.sin(2 * np.pi * scene.program.frequency * np.arange(400) / fs)
    plant = FmuPlant(spec, fs, scene.gauges, tmp_path)
    try:
        assert "native" in plant.describe()["fmu_generation_tool"]
        first = plant.process(force[:150])
        second = plant.process(force[150:])  # the held force carries over blocks
    finally:
        plant.close()
    assert isinstance(first, PlantOutputs) and len(first.strains) == len(scene.gauges.positions) == 3
    held = 0.5 * (force[1:] + force[:-1])
    reference = native_outputs(default_values(fmu_parameters(spec, fs, scene.gauges)), [1.0 / fs] * held.size,
                               held)
    for name, got in (("midspan.deflection", np.concatenate([first.midspan, second.midspan])),
                      ("bead_force", np.concatenate([first.bead_force, second.bead_force])),
                      *((f"strain[{i + 1}]", np.concatenate([first.strains[i], second.strains[i]]))
                        for i in range(3))):
        expected = np.concatenate([[0.0], reference[name]])  # the first sample is read at rest
        peak = np.max(np.abs(expected))
        assert peak > 0.0
        assert np.max(np.abs(got - expected)) <= SAME_CALLS * peak, name


def test_plant_escape_gives_nan_after_it(tmp_path, prebuilt):
    scene, spec = scene_plant(1, prebuilt)
    fs = scene.daq.sample_rate
    plant = FmuPlant(spec, fs, None, tmp_path)
    try:
        out = plant.process(np.full(2000, 40.0))  # far past the saddle's static force (about 6 N)
    finally:
        plant.close()
    assert plant.escaped and plant.t_escape is not None and out.strains == ()
    k = int(np.argmax(np.isnan(out.midspan)))
    assert 0 < k < 2000 and np.all(np.isnan(out.midspan[k:])) and np.all(np.isfinite(out.midspan[:k]))


def test_more_gauges_than_the_fmu_outputs_are_refused(tmp_path, prebuilt):
    from granbeam.fmu_model.errors import ParameterError

    scene, spec = scene_plant(1, prebuilt)
    gauges = dataclasses.replace(scene.gauges, positions=(0.05, 0.08, 0.11, 0.14))
    with pytest.raises(ParameterError, match="at most 3 gauges"):
        FmuPlant(spec, scene.daq.sample_rate, gauges, tmp_path)
