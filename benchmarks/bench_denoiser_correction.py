"""What TransDiff does to each glass, given how wrong its condition was there: the correction the diffusion adds to
the refined depth, per group of glasses by the refined depth's signed error.

A denoiser that has learnt *when* to correct moves the glasses the refined depth put too far nearer, those it put
too near farther, and leaves the right ones alone; one that has learnt the condition's typical error moves every
glass by the same amount (issue: the diffusion must earn its place). Per glass: the median over its pixels of the
refined depth's signed error (positive: too far) and of TransDiff's; per group the glass count, the median
correction (TransDiff's signed error minus the refined depth's) and TransDiff's median |error|.

Run: ``python benchmarks/bench_denoiser_correction.py [--weights <folder>] --data data/synthetic-cpu [--split
val] [--out outputs/denoiser_correction]``: a weights folder (default: the shipped one) as ``transdiff-infer`` runs
it, the refined depth computed per frame (about 1 s a frame on 2 cores); or ``--checkpoint <transdiff
run>/checkpoints/<best>.ckpt --cache <refine folder>/cache``: a training run's checkpoint on the refined-depth
cache it was trained with, one DDIM chain a frame at the model's steps (about 0.5 s a frame on one core); a
checkpoint of ``model=regression model.base=refined`` (the plain network on the same inputs) the same way.
``--split train --train-frames START STOP`` measures a run on the frames it trained on (its ``data.train_frames``):
a network that cannot correct even those is limited by what it can learn, not by how much data it saw.
``--checkpoint <folder>`` measures every checkpoint in it (a run's step checkpoints, e.g. ``+callbacks.
step_checkpoints`` with ``every_n_train_steps``) in order of training step: the denoiser's learning curve, the
glasses within 1 cm, the correction's slope and the transparent RMSE against steps, in ``curve.md``, ``curve.json`` and ``curve.png``.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable
from functools import partial
from pathlib import Path

import matplotlib
import numpy as np
import torch
from common import refuse_missing_paths, write_report

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from scipy.stats import theilslopes
from torch.utils.data import DataLoader
from tqdm import tqdm

from transdiff.data.datamodule import DepthDataModule
from transdiff.data.synthetic import SyntheticGlass
from transdiff.io import write_atomic
from transdiff.metrics.depth import per_image_metrics, summarize
from transdiff.metrics.glass import per_glass_errors
from transdiff.models.checkpoint import load_checkpoint, model_from_checkpoint
from transdiff.models.regression import DepthRegression
from transdiff.pipeline import TransDiffPipeline

#: group edges (cm) of the refined depth's signed per-glass error
EDGES_CM = (-5.0, -1.0, 1.0, 5.0)


def groups_by_condition_error(
    refined_cm: np.ndarray, output_cm: np.ndarray, edges: tuple[float, ...] = EDGES_CM
) -> list[dict]:
    """Per group of glasses by ``refined_cm`` (signed, cm) between ``edges``: its bounds, glass count, median
    correction ``output - refined`` and median |output| (cm); empty groups are left out."""
    bounds = [-np.inf, *edges, np.inf]
    rows = []
    for low, high in zip(bounds[:-1], bounds[1:], strict=True):
        inside = (refined_cm >= low) & (refined_cm < high)
        if inside.any():
            rows.append(
                {
                    "from_cm": float(low),
                    "to_cm": float(high),
                    "glasses": int(inside.sum()),
                    "median_correction_cm": float(np.median(output_cm[inside] - refined_cm[inside])),
                    "median_refined_error_cm": float(np.median(np.abs(refined_cm[inside]))),
                    "median_error_cm": float(np.median(np.abs(output_cm[inside]))),
                }
            )
    return rows


def correction_slope(refined_cm: np.ndarray, output_cm: np.ndarray) -> float:
    """The slope of the correction ``output - refined`` against the refined depth's signed error, over the
    glasses: -1 undoes every glass's error, 0 moves them all alike (a shift, whatever its size); nan with fewer
    than two distinct errors. Theil-Sen's (the median of the pairwise slopes), so that the few glasses tens of
    centimetres off do not set it alone."""
    if np.unique(refined_cm).size < 2:
        return float("nan")
    return float(theilslopes(output_cm - refined_cm, refined_cm).slope)


def condition_and_output_errors(predict, loader: DataLoader) -> dict[str, np.ndarray | float]:
    """Per glass of every frame the refined depth's and the model's median signed error (cm): ``refined_cm``,
    ``output_cm``; and each one's transparent RMSE (m, the mean over frames, as the test metrics):
    ``refined_rmse_m``, ``rmse_m``. ``predict`` maps a batch to its ``depth`` and ``refined_depth``."""
    glasses: dict[str, list] = {"refined_depth": [], "depth": []}
    pixels: dict[str, list] = {"refined_depth": [], "depth": []}
    counted = []
    for batch in tqdm(loader, desc="glasses", unit="batch", leave=False):
        with torch.no_grad():
            out = predict(batch)
        for name in glasses:
            errors = per_glass_errors(out[name], batch["gt_depth"], batch["glass_ids"], signed=True)[0]
            glasses[name].append(errors)
            values, frames = per_image_metrics(out[name], batch["gt_depth"], batch["mask"] > 0.5)
            pixels[name].append(values)
        counted.append(frames)
    rmse = {name: summarize(torch.cat(pixels[name]), torch.cat(counted))["rmse"] for name in pixels}
    return {
        "refined_cm": 100 * torch.cat(glasses["refined_depth"]).numpy(),
        "output_cm": 100 * torch.cat(glasses["depth"]).numpy(),
        "refined_rmse_m": rmse["refined_depth"],
        "rmse_m": rmse["depth"],
    }


def checkpoint_predictor(model) -> tuple[str, Callable[[dict], dict]]:
    """The model's name in the report and what :func:`condition_and_output_errors` calls for a training checkpoint:
    TransDiff's one chain, or a regression's correction of the batch's cached refined depth."""
    if isinstance(model, DepthRegression):
        return "regression", lambda batch: {
            "depth": model.predict_depth(batch),
            "refined_depth": batch["refined_depth"],
        }
    return "TransDiff", partial(model.predict, num_samples=1)


def summarise(
    refined_cm: np.ndarray, output_cm: np.ndarray, refined_rmse_m: float = np.nan, rmse_m: float = np.nan
) -> dict:
    """The figures of one model: per glass within 1 cm, median |error|, the correction's slope, the groups; the
    transparent RMSE against the refined depth's (issue #31's target: 0.75 of it)."""
    return {
        "glasses": int(refined_cm.size),
        "refined_rmse_m": float(refined_rmse_m),
        "rmse_m": float(rmse_m),
        "rmse_ratio": float(rmse_m / refined_rmse_m),
        "refined_within_1cm_pct": float(100 * np.mean(np.abs(refined_cm) < 1)),
        "within_1cm_pct": float(100 * np.mean(np.abs(output_cm) < 1)),
        "refined_median_abs_cm": float(np.median(np.abs(refined_cm))),
        "median_abs_cm": float(np.median(np.abs(output_cm))),
        "correction_slope": correction_slope(refined_cm, output_cm),
        "groups": groups_by_condition_error(refined_cm, output_cm),
        "per_glass": {"refined_cm": refined_cm.tolist(), "output_cm": output_cm.tolist()},
    }


def checkpoints_by_step(folder: Path) -> list[tuple[int, Path]]:
    """Every ``.ckpt`` in ``folder`` with its training step, earliest first (a refused folder has none)."""
    found = sorted((int(load_checkpoint(path)["global_step"]), path) for path in folder.glob("*.ckpt"))
    if not found:
        raise FileNotFoundError(f"--checkpoint {folder}: a folder without .ckpt files")
    return found


def write_curve(out: Path, name: str, source: str, points: list[tuple[int, dict]]) -> None:
    """The learning curve: ``curve.md`` (a row per step), ``curve.json`` and ``curve.png`` (within 1 cm and the
    correction's slope against steps, the refined depth as a line), each whole or not at all."""
    refined = points[0][1]
    rows = [
        f"# {name}'s learning curve against its condition, per glass\n\n{source}, {refined['glasses']} glasses; "
        f"the refined depth: within 1 cm {refined['refined_within_1cm_pct']:.0f}%, median |error| "
        f"{refined['refined_median_abs_cm']:.2f} cm, transparent RMSE {refined['refined_rmse_m']:.4f} m\n",
        f"| step | {name} within 1 cm (%) | {name} median abs error (cm) | correction slope "
        f"| {name} RMSE (m) | x refined |",
        "|---:|---:|---:|---:|---:|---:|",
    ]
    rows += [
        f"| {step} | {p['within_1cm_pct']:.1f} | {p['median_abs_cm']:.2f} | {p['correction_slope']:+.2f} "
        f"| {p['rmse_m']:.4f} | {p['rmse_ratio']:.2f} |"
        for step, p in points
    ]
    text = "\n".join(rows) + "\n"
    out.mkdir(parents=True, exist_ok=True)
    steps = [step for step, _ in points]
    figure, (within, slope, rmse) = plt.subplots(1, 3, figsize=(13, 3.5))
    within.plot(steps, [p["within_1cm_pct"] for _, p in points], "o-", label=name)
    within.axhline(refined["refined_within_1cm_pct"], color="gray", linestyle="--", label="refined depth")
    within.set(xlabel="training step", ylabel="glasses within 1 cm (%)")
    within.legend()
    slope.plot(steps, [p["correction_slope"] for _, p in points], "o-")
    slope.axhline(0.0, color="gray", linestyle="--")
    slope.axhline(-1.0, color="gray", linestyle=":")
    slope.set(xlabel="training step", ylabel="correction slope (-1 undoes each glass)")
    rmse.plot(steps, [p["rmse_ratio"] for _, p in points], "o-")
    rmse.axhline(1.0, color="gray", linestyle="--")
    rmse.axhline(0.75, color="gray", linestyle=":")
    rmse.set(xlabel="training step", ylabel="transparent RMSE / the refined depth's")
    figure.tight_layout()
    write_atomic(out / "curve.png", lambda tmp: figure.savefig(tmp, format="png", dpi=100))
    plt.close(figure)
    curve = [{"step": step} | {k: v for k, v in p.items() if k != "per_glass"} for step, p in points]
    write_atomic(out / "curve.json", lambda tmp: tmp.write_text(json.dumps(curve, indent=1)))
    write_atomic(out / "curve.md", lambda tmp: tmp.write_text(text))
    print(text)


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    model_source = parser.add_mutually_exclusive_group()
    model_source.add_argument("--weights", type=Path, help="a weights folder (default: the shipped one)")
    model_source.add_argument(
        "--checkpoint",
        type=Path,
        help="a training checkpoint, or a folder of them for a learning curve (with --cache)",
    )
    parser.add_argument("--data", type=Path, default=Path("data/synthetic-cpu"))
    parser.add_argument("--cache", type=Path, help="the refined-depth cache the checkpoint was trained with")
    parser.add_argument("--split", default="val", choices=("train", "val", "test"))
    parser.add_argument(
        "--train-frames",
        type=int,
        nargs=2,
        metavar=("START", "STOP"),
        help="with --split train: those frames only (a run's data.train_frames: how well it fits what it saw)",
    )
    parser.add_argument("--out", type=Path, default=Path("outputs/denoiser_correction"))
    args = parser.parse_args(argv)
    if (args.checkpoint is None) != (args.cache is None):
        parser.error("--checkpoint and --cache go together")
    if args.train_frames is not None and args.split != "train":
        parser.error("--train-frames picks frames of the train split: add --split train")
    refuse_missing_paths(
        parser, {"--weights": args.weights, "--checkpoint": args.checkpoint, "--cache": args.cache}
    )
    data = DepthDataModule(
        root=str(args.data),
        dataset=partial(SyntheticGlass),
        refined_cache=str(args.cache) if args.cache else None,
        train_frames=args.train_frames,
    )
    frames = data.training_frames() if args.split == "train" else data.split(args.split)
    where = f"{args.split} split of `{args.data}`" + (
        f" (frames {args.train_frames[0]}-{args.train_frames[1] - 1})" if args.train_frames else ""
    )
    if args.checkpoint is not None and args.checkpoint.is_dir():
        points = []
        for step, path in checkpoints_by_step(args.checkpoint):
            name, predict = checkpoint_predictor(model_from_checkpoint(str(path)).eval())
            errors = condition_and_output_errors(predict, DataLoader(frames, batch_size=8))
            points.append((step, summarise(**errors)))
        write_curve(
            args.out,
            name,
            f"checkpoints of `{args.checkpoint}` on their refined-depth cache, {where}",
            points,
        )
        return {"curve": [{"step": step} | point for step, point in points]}
    if args.checkpoint is None:
        pipeline = TransDiffPipeline.from_pretrained(args.weights)
        predict = partial(pipeline.run_batch, uncertainty=False)
        name = "TransDiff"
        source = f"weights `{args.weights or 'shipped'}`, as transdiff-infer runs them"
    else:
        name, predict = checkpoint_predictor(model_from_checkpoint(str(args.checkpoint)).eval())
        source = f"checkpoint `{args.checkpoint}` on its refined-depth cache"
    summary = summarise(**condition_and_output_errors(predict, DataLoader(frames, batch_size=8)))
    rows = [
        "| refined depth's signed error (cm) | glasses | refined median abs error (cm) "
        f"| median correction (cm) | {name} median abs error (cm) |",
        "|---|---:|---:|---:|---:|",
    ]
    for g in summary["groups"]:
        rows.append(
            f"| {g['from_cm']:+.0f} .. {g['to_cm']:+.0f} | {g['glasses']} | {g['median_refined_error_cm']:.2f} "
            f"| {g['median_correction_cm']:+.2f} | {g['median_error_cm']:.2f} |"
        )
    heading = (
        f"# {name}'s correction of its condition, per glass\n\n{source}, {where}, {summary['glasses']} glasses; "
        f"within 1 cm: refined {summary['refined_within_1cm_pct']:.0f}%, {name} "
        f"{summary['within_1cm_pct']:.0f}%; the correction's slope against the refined depth's error "
        f"{summary['correction_slope']:+.2f} (-1 undoes each glass's error, 0 is one shift for all); transparent "
        f"RMSE: refined {summary['refined_rmse_m']:.4f} m, {name} {summary['rmse_m']:.4f} m "
        f"({summary['rmse_ratio']:.2f}x)"
    )
    write_report(args.out, heading, rows, "correction.json", summary)
    return summary


if __name__ == "__main__":
    main()
