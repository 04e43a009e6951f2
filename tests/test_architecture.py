"""docs/architecture.md names every module of the three packages, so a reader finds where each
thing lives (a module missing from it fails here, naming the module)."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PARTS = ("fmu_model", "shaker_bridge", "analysis")


def test_every_module_is_named_in_the_architecture_page():
    page = (ROOT / "docs" / "architecture.md").read_text()
    named = set(re.findall(r"`([\w/]+\.(?:py|c|h))", page))
    missing = []
    for part in PARTS:
        for source in sorted((ROOT / part).rglob("*")):
            if source.suffix not in (".py", ".c", ".h") or source.name == "__init__.py":
                continue
            if (source.parent / "LICENSE.txt").exists():  # third-party files kept as published (FMI headers)
                continue
            inside = source.relative_to(ROOT / part).as_posix()
            if not ({source.name, inside, f"{part}/{inside}"} & named):
                missing.append(f"{part}/{inside}")
    assert not missing, f"docs/architecture.md does not name: {', '.join(missing)}"
