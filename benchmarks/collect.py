"""Collect the benchmarks' own result files (RESULTS-*.md, each written by its benchmark with the
command that made it) into benchmarks/RESULTS.md.

    .venv/bin/python benchmarks/collect.py
"""

from __future__ import annotations

import datetime
import platform
from pathlib import Path

HERE = Path(__file__).parent
ORDER = ["solver", "modes", "fmu", "bridge", "replay", "route", "melnikov"]


def main() -> None:
    parts = {path.stem.removeprefix("RESULTS-"): path for path in HERE.glob("RESULTS-*.md")}
    names = [n for n in ORDER if n in parts] + sorted(set(parts) - set(ORDER))
    header = [
        "# Benchmark results",
        "",
        f"Collected {datetime.date.today().isoformat()} by `.venv/bin/python benchmarks/collect.py` from the",
        "files each benchmark writes (`benchmarks/RESULTS-<part>.md`); every section names the command",
        f"that made it. Machine: 2 cores, {platform.machine()}, shared with other jobs while these ran,",
        "so wall times vary by up to 2x between runs; the ratios in each table were measured side by",
        "side in the same run.",
        "",
        "Contents: " + ", ".join(f"[{n}](#{n})" for n in names),
        "",
    ]
    body = []
    for name in names:
        body += [f'<a id="{name}"></a>', "", parts[name].read_text().strip(), ""]
    (HERE / "RESULTS.md").write_text("\n".join(header + body))


if __name__ == "__main__":
    main()
