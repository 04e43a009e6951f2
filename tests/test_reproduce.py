"""``granbeam reproduce --quick``: every figure it lists is drawn, and its table holds the study's
reference numbers (granbeam.analysis.study_reference) to the tolerances the suite already holds
them to: the route at q = 1.1 and its threshold (tests/test_route.py), the Melnikov values
(docs/melnikov.md, checked by quadrature in tests/test_melnikov.py), the escape of the identified
load at 350 Hz (tests/test_figures.py). The command runs as a user runs it, in a subprocess."""

from __future__ import annotations

import json
import subprocess
import sys

import matplotlib.image
import pytest

from granbeam.analysis import study_reference as ref
from granbeam.analysis.melnikov import preset_threshold
from granbeam.analysis.reproduce import FIGURES, FigureEntry, ReproduceOptions, reproduce
from granbeam.fmu_model import get_preset

PNG = b"\x89PNG\r\n\x1a\n"


def granbeam(*args, timeout=600):
    return subprocess.run([sys.executable, "-m", "granbeam", *args], capture_output=True, text=True,
                          timeout=timeout, stdin=subprocess.DEVNULL)


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("study")
    done = granbeam("reproduce", "--quick", "--out", str(out))
    assert done.returncode == 0, done.stderr
    return out, json.loads((out / "comparison.json").read_text())["rows"], done.stdout


def _row(rows, quantity):
    (row,) = [r for r in rows if r["quantity"] == quantity]
    return row


def test_every_listed_figure_is_drawn_with_its_caption(quick):
    out, _, stdout = quick
    page = (out / "report.md").read_text()
    assert [e.number for e in FIGURES] == [2, 3, 4, 5, 6, 8, 9, 10]
    for entry in FIGURES:
        assert f"### Figure {entry.number}\n\n{entry.caption}\n" in page
    images = [line[line.index("(") + 1:-1] for line in page.splitlines() if line.startswith("![")]
    assert len(images) >= len(FIGURES)
    for name in images:
        path = out / name
        assert path.read_bytes()[:8] == PNG
        assert matplotlib.image.imread(path).shape[0] > 200
    assert f"report: {out / 'report.md'}" in stdout


def test_the_route_at_q_1_1_is_the_studys(quick):
    _, rows, _ = quick
    for lv in ref.ROUTE_LEVELS:
        row = _row(rows, f"class at F1 = {lv.force:g}")
        assert row["agrees"] is True, row
        assert row["project"].split()[0] == lv.label
    threshold = _row(rows, ref.ROUTE_THRESHOLD.name)["value"]
    assert 0.4505 <= threshold <= 0.4525  # tests/test_route.py::test_threshold_cli_json


def test_melnikov_thresholds_are_the_printed_ones_and_lie_below(quick):
    _, rows, _ = quick
    for q in ReproduceOptions(quick=True).orders:
        row = _row(rows, f"Melnikov threshold F1 at q = {q:g}")
        library = preset_threshold(get_preset("validation", q), 0.8).modal_force
        assert row["value"] == pytest.approx(library, rel=1e-12)
        assert abs(row["value"] - ref.MELNIKOV_VALIDATION[q]) <= 1e-6  # printed to 6 digits
        numerical = _row(rows, f"numerical threshold F1 at q = {q:g}")
        assert numerical["agrees"] is True and numerical["value"] > row["value"]


def test_the_experiments_numbers(quick):
    _, rows, _ = quick
    melnikov = _row(rows, ref.EXPERIMENT_MELNIKOV.name)["value"]
    assert melnikov == pytest.approx(11.9675, abs=5e-5)  # docs/melnikov.md
    escape = _row(rows, ref.EXPERIMENT_ESCAPE.name)["value"]
    assert 27.0 <= escape <= 34.0  # tests/test_figures.py: no chaos before escape in 27 .. 34 N
    # the identified load stays period 1 at the study's levels (docs/model.md section 6)
    assert _row(rows, "class at F0 = 2.5 N")["agrees"] is True
    assert _row(rows, "model: first chaotic level at 350 Hz")["value"] is None
    band = _row(rows, "Melnikov F0 over the band")  # figure 10: rising with f, 350 Hz the experiment's value
    assert band["agrees"] is True and "350 Hz: 11.97 N" in band["project"]
    route = _row(rows, "classes along the level program (gauges)")
    assert route["agrees"] is True and _row(rows, "gauges in phase when chaotic")["agrees"] is True


def test_one_more_entry_adds_a_figure(tmp_path):
    """The figure list is a table: an entry with a number, caption and drawing function is all a
    new figure needs (drawn here without the study's computations)."""
    def draw(run, out):
        return FIGURES[0].draw(run, out)

    extra = FigureEntry(10, "An added figure.", draw)
    result = reproduce(tmp_path, ReproduceOptions(quick=True), figures=(extra, FIGURES[0]), table=False)
    page = result.page.read_text()
    assert page.index("### Figure 2") < page.index("### Figure 10\n\nAn added figure.")
    assert (tmp_path / "fig2_phase_portrait.png").read_bytes()[:8] == PNG


@pytest.mark.parametrize("inside, words", [("", "is a file"), ("sub", "cannot create the folder")])
def test_bad_out_exits_2_with_one_line(tmp_path, inside, words):
    """A file where the folder should be, or a folder that cannot be made (under a file: refused
    even to root), exits 2 with one line naming --out, before any work."""
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    target = blocker / inside if inside else blocker
    done = granbeam("reproduce", "--quick", "--out", str(target), timeout=60)
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "--out" in lines[0] and words in lines[0]
    assert blocker.read_text() == "not a folder"
