"""``python -m granbeam``: the ``granbeam`` command line."""

from granbeam.analysis.cli import main

if __name__ == "__main__":
    raise SystemExit(main())
