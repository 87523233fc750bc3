"""``make bench``: how fast and how well the trained ``cpu`` profile runs, in one ``outputs/bench/<stamp>/REPORT.md``.

Run: ``python benchmarks/bench_pipeline.py [--repeats 5] [--sizes 320x240,640x480] [--num-inference-steps 2,5,10,20]``.

- Time per stage of the whole TransDiff pipeline (:meth:`TransDiffPipeline.__call__`: priors, global optimization,
  RGB-D condition, each denoiser step, decode) and the peak memory of a frame, per image size, DDIM steps and number
  of chains (:func:`transdiff.profiling.measure`): the median of ``--repeats`` frames after one warm-up, on the first
  test frame of ``--data``, and the operations of each stage against this CPU's dense throughput (what bounds the
  time); checked against :func:`timing_targets`.
- Accuracy: the methods tables of the evaluation runs (:mod:`transdiff.report`), and raw / ClearGrasp / regression /
  TransDiff on the real ClearGrasp fixture frame; a qualitative grid of a few test frames and that one.
- Ablations (inference steps, conditioning) from the runs and the steps sweep, with RMSE against steps, and the
  grasp table (:mod:`transdiff.grasp.report`) when grasp runs exist.

The runs default to ``make cpu``'s stage folders (conf/stages/cpu.yaml). The report folder is written under a
temporary name and renamed when complete: an interrupted bench leaves none.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import shutil
import tempfile
import time
from dataclasses import asdict
from itertools import zip_longest
from pathlib import Path

import torch
from common import fixtures_dir
from torch.utils.data import default_collate
from tqdm import tqdm

from transdiff.data.cleargrasp import ClearGrasp
from transdiff.data.dataset import FrameDataset
from transdiff.data.synthetic import SyntheticGlass
from transdiff.grasp.report import grasp_runs, grasp_table
from transdiff.metrics.depth import per_image_metrics, summarize
from transdiff.models.checkpoint import CheckpointError, model_from_checkpoint
from transdiff.models.regression import DepthRegression
from transdiff.pipeline import PipelineSettings, TransDiffPipeline
from transdiff.profiling import (
    FrameTarget,
    Measurement,
    OperationProfile,
    TimingTargets,
    matmul_gflops,
    measure,
    profile_operations,
)
from transdiff.report import (
    bound_table,
    conditioning_tables,
    find_runs,
    methods_tables,
    metrics_table,
    operations_table,
    size_label,
    steps_tables,
    targets_table,
    timing_table,
)
from transdiff.visualize import comparison_grid, save_figure, stage_figure, steps_figure
from transdiff.weights import SHIPPED_WEIGHTS, load_part, read_index

#: The evaluation runs of ``make cpu``: every method of the methods table and the ablations.
RUNS = (
    "outputs/cpu/eval-raw",
    "outputs/cpu/eval-cleargrasp",
    "outputs/cpu/eval-cleargrasp_oracle",
    "outputs/cpu/regression",
    "outputs/cpu/transdiff-only_rgb",
    "outputs/cpu/transdiff",
    "outputs/cpu/transdiff-k2",
)
STEPS_SWEEP = "outputs/cpu/steps"
QUALITATIVE_FRAMES = 4


def timing_targets(steps: int, chains: int) -> TimingTargets:
    """The paper's (320x240, one chain: a second a frame at 5 DDIM steps, two at 20) and the platform's (its
    speed issue, 2 cores: the shipped setting of ``steps`` x ``chains`` within half a second on a test render
    and on the real frame, two seconds at 640x480, 5 steps x 1 chain in 0.3 s; a peak under 1 GB at 320x240)."""
    paper, ours = (240, 320), "platform"
    return TimingTargets(
        frames=(
            FrameTarget(paper, 5, 1, 1.0, "paper"),
            FrameTarget(paper, 20, 1, 2.0, "paper"),
            FrameTarget(paper, steps, chains, 0.5, ours),
            FrameTarget(paper, steps, chains, 0.5, ours, real=True),
            FrameTarget(paper, 5, 1, 0.3, ours),
            FrameTarget((480, 640), steps, chains, 2.0, ours),
        ),
        memory_size=paper,
        memory_mb=1000.0,
    )


def evaluation_set(root: Path, size: tuple[int, int] | None) -> FrameDataset:
    """The test split of ``root``: our synthetic set (it has a manifest) or a set in ClearGrasp's layout."""
    reader = SyntheticGlass if (root / "manifest.json").is_file() else ClearGrasp
    return reader(root, "test", size)


def spread_frames(dataset: FrameDataset, count: int) -> list[dict]:
    """The first frames of each subset in turn, ``count`` in all."""
    by_subset: dict[str, list[int]] = {}
    for index, frame in enumerate(dataset.frames):
        by_subset.setdefault(frame.subset, []).append(index)
    order = [i for group in zip_longest(*by_subset.values()) for i in group if i is not None]
    return [dataset[i] for i in order[:count]]


@torch.no_grad()
def predict_methods(
    pipeline: TransDiffPipeline, regression: DepthRegression | None, sample: dict
) -> dict[str, torch.Tensor]:
    """(1, 1, H, W) depth of each method on one sample: raw, ClearGrasp (the pipeline's refined depth: the same
    priors and solver), regression, TransDiff (the model's steps and chains)."""
    batch = default_collate([sample])
    out = pipeline.run_batch(batch)
    depths = {"raw": batch["raw_depth"]}
    if "refined_depth" in out:
        depths["cleargrasp"] = out["refined_depth"].cpu()
    if regression is not None:
        moved = {k: v.to(pipeline.device) if isinstance(v, torch.Tensor) else v for k, v in batch.items()}
        depths["regression"] = regression.predict_depth(moved).cpu()
    return depths | {"transdiff": out["depth"].cpu()}


def frame_metrics(depths: dict[str, torch.Tensor], sample: dict) -> dict[str, dict]:
    """Each method's metrics on one frame, laid out as a ``metrics.json`` for :func:`metrics_table`."""
    gt, mask = sample["gt_depth"][None], sample["mask"][None]
    regions = {"transparent": mask, "all": torch.ones_like(mask)}
    return {
        name: {"test": {r: {"overall": summarize(*per_image_metrics(d, gt, v))} for r, v in regions.items()}}
        for name, d in depths.items()
    }


def grid_row(depths: dict[str, torch.Tensor], sample: dict) -> dict:
    return {
        "title": str(sample["sample_id"]),
        "rgb": sample["rgb"].permute(1, 2, 0).numpy(),
        "mask": sample["mask"][0].numpy(),
        "depths": {name: d[0, 0].numpy() for name, d in depths.items()}
        | {"ground truth": sample["gt_depth"][0].numpy()},
    }


def _parse_sizes(text: str) -> list[tuple[int, int]]:
    """``320x240,640x480`` (width x height) -> [(240, 320), (480, 640)] (H, W)."""
    try:
        return [(int(h), int(w)) for w, h in (part.lower().split("x") for part in text.split(","))]
    except ValueError as error:
        raise argparse.ArgumentTypeError(f"sizes are WIDTHxHEIGHT[,...], got {text!r}") from error


def _parse_ints(text: str) -> list[int]:
    return [int(part) for part in text.split(",")]


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--weights",
        type=Path,
        default=SHIPPED_WEIGHTS,
        help="weights folder of the models (default: shipped)",
    )
    parser.add_argument(
        "--transdiff-checkpoint", type=Path, help="a TransDiff checkpoint instead of --weights'"
    )
    parser.add_argument("--priors-checkpoint", type=Path, help="its priors, if not where the checkpoint says")
    parser.add_argument(
        "--regression-checkpoint",
        type=Path,
        help="a regression checkpoint instead of --weights' (if it has one)",
    )
    parser.add_argument("--data", type=Path, default=Path("data/synthetic-cpu"), help="the test frames' set")
    parser.add_argument(
        "--fixture", type=Path, default=fixtures_dir() / "cleargrasp", help="ClearGrasp fixtures (real-val/*)"
    )
    parser.add_argument(
        "--runs", type=Path, nargs="*", default=[Path(r) for r in RUNS], help="evaluation runs"
    )
    parser.add_argument("--sweep", type=Path, default=Path(STEPS_SWEEP), help="eval multirun over the steps")
    parser.add_argument("--grasp", type=Path, default=Path("outputs/grasp"), help="grasp runs' folder")
    parser.add_argument("--repeats", type=int, default=5, help="timed frames per configuration (median)")
    parser.add_argument("--sizes", type=_parse_sizes, default=_parse_sizes("320x240,640x480"), help="WxH,...")
    parser.add_argument(
        "--num-inference-steps", type=_parse_ints, default=[2, 5, 10, 20], help="DDIM steps, e.g. 2,5,10,20"
    )
    parser.add_argument("--num-samples", type=int, default=1, help="chains per timed frame")
    parser.add_argument(
        "--threads", type=int, default=os.cpu_count(), help="torch threads (default all cores)"
    )
    parser.add_argument("--device", default="cpu")
    parser.add_argument(
        "--precision", default="32", choices=PipelineSettings.PRECISIONS, help="TransDiff's (bf16: autocast)"
    )
    parser.add_argument("--out", type=Path, help="default outputs/bench/<YYYY-mm-dd_HH-MM-SS>")
    args = parser.parse_args(argv)
    if args.repeats < 1:
        parser.error("--repeats must be >= 1")
    return args


def _runs(directories: list[Path]) -> tuple[list, str | None]:
    """The runs with test metrics under the directories that exist, or none and why."""
    present = [d for d in directories if d.is_dir()]
    if not present:
        return [], f"none of {', '.join(f'`{d}`' for d in directories)} exists"
    try:
        return find_runs(present), None
    except (FileNotFoundError, ValueError) as error:
        return [], str(error)


def _fixture_sample(root: Path, size: tuple[int, int]) -> tuple[dict | None, str | None]:
    """The real ClearGrasp fixture frame (real-val/*) at ``size``, or None and why."""
    if not root.is_dir():
        return None, f"the ClearGrasp fixtures are not at `{root}` (set TRANSDIFF_FIXTURES or --fixture)"
    return ClearGrasp(root, "val", size, subsets=["real-val/*"])[0], None


def bound_section(
    measurements: list[Measurement],
    real: list[Measurement],
    steps: int,
    chains: int,
    operations: list[tuple[str, OperationProfile]],
) -> str:
    """The shipped setting's stages on a test frame and on the real frame, and 5 steps x 1 chain, against this
    machine's dense float32 throughput now; the costliest operations of a frame of the shipped setting
    (``operations``: which frame, what torch's profiler saw)."""
    peak = matmul_gflops()
    wanted = {"test frame": {(steps, chains), (5, 1)}, "real frame": {(steps, chains)}}
    shown = [
        (f"{size_label(m.size)}, {m.label} steps, {where}", m)
        for where, group in (("test frame", measurements), ("real frame", real))
        for m in group
        if (m.num_inference_steps, m.num_samples) in wanted[where]
    ]
    tables = "\n".join(f"### {title}\n\n{bound_table(m, peak)}" for title, m in shown)
    profiles = "\n".join(
        f"### The costliest operations, {title}\n\n{operations_table(profile)}"
        for title, profile in operations
    )
    return f"""## What bounds the time

A product of two 2048 x 2048 float32 matrices runs at {peak:.0f} GFLOP/s on this machine now (torch's threads;
median of 5): no convolution of the networks goes faster. Each stage's operations (torch's flop counter on one
more frame: convolutions, matrix products, attention) over that rate is the least time the stage can take here
as the networks are; the global optimization is a sparse solve, its time as measured.

{tables or "No configuration of the shipped setting or of 5 steps x 1 chain was timed."}
Torch's profiler over one frame of the shipped setting (after a warm-up), each operation's own time (without the
operations it calls; a convolution's threads count once):

{profiles}"""


def timing_section(
    measurements: list[Measurement],
    targets: TimingTargets,
    frame_id: str,
    repeats: int,
    real: list[Measurement],
    real_reason: str | None,
) -> str:
    on_real = (
        f"On the real D435 fixture frame `{real_reason}` (1280x720, resized the same way): a real camera's raw "
        "depth misses regions far from the glass too, and the global optimization fills them.\n\n"
        + timing_table(real)
        if real
        else f"No timing on the real fixture frame: {real_reason}.\n"
    )
    return f"""## Targets

{targets_table(measurements, real, targets)}
## Time per stage

The whole pipeline (`TransDiffPipeline.__call__`) on `{frame_id}`, resized to each size; seconds, median of
{repeats} frames after one warm-up. *model*: `TransDiff.predict`; *frame*: the whole call (resizing and copies
too); *denoiser step*: the median DDIM step (`timings.json`: each step's); peak memory of the process in a frame.

{timing_table(measurements)}
{on_real}
![time per stage](time_per_stage.png)
"""


def frames_section(
    pipeline: TransDiffPipeline, regression: DepthRegression | None, args: argparse.Namespace, work: Path
) -> str:
    """The qualitative grid (``qualitative.png``) of test frames and the fixture frame, and every method's
    metrics on the fixture frame."""
    size = args.sizes[0]
    samples = spread_frames(evaluation_set(args.data, size), QUALITATIVE_FRAMES)
    fixture, reason = _fixture_sample(args.fixture, size)
    rows, fixture_metrics = [], None
    for sample in [*samples, *([fixture] if fixture is not None else [])]:
        depths = predict_methods(pipeline, regression, sample)
        rows.append(grid_row(depths, sample))
        if sample is fixture:
            fixture_metrics = frame_metrics(depths, sample)
    save_figure(comparison_grid(rows), work / "qualitative.png")
    if fixture_metrics is None:
        tables = f"Left out: {reason}.\n"
    else:
        tables = "\n".join(
            f"### {title}\n\n{metrics_table(fixture_metrics, region=region)}"
            for region, title in (
                ("transparent", "transparent pixels"),
                ("all", "every pixel with ground truth"),
            )
        )
    frames = f"{len(samples)} test frames{' and the fixture frame' * (fixture is not None)}"
    return f"""## The real ClearGrasp sample (fixture) at {size_label(size)}

ClearGrasp is the pipeline's refined depth (its priors and global optimization); TransDiff runs with the model's
steps and chains.

{tables}
## Qualitative

RGB, each method's depth and the ground truth at {size_label(size)}, {frames}; a row shares one colour scale,
black is missing depth, white outlines the glass.

![qualitative](qualitative.png)
"""


def ablation_section(runs: list, sweep: list, reason: str | None, work: Path) -> str:
    """Tables III and IV and, from the steps sweep, ``rmse_vs_steps.png``."""
    tables = "\n".join([*steps_tables([*runs, *sweep]), *conditioning_tables(runs)])
    tables = re.sub(r"^(#+) ", r"#\1 ", tables, flags=re.M)  # under the section's heading
    figure = steps_figure(sweep, runs)
    if figure is None:
        plot = f"No RMSE against steps: no steps sweep ({reason})."
    else:
        save_figure(figure, work / "rmse_vs_steps.png")
        plot = "![RMSE against steps](rmse_vs_steps.png)"
    return f"## Ablations\n\n{tables or 'No TransDiff runs with ablation settings.'}\n{plot}\n"


def grasp_section(folder: Path) -> str:
    if folder.is_dir() and grasp_runs([folder]):
        return f"## Grasping (paper table VI)\n\n{grasp_table([folder])}"
    return f"## Grasping\n\nNo grasp runs (`metrics.json` of transdiff-grasp) under `{folder}`.\n"


def _load_models(args: argparse.Namespace) -> tuple[TransDiffPipeline, DepthRegression | None, dict]:
    """The pipeline and the regression baseline (from their checkpoints, else the weights folder; no regression
    when neither has one), and where each came from."""
    if args.transdiff_checkpoint:
        pipeline = TransDiffPipeline.from_checkpoint(
            args.transdiff_checkpoint, args.priors_checkpoint, args.device, precision=args.precision
        )
    else:
        pipeline = TransDiffPipeline.from_pretrained(args.weights, args.device, precision=args.precision)
    paths = {
        "TransDiff": args.transdiff_checkpoint or f"{args.weights} (transdiff)",
        "priors": args.priors_checkpoint
        or ("as the checkpoint says" if args.transdiff_checkpoint else f"{args.weights} (priors)"),
        "regression": args.regression_checkpoint,
    }
    regression = None
    if args.regression_checkpoint:
        regression = model_from_checkpoint(args.regression_checkpoint, expected_stage=DepthRegression.stage)
    elif not args.transdiff_checkpoint and "regression" in read_index(args.weights)["parts"]:
        # the weights' own regression baseline goes with the weights' TransDiff, not with another checkpoint
        regression = load_part(args.weights, "regression", DepthRegression.stage)
        paths["regression"] = f"{args.weights} (regression)"
    if regression is not None:
        regression = regression.eval().to(pipeline.device)
    return pipeline, regression, paths


def main(argv: list[str] | None = None) -> Path:
    args = parse_args(argv)
    started, load = time.strftime("%Y-%m-%d_%H-%M-%S"), os.getloadavg()[0]
    out = (args.out or Path("outputs/bench") / started).resolve()
    if out.exists():
        raise SystemExit(f"{out} exists already; pass another --out")
    if not args.data.is_dir():
        raise SystemExit(
            f"{args.data}: no test frames to time; generate the cpu set (make data) or pass --data"
        )
    torch.set_num_threads(args.threads)
    try:
        pipeline, regression, paths = _load_models(args)
    except (FileNotFoundError, CheckpointError) as error:
        raise SystemExit(f"error: {error}") from error
    settings = pipeline.settings
    targets = timing_targets(settings.num_inference_steps, settings.num_samples)
    sample = evaluation_set(args.data, None)[0]
    frame = (sample["rgb"].permute(1, 2, 0).numpy(), sample["raw_depth"][0].numpy(), sample["K"].numpy())
    configs = [(size, steps, args.num_samples) for size in args.sizes for steps in args.num_inference_steps]
    if (chains := pipeline.model.num_samples) != args.num_samples:
        # the model's chains at 5 and 20 steps (the paper's targets) and at its own steps (what it ships with)
        chained = sorted({5, 20, pipeline.model.num_inference_steps} & set(args.num_inference_steps))
        configs += [(size, s, chains) for size in args.sizes for s in chained]
    measurements = [
        measure(pipeline, frame, *config, args.repeats)
        for config in tqdm(configs, desc="bench", unit="config")
    ]
    print(timing_table(measurements))
    # the real frame at the first size, with the weights' own setting and with one chain
    real, real_reason = [], None
    fixture, real_reason = _fixture_sample(args.fixture, None)
    if fixture is not None:
        real_frame = (
            fixture["rgb"].permute(1, 2, 0).numpy(),
            fixture["raw_depth"][0].numpy(),
            fixture["K"].numpy(),
        )
        real_configs = {
            (settings.num_inference_steps, settings.num_samples),
            (settings.num_inference_steps, 1),
        }
        real = [
            measure(pipeline, real_frame, args.sizes[0], *config, args.repeats)
            for config in sorted(real_configs)
        ]
        real_reason = str(fixture["sample_id"])
        print(timing_table(real))
    # the pipeline runs its own settings: the shipped setting
    where = size_label(args.sizes[0])
    operations = [(f"a test frame at {where}", profile_operations(pipeline, frame, args.sizes[0]))]
    if fixture is not None:
        operations.append(
            (f"the real frame at {where}", profile_operations(pipeline, real_frame, args.sizes[0]))
        )

    out.parent.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        runs, runs_reason = _runs(args.runs)
        sweep, sweep_reason = _runs([args.sweep])
        sections = [
            timing_section(measurements, targets, sample["sample_id"], args.repeats, real, real_reason),
            bound_section(measurements, real, settings.num_inference_steps, settings.num_samples, operations),
            "\n".join(methods_tables(runs)) or f"## Methods\n\nNo evaluation runs: {runs_reason}.\n",
            frames_section(pipeline, regression, args, work),
            ablation_section(runs, sweep, sweep_reason, work),
            grasp_section(args.grasp),
        ]
        save_figure(stage_figure(measurements, targets), work / "time_per_stage.png")
        (work / "timings.json").write_text(
            json.dumps(
                {"test": [asdict(m) for m in measurements], "real": [asdict(m) for m in real]}, indent=1
            )
        )
        checkpoints = "".join(f"\n- {name}: `{path or 'none'}`" for name, path in paths.items())
        header = f"""# TransDiff benchmark, {started}
{checkpoints}
- {platform.platform()}, {os.cpu_count()} CPUs, {args.threads} torch threads, device `{pipeline.device}`,
  precision {args.precision}, torch {torch.__version__}
- load average (1 min): {load:.2f} at the start, {os.getloadavg()[0]:.2f} at the end; other work on the machine
  slows the timings

Metres for RMSE/REL/MAE, percent for δ.
"""
        (work / "REPORT.md").write_text("\n".join([header, *sections]))
        work.chmod(0o755)
        work.rename(out)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    print(f"wrote {out / 'REPORT.md'}")
    return out / "REPORT.md"


if __name__ == "__main__":
    main()
