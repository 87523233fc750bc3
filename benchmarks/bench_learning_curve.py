"""Does more data still pay? The refined depth's glass error against the priors' training frames and steps.

The glass error of the whole stack follows the refined depth (TransDiff corrects it by under a millimetre), and
the refined depth follows the geometry priors, so the learning curve that says where more data pays is the priors'.
Each curve is one priors training (``transdiff-train experiment=priors data.train_frames=N``) with checkpoints
saved along the way (a ``ModelCheckpoint`` with ``every_n_train_steps``); each checkpoint is evaluated as ClearGrasp
(its priors, then the global optimization) on the test split of ``--data``, per glass.

A training with a kept checkpoint every 77 steps (``conf/callbacks/learning_curve.yaml``): ``transdiff-train
experiment=priors callbacks=learning_curve data=synthetic data.train_frames=175 trainer.max_steps=462
"model.net.widths=[16,32,64,128]" model.use_raw_depth=true hydra.run.dir=outputs/lc/priors-175`` (the network of
``conf/stages/cpu.yaml``'s priors stage).

Run: ``python benchmarks/bench_learning_curve.py --curve 175=outputs/lc/priors-175/steps --curve
700=outputs/lc/priors-700/steps [--curve 336=weights/candidates/priors-462.ckpt] --data data/synthetic-cpu --out
outputs/lc/curve``. A curve is ``FRAMES=<folder of .ckpt or one .ckpt>``; a checkpoint's steps are read from the
file. Each evaluation is kept in ``<out>/<frames>-<steps>/`` (a rerun evaluates only what is new). Prints the
table, writes ``<out>/learning_curve.md`` and ``<out>/learning_curve.png``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import torch
from common import REPO

from transdiff.io import write_atomic

COLUMNS = (
    "median glass error (cm)",
    "within 1 cm (%)",
    "worse than 5 cm (%)",
    "transparent RMSE (m)",
    "δ1.05 (%)",
)


def parse_curve(text: str) -> tuple[int, list[Path]]:
    frames, _, where = text.partition("=")
    if not frames.isdigit() or not where:
        raise argparse.ArgumentTypeError(f"--curve takes FRAMES=<folder or .ckpt>, got {text!r}")
    path = Path(where)
    checkpoints = sorted(path.glob("*.ckpt")) if path.is_dir() else [path]
    if not checkpoints or not all(c.is_file() for c in checkpoints):
        raise argparse.ArgumentTypeError(f"--curve {text}: no checkpoint at {path}")
    return int(frames), checkpoints


def eval_overrides(checkpoint: Path, data: Path, folder: Path) -> list[str]:
    """``transdiff-eval``'s overrides for these priors: ClearGrasp without the uncertainty (not wanted here, and
    0.1-0.5 s a frame), paths quoted (a checkpoint's name may hold ``=``)."""
    return [
        "model=cleargrasp",
        "data=synthetic",
        f"data.root='{data.resolve()}'",
        f"checkpoints.priors='{checkpoint.resolve()}'",
        "model.uncertainty_modes=0",
        f"hydra.run.dir='{folder.resolve()}'",
    ]


def evaluate(checkpoint: Path, data: Path, folder: Path, threads: int) -> dict:
    """The ClearGrasp evaluation of these priors (``transdiff-eval``), run once: its ``metrics.json``. A folder
    that holds the evaluation of other priors or data is refused, not reused."""
    metrics = folder / "metrics.json"
    if not metrics.is_file():
        command = [sys.executable, "-m", "transdiff.cli.evaluate", *eval_overrides(checkpoint, data, folder)]
        threads_env = {"OMP_NUM_THREADS": str(threads), "MKL_NUM_THREADS": str(threads)}
        subprocess.run(command, check=True, cwd=REPO, env={**os.environ, **threads_env})
    result = json.loads(metrics.read_text())
    held = (result["model_config"].get("priors_checkpoint"), result["data_root"])
    if held != (str(checkpoint.resolve()), str(data.resolve())):
        raise SystemExit(f"{folder} holds the evaluation of {held[0]} on {held[1]}: pass another --out")
    return result


def row(metrics: dict) -> tuple[float, ...]:
    glass, pixels = metrics["test_glass"]["overall"], metrics["test"]["transparent"]["overall"]
    return (
        100 * glass["median_error"],
        glass["under_1cm"],
        glass["over_5cm"],
        pixels["rmse"],
        pixels["delta1.05"],
    )


def plot(points: dict[int, list[tuple[int, tuple[float, ...]]]], path: Path) -> None:
    figure, axes = plt.subplots(1, 2, figsize=(10, 4))
    for frames, curve in sorted(points.items()):
        steps = [s for s, _ in curve]
        axes[0].plot(steps, [values[0] for _, values in curve], "o-", label=f"{frames} frames")
        axes[1].plot(steps, [values[2] for _, values in curve], "o-", label=f"{frames} frames")
    for axis, column in zip(axes, (COLUMNS[0], COLUMNS[2]), strict=True):
        axis.set_xlabel("priors training steps (batch 8)")
        axis.set_ylabel(column)
        axis.grid(alpha=0.3)
        axis.legend()
    figure.suptitle("refined depth (priors + global optimization), test split, per glass")
    figure.tight_layout()
    write_atomic(path, lambda tmp: figure.savefig(tmp, format="png", dpi=100))
    plt.close(figure)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--curve", type=parse_curve, action="append", required=True)
    parser.add_argument("--data", type=Path, default=REPO / "data" / "synthetic-cpu")
    parser.add_argument("--out", type=Path, default=REPO / "outputs" / "learning_curve")
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()

    points: dict[int, list[tuple[int, tuple[float, ...]]]] = {}
    for frames, checkpoints in args.curve:
        for checkpoint in checkpoints:
            steps = int(torch.load(checkpoint, map_location="cpu", weights_only=False)["global_step"])
            metrics = evaluate(checkpoint, args.data, args.out / f"{frames}-{steps}", args.threads)
            points.setdefault(frames, []).append((steps, row(metrics)))
    for curve in points.values():
        curve.sort()

    lines = [
        "| training frames | steps | " + " | ".join(COLUMNS) + " |",
        "|---:|---:|" + "---:|" * len(COLUMNS),
    ]
    for frames, curve in sorted(points.items()):
        for steps, values in curve:
            figures = " | ".join(
                f"{v:.4f}" if c.endswith("(m)") else f"{v:.2f}" for c, v in zip(COLUMNS, values, strict=True)
            )
            lines.append(f"| {frames} | {steps} | {figures} |")
    table = "\n".join(lines) + "\n"
    print(table)
    args.out.mkdir(parents=True, exist_ok=True)
    write_atomic(
        args.out / "learning_curve.md",
        lambda tmp: tmp.write_text(f"# Learning curve of the priors\n\n{table}"),
    )
    plot(points, args.out / "learning_curve.png")
    print(f"wrote {args.out / 'learning_curve.md'} and {args.out / 'learning_curve.png'}")


if __name__ == "__main__":
    main()
