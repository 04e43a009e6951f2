"""``granbeam fmu build --parameters PARAMS.toml``: the file's bead load and damping become the
start values of both runtimes (native and python), built and run by fmpy.

Reference: the fast solver called directly with those values
(``reference_check.native_outputs``: the same ``Solver.run`` calls the FMU makes), to
``SAME_CALLS`` = 1e-9 of each output's peak, the tolerance of tests/test_fmu.py (round-off
only). The load is far from the preset's, so an FMU that ignored the file would differ by
order one (checked against the default values).
"""

from __future__ import annotations

import pytest

from granbeam.analysis.cli import main
from granbeam.fmu_model.fmu.reference_check import (
    default_values,
    fmu_start_values,
    max_deviation,
    native_outputs,
    run_fmpy,
)

pytestmark = pytest.mark.integration

DT = 5e-5  # s: 20 kHz communication, as tests/test_fmu.py
SAME_CALLS = 1e-9
F0 = 2.0  # N
STEPS = 60

PARAMETERS = """\
# a load of another depth, q far from the preset's 1.493
[load]
linear_stiffness = 3.1e6
cubic_stiffness = -2.2e15
order = 1.3
viscous_coefficient = 30.0

[damping]
modal = 4.0
"""
VALUES = {"load.linear_stiffness": 3.1e6, "load.cubic_stiffness": -2.2e15, "load.order": 1.3,
          "load.viscous_coefficient": 30.0, "damping.modal": 4.0}


@pytest.mark.parametrize("runtime", ["native", "python"])
def test_fmu_built_with_parameters_runs_the_file_values(runtime, tmp_path):
    params = tmp_path / "params.toml"
    params.write_text(PARAMETERS)
    out = tmp_path / "beam.fmu"
    # --set after --parameters overrides: the order from the file is replaced
    assert main(["fmu", "build", "--runtime", runtime, "--out", str(out), "--parameters", str(params),
                 "--set", "load.order=1.35"]) == 0
    expected = {**VALUES, "load.order": 1.35}
    start = fmu_start_values(out)
    for name, value in expected.items():
        assert start[name] == pytest.approx(value, rel=1e-15), name
    got = run_fmpy(out, {"source.F0": F0}, [DT] * STEPS)
    reference = native_outputs(default_values({**expected, "source.F0": F0}), [DT] * STEPS)
    assert max_deviation(got, reference) <= SAME_CALLS
    preset = native_outputs(default_values({"source.F0": F0}), [DT] * STEPS)
    assert max_deviation(got, preset) > 1e-2  # the file's load, not the preset's


@pytest.mark.parametrize("text, expected", [
    ("[load]\norder = 2.5\n", "load.order = 2.5 is out of range"),
    ("[load]\nordr = 1.5\n", "load.ordr"),
    ("[bead]\norder = 1.5\n", "bead"),
    ("[load]\norder = 'x'\n", "a number"),
    ("[load\n", "a TOML file"),
])
def test_bad_parameters_file_exits_2_with_one_line(text, expected, tmp_path, capsys):
    params = tmp_path / "params.toml"
    params.write_text(text)
    out = tmp_path / "beam.fmu"
    with pytest.raises(SystemExit) as exit_info:
        main(["fmu", "build", "--out", str(out), "--parameters", str(params)])
    err = capsys.readouterr().err
    assert exit_info.value.code == 2 and err.count("\n") == 1 and "--parameters" in err and expected in err, err
    assert not out.exists()
