"""What the benchmark scripts share: where the repository and the public-format sample files are, how a report
is written."""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from transdiff.models.cleargrasp import ClearGraspBaseline

REPO = Path(__file__).resolve().parents[1]


def fixtures_dir() -> Path:
    """The public-format sample files: ``$TRANSDIFF_FIXTURES``, or ``shared/fixtures`` beside the repository."""
    return Path(os.environ.get("TRANSDIFF_FIXTURES", REPO.parent / "shared" / "fixtures"))


def fixture_frames() -> dict:
    """The ClearGrasp fixture frames by label (the real D435 frame, the Blender frame): those that are there."""
    # imported here: a bench that only needs REPO (one that runs the CLI in subprocesses) loads no torch
    from transdiff.data.cleargrasp import ClearGrasp

    folder = fixtures_dir() / "cleargrasp"
    if not folder.is_dir():
        return {}
    frames = {
        label: ClearGrasp(folder, "test", subsets=[subset])
        for subset, label in (("real-*", "real D435 fixture frame"), ("synthetic-*", "Blender fixture frame"))
    }
    return {label: f for label, f in frames.items() if len(f)}


def priors_baseline(checkpoint: Path, parser: argparse.ArgumentParser) -> ClearGraspBaseline:
    """ClearGrasp (priors + global optimization) with a priors checkpoint, loaded now; a missing file is a usage
    error of the bench."""
    from transdiff.models.cleargrasp import ClearGraspBaseline

    if not checkpoint.is_file():
        parser.error(f"{checkpoint}: no such priors checkpoint")
    model = ClearGraspBaseline(priors_checkpoint=str(checkpoint))
    model.setup("predict")
    return model


def refuse_missing_paths(parser: argparse.ArgumentParser, paths: dict[str, Path | None]) -> None:
    """A usage error for the first flag whose path (given, not None) does not exist."""
    for flag, path in paths.items():
        if path is not None and not path.exists():
            parser.error(f"{flag} {path}: not found")


def write_report(out: Path, heading: str, table: list[str], name: str, results: dict) -> None:
    """``out``/REPORT.md (``heading``, then the ``table``'s lines) and ``out``/``name`` (``results`` as JSON),
    each whole or not at all; the report printed."""
    from transdiff.io import write_atomic

    text = heading + "\n\n" + "\n".join(table) + "\n"
    out.mkdir(parents=True, exist_ok=True)
    write_atomic(out / "REPORT.md", lambda tmp: tmp.write_text(text))
    write_atomic(out / name, lambda tmp: tmp.write_text(json.dumps(results, indent=1)))
    print(text)
