"""Markdown tables from the ``metrics.json`` files of runs: the demo's report, sweep summaries, benchmarks."""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path

from transdiff.metrics.depth import METRIC_NAMES

HEADERS = {
    "rmse": "RMSE",
    "rel": "REL",
    "mae": "MAE",
    "delta1.05": "δ1.05",
    "delta1.10": "δ1.10",
    "delta1.25": "δ1.25",
}


def read_metrics(run_dir: str | Path) -> dict:
    path = Path(run_dir) / "metrics.json"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no metrics.json (did the run finish?)")
    return json.loads(path.read_text())


def metrics_table(
    runs: Mapping[str, dict], stage: str = "test", region: str = "transparent", subset: str | None = None
) -> str:
    """One row per method: RMSE, REL, MAE (metres, 3 decimals) and the deltas (percent, 2 decimals), overall or
    on one dataset subset."""
    header = "| method | " + " | ".join(HEADERS[m] for m in METRIC_NAMES) + " | images |"
    lines = [header, "|" + "---|" * (len(METRIC_NAMES) + 2)]
    for name, metrics in runs.items():
        results = metrics[stage][region]
        overall = results["overall"] if subset is None else results["per_subset"][subset]
        cells = [
            f"{overall[m]:.3f}" if m in ("rmse", "rel", "mae") else f"{overall[m]:.2f}" for m in METRIC_NAMES
        ]
        lines.append(f"| {name} | " + " | ".join(cells) + f" | {overall['num_images']} |")
    return "\n".join(lines) + "\n"
