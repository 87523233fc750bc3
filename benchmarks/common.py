"""What the benchmark scripts share: where the repository and the public-format sample files are."""

from __future__ import annotations

import os
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def fixtures_dir() -> Path:
    """The public-format sample files: ``$TRANSDIFF_FIXTURES``, or ``shared/fixtures`` beside the repository."""
    return Path(os.environ.get("TRANSDIFF_FIXTURES", REPO.parent / "shared" / "fixtures"))
