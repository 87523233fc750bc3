"""``make demo``: the platform end to end on data it makes itself, in a few minutes on a laptop CPU.

Writes a toy set in ClearGrasp's layout, trains the regression baseline, evaluates it and the raw sensor depth
on the test split, and writes ``outputs/demo/REPORT.md`` with the metrics table and a picture of predictions.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import time
from pathlib import Path

from transdiff.io import write_atomic
from transdiff.report import metrics_table, read_metrics


def _run(module: str, *overrides: str) -> None:
    command = [sys.executable, "-m", f"transdiff.cli.{module}", *overrides]
    print("+", " ".join(command[2:]), flush=True)
    subprocess.run(command, check=True)


def main(argv: list[str] | None = None) -> Path:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument(
        "--out", type=Path, default=Path("outputs/demo"), help="demo folder (default outputs/demo)"
    )
    parser.add_argument("--epochs", type=int, default=15, help="training epochs of the regression baseline")
    args = parser.parse_args(argv)
    out = args.out.resolve()
    started = time.perf_counter()
    data = ["data=toy", f"data.root={out / 'data'}"]
    for run in ("regression", "raw"):
        shutil.rmtree(out / run, ignore_errors=True)  # a demo run starts clean; the generated data is kept
    _run(
        "train",
        "experiment=smoke",
        *data,
        f"trainer.max_epochs={args.epochs}",
        f"hydra.run.dir={out / 'regression'}",
    )
    _run("evaluate", "model=raw", *data, f"hydra.run.dir={out / 'raw'}")
    runs = {
        "raw sensor depth": read_metrics(out / "raw"),
        "regression (UNet)": read_metrics(out / "regression"),
    }
    panel = sorted((out / "regression" / "panels").glob("test_*.png"))[-1]
    shutil.copyfile(panel, out / "predictions.png")
    seconds = time.perf_counter() - started
    report = f"""# TransDiff platform demo

Data: {runs["raw sensor depth"]["test"]["transparent"]["overall"]["num_images"]} toy test frames in ClearGrasp's
layout under `{out / "data"}` (analytic glass shapes on a table, sensor failures on glass).
Took {seconds:.0f} s on this machine.

## Test split, transparent pixels (metres; δ in %)

{metrics_table(runs, region="transparent")}
## Test split, all pixels with ground truth

{metrics_table(runs, region="all")}
## Predictions of the regression baseline

RGB, raw depth, prediction, ground truth and error on the first test frames:

![predictions](predictions.png)

Runs: `regression/` (training run: checkpoints, CSV log, panels, metrics.json) and `raw/` (evaluation run).
"""
    path = write_atomic(out / "REPORT.md", lambda tmp: tmp.write_text(report))
    print(report)
    print(f"wrote {path}")
    return path


if __name__ == "__main__":
    main()
