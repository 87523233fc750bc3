"""How good the denoiser's condition is in training against at test: the refined depth's per-glass error on the
train frames the priors learnt from, on train frames they never saw, and on the test split.

A denoiser trained on frames whose refined depth is better than at test learns that the condition is right and
copies it (issue: the diffusion must earn its place). ``make cpu`` therefore trains the priors on the first
``--priors-frames`` train frames and the denoiser on the next ones (``data.train_frames=[175,350]``); this
measures whether that closes the gap: the median per-glass error and its signed median (positive: too far), the
share of glasses within 1 cm, per group of frames.

Run: ``python benchmarks/bench_condition_gap.py --priors outputs/cpu/priors/checkpoints/<best>.ckpt
--data data/synthetic-cpu [--frames 40] [--out outputs/condition_gap]`` (about 1 s a frame on 2 cores).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch
from common import write_report
from torch.utils.data import DataLoader, Subset
from tqdm import tqdm

from transdiff.data.dataset import spread_indices
from transdiff.data.synthetic import SyntheticGlass
from transdiff.metrics.glass import per_glass_errors, summarize_glasses
from transdiff.models.cleargrasp import ClearGraspBaseline


def glass_errors(model: ClearGraspBaseline, frames: Subset) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-glass median absolute and median signed error (metres) of the refined depth over ``frames``."""
    absolute, signed = [torch.zeros(0, dtype=torch.float64)], [torch.zeros(0, dtype=torch.float64)]
    for batch in tqdm(DataLoader(frames, batch_size=4), desc="refined depth", unit="batch", leave=False):
        with torch.no_grad():
            depth = model.refine(batch, uncertainty=False)["depth"]
        absolute.append(per_glass_errors(depth, batch["gt_depth"], batch["glass_ids"])[0])
        signed.append(per_glass_errors(depth, batch["gt_depth"], batch["glass_ids"], signed=True)[0])
    return torch.cat(absolute), torch.cat(signed)


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--priors", type=Path, required=True, help="the priors checkpoint (make cpu's priors stage)"
    )
    parser.add_argument(
        "--data", type=Path, default=Path("data/synthetic-cpu"), help="the set it was trained on"
    )
    parser.add_argument(
        "--priors-frames", type=int, default=175, help="the priors' train frames: the first N"
    )
    parser.add_argument("--denoiser-frames", type=int, nargs=2, default=(175, 350), metavar=("START", "STOP"))
    parser.add_argument("--frames", type=int, default=40, help="frames measured per group")
    parser.add_argument("--out", type=Path, default=Path("outputs/condition_gap"))
    args = parser.parse_args(argv)
    if not args.priors.is_file():
        parser.error(f"--priors {args.priors}: no such checkpoint")
    train = SyntheticGlass(args.data, "train")
    test = SyntheticGlass(args.data, "test")
    start, stop = args.denoiser_frames
    if not args.priors_frames <= start < stop <= len(train):
        parser.error(
            f"--priors-frames {args.priors_frames} --denoiser-frames {start} {stop}: need priors frames <= start "
            f"< stop <= {len(train)} (the train frames of {args.data})"
        )
    groups = {
        "priors' train frames": Subset(train, spread_indices(args.frames, args.priors_frames)),
        "held-apart train frames (the denoiser's)": Subset(
            train, [start + i for i in spread_indices(args.frames, stop - start)]
        ),
        "test split": Subset(test, spread_indices(args.frames, len(test))),
    }
    model = ClearGraspBaseline(priors_checkpoint=str(args.priors))
    model.setup("predict")
    results = {}
    for name, frames in groups.items():
        absolute, signed = glass_errors(model, frames)
        everyone = torch.ones(absolute.numel(), dtype=torch.bool)
        summary = summarize_glasses(absolute[:, None], everyone)
        results[name] = {
            "frames": len(frames),
            "glasses": summary["num_glasses"],
            "median_glass_error_cm": 100 * summary["median_error"],
            "median_signed_error_cm": 100 * float(torch.quantile(signed, 0.5))
            if signed.numel()
            else float("nan"),
            "under_1cm_pct": summary["under_1cm"],
        }
    rows = [
        "| frames | n | glasses | median glass error (cm) | signed median (cm, + too far) | within 1 cm (%) |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for name, r in results.items():
        rows.append(
            f"| {name} | {r['frames']} | {r['glasses']} | {r['median_glass_error_cm']:.2f} "
            f"| {r['median_signed_error_cm']:+.2f} | {r['under_1cm_pct']:.1f} |"
        )
    heading = f"# The refined depth in training and at test\n\npriors `{args.priors}`, set `{args.data}`"
    write_report(args.out, heading, rows, "condition_gap.json", results)
    return results


if __name__ == "__main__":
    main()
