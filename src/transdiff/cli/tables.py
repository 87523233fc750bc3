"""``transdiff-tables``: the paper's tables from the ``metrics.json`` of runs and sweeps (:mod:`transdiff.report`).

    transdiff-tables outputs/train/multiruns/<stamp> [outputs/eval/runs/<stamp> ...]

Prints the Markdown and writes it to ``<first directory>/tables.md``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from transdiff.io import write_atomic
from transdiff.report import paper_tables

PROG = "transdiff-tables"


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit status (0 ok, 1 no usable metrics.json, 2 bad usage)."""
    parser = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n", 1)[0])
    parser.add_argument("dirs", nargs="+", type=Path, help="run or Hydra multirun directories to search")
    args = parser.parse_args(argv)
    try:
        markdown = paper_tables(args.dirs)
    except (FileNotFoundError, ValueError) as error:
        print(f"{PROG}: error: {error}", file=sys.stderr)
        return 1
    path = write_atomic(args.dirs[0] / "tables.md", lambda tmp: tmp.write_text(markdown))
    print(markdown)
    print(f"wrote {path}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
