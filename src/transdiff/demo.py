"""``make demo``: the platform end to end on data it makes itself, within minutes on a laptop CPU.

Generates a small synthetic set (physically based glass renders, simulated sensor depth), trains the regression
baseline and TransDiff (depth autoencoder, refined-depth cache from the global optimization with ground-truth
priors, latent diffusion), evaluates them, the raw sensor depth and the ClearGrasp global optimization with
ground-truth priors on test-known and test-novel, and writes ``outputs/demo/REPORT.md`` with the metrics tables,
a contact sheet of the data and pictures of predictions, and runs the grasp benchmark on a few scenes.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

from transdiff.io import write_atomic
from transdiff.report import glass_table, metrics_table, read_metrics


def _run(module: str, *overrides: str) -> None:
    command = [sys.executable, "-m", f"transdiff.cli.{module}", *overrides]
    print("+", " ".join(command[2:]), flush=True)
    subprocess.run(command, check=True)


def _tables(runs: dict[str, dict]) -> str:
    sections = []
    for subset, title in (("test-known", "shapes seen in training"), ("test-novel", "shapes never seen")):
        sections.append(
            f"### {subset} ({title}), transparent pixels\n\n{metrics_table(runs, subset=subset)}\n"
            f"Per glass object:\n\n{glass_table(runs, subset=subset)}"
        )
    sections.append(
        f"### all test frames, every pixel with ground truth\n\n{metrics_table(runs, region='all')}"
    )
    return "\n".join(sections)


def _transdiff(out: Path, data: list[str], epochs: int) -> None:
    """The diffusion stage: autoencoder, refined-depth cache (ground-truth priors), then the diffusion."""
    demo_data = ["data=synthetic", "data.image_size=[120,160]", *data]
    small = [*demo_data, "logger=csv", "data.num_workers=2"]
    _run(
        "train",
        "experiment=autoencoder",
        *small,
        "trainer.max_epochs=6",
        f"hydra.run.dir={out / 'autoencoder'}",
    )
    oracle = ["model.refiner.oracle=true", "model.refiner.priors_checkpoint=null"]
    _run(
        "refine",
        "model=cleargrasp_oracle",
        *demo_data,
        f"out_dir={out / 'refined'}",
        f"hydra.run.dir={out / 'refine'}",
    )
    _run(
        "train",
        "experiment=transdiff",
        *small,
        *oracle,
        f"checkpoints.autoencoder={_checkpoint(out / 'autoencoder')}",
        f"data.refined_cache={out / 'refined'}",
        f"trainer.max_epochs={epochs}",
        "trainer.check_val_every_n_epoch=10",
        f"hydra.run.dir={out / 'transdiff'}",
    )


def _checkpoint(run: Path) -> Path:
    """The run's best checkpoint, or its last when it never validated (a short demo)."""
    return Path(read_metrics(run).get("best_checkpoint") or run / "checkpoints" / "last.ckpt")


def _grasp(out: Path, data_dir: Path, scenes: int) -> str:
    """The grasp benchmark on a few scenes of the demo's glasses at its resolution: ground truth and TransDiff
    (sensor depth kept off the predicted glass); returns the grasp table."""
    _run(
        "grasp",
        "-m",
        "method=ground_truth,transdiff",
        f"num_scenes={scenes}",
        "benchmark.scene.width=160",
        "benchmark.scene.height=120",
        "benchmark.scene.variants_per_shape=2",  # the demo profile's known glasses
        "benchmark.spp=16",
        f"benchmark.cache_dir={data_dir / '.cache'}",
        f"sources.transdiff.checkpoint={_checkpoint(out / 'transdiff')}",
        f"hydra.sweep.dir={out / 'grasp'}",
    )
    return (out / "grasp" / "grasp_table.md").read_text()


def main(argv: list[str] | None = None) -> Path:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument(
        "--out", type=Path, default=Path("outputs/demo"), help="demo folder (default outputs/demo)"
    )
    parser.add_argument(
        "--scenes", type=int, help="synthetic scenes to generate (default: the demo profile's)"
    )
    parser.add_argument("--epochs", type=int, default=15, help="training epochs of the regression baseline")
    parser.add_argument("--diffusion-epochs", type=int, default=15, help="training epochs of TransDiff")
    parser.add_argument("--grasp-scenes", type=int, default=3, help="grasp benchmark scenes (0: skip it)")
    args = parser.parse_args(argv)
    out = args.out.resolve()
    started = time.perf_counter()
    data_dir = out / "data"
    _run(
        "generate",
        "profile=demo",
        *([f"num_scenes={args.scenes}"] if args.scenes else []),
        f"out_dir={data_dir}",
        f"hydra.run.dir={out / 'generate'}",
    )
    generated = time.perf_counter()
    scenes = json.loads((data_dir / "manifest.json").read_text())["num_scenes"]
    data = [f"data.root={data_dir}"]
    for run in (
        "regression",
        "raw",
        "cleargrasp_oracle",
        "autoencoder",
        "refine",
        "refined",
        "transdiff",
        "grasp",
    ):
        shutil.rmtree(out / run, ignore_errors=True)  # a demo run starts clean; the generated data is kept
    _run(
        "train",
        "experiment=demo",
        *data,
        f"trainer.max_epochs={args.epochs}",
        f"hydra.run.dir={out / 'regression'}",
    )
    for baseline in ("raw", "cleargrasp_oracle"):
        _run(
            "evaluate",
            f"model={baseline}",
            "data=synthetic",
            "data.image_size=[120,160]",
            *data,
            f"hydra.run.dir={out / baseline}",
        )
    _transdiff(out, data, args.diffusion_epochs)
    runs = {
        "raw sensor depth": read_metrics(out / "raw"),
        "ClearGrasp global optimization, ground-truth priors": read_metrics(out / "cleargrasp_oracle"),
        "regression (UNet)": read_metrics(out / "regression"),
        "TransDiff (ground-truth priors, 20 DDIM steps, median of 5)": read_metrics(out / "transdiff"),
    }
    shutil.copyfile(sorted((out / "regression" / "panels").glob("test_*.png"))[-1], out / "predictions.png")
    shutil.copyfile(sorted((out / "transdiff" / "panels").glob("test_*.png"))[-1], out / "transdiff.png")
    uncertainty = read_metrics(out / "transdiff")["test_uncertainty"]["overall"]
    grasping = (
        _grasp(out, data_dir, args.grasp_scenes) if args.grasp_scenes else "Skipped (`--grasp-scenes 0`).\n"
    )
    shutil.copyfile(data_dir / "contact_sheet.png", out / "samples.png")
    finished = time.perf_counter()
    report = f"""# TransDiff platform demo

{scenes} synthetic scenes generated under `{data_dir}` in {generated - started:.0f} s (glassware dropped on a
table by PyBullet, rendered with Mitsuba 3, depth from a simulated sensor), then training and evaluation at 160x120
in {finished - generated:.0f} s. Metres for RMSE/REL/MAE, percent for δ.

{_tables(runs)}
## The data

RGB, raw sensor depth, ground truth, transparent mask, normals and boundaries (red occlusion, blue contact):

![samples](samples.png)

## Predictions of the regression baseline

![predictions](predictions.png)

## Predictions of TransDiff

Its uncertainty (the spread of 5 chains and the refined depth's own) ranks its errors: AUSE of RMSE
{uncertainty["ause_rmse"]:.4f} m against {uncertainty["ause_rmse_random"]:.4f} m for a random ranking
({uncertainty["num_images"]} images).

![transdiff](transdiff.png)

## Grasping in simulation

{args.grasp_scenes} seeded scenes of the demo's glasses in PyBullet, a free-floating Panda hand, the antipodal
planner on the depth of each method (`grasp/<n>/`: attempts.csv, strips/ pictures). At 160x120 and after a
demo-sized training these rates say only that the loop runs; `make grasp` at 320x240 gives the benchmark.

{grasping}
Runs: `regression/`, `autoencoder/`, `transdiff/` (trainings: checkpoints, CSV log, panels, metrics.json),
`refined/` (the refined-depth cache), `raw/` and `cleargrasp_oracle/` (evaluations), `grasp/`, `data/` (the set, with its
`manifest.json`).
"""
    path = write_atomic(out / "REPORT.md", lambda tmp: tmp.write_text(report))
    print(report)
    print(f"wrote {path}")
    return path


if __name__ == "__main__":
    main()
