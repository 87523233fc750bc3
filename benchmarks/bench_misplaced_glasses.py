"""Where the refined depth's gross errors come from: every glass the global optimization puts more than ``--over``
off (median signed error over its pixels), with ground-truth priors and, with ``--priors``, a priors checkpoint's.

Each misplaced glass gets one cause, the first that holds: the predicted mask misses it (under half its pixels
above P = 0.5: the sensor's depth, mostly the background, stays); the ground-truth priors misplace it too (the
optimization's own failure, which no better prior repairs: a glass held by nothing, or a sensor depth on it that is
the background seen through it); its refined-depth uncertainty is above ``--over`` (held by no contact edge or
hit, it floats, and the uncertainty says so); else it is held firmly in the wrong place and nothing flags it.
These are the glasses a denoiser must learn to move: the first and the last kinds it cannot be told about.

Run: ``python benchmarks/bench_misplaced_glasses.py --data data/synthetic-cpu --split val [--priors
weights/candidates/priors-lite0-dice-seed7-462.ckpt] [--over 0.05] [--out outputs/misplaced_glasses]`` (about
0.5 s a frame with the oracle, 1 s with a checkpoint, on 2 cores).
"""

from __future__ import annotations

import argparse
from collections import Counter
from pathlib import Path

import numpy as np
import torch
from common import priors_baseline, write_report
from torch.utils.data import DataLoader
from tqdm import tqdm

from transdiff.data.synthetic import SyntheticGlass
from transdiff.metrics.glass import per_glass_errors
from transdiff.models.cleargrasp import ClearGraspBaseline

CAUSES = ("mask misses it", "true priors too", "floats (uncertain)", "held wrongly (sure)")


def glass_figures(out: dict, batch: dict) -> dict[str, np.ndarray | list[str]]:
    """Per glass of a batch (those :func:`per_glass_errors` counts, in its order): the refined depth's median
    signed error, the median P(transparent) and the median uncertainty over its pixels (metres), and its name."""
    gt, ids = batch["gt_depth"], batch["glass_ids"]
    error, image, glass = per_glass_errors(out["depth"], gt, ids, signed=True)
    # a glass's median of any map x is the "signed error" of gt + x: the same pixels, the same order
    mask = per_glass_errors(gt + out["mask_prob"], gt, ids, signed=True)[0]
    spread = per_glass_errors(gt + out["uncertainty"], gt, ids, signed=True)[0]
    names = [f"{batch['sample_id'][i]} #{g}" for i, g in zip(image.tolist(), glass.tolist(), strict=True)]
    return {"error": error.numpy(), "mask": mask.numpy(), "uncertainty": spread.numpy(), "name": names}


def refine_split(model: ClearGraspBaseline, frames, label: str) -> dict[str, np.ndarray | list[str]]:
    """:func:`glass_figures` of every glass of ``frames`` under ``model``'s refined depth."""
    parts = []
    for batch in tqdm(DataLoader(frames, batch_size=4), desc=label, unit="batch"):
        with torch.no_grad():
            parts.append(glass_figures(model.refine(batch), batch))
    return {
        key: sum((p[key] for p in parts), []) if key == "name" else np.concatenate([p[key] for p in parts])
        for key in parts[0]
    }


def cause(mask: float, oracle_error: float | None, uncertainty: float, over: float) -> str:
    """The first of :data:`CAUSES` that holds for a misplaced glass (see the module's docstring); ``oracle_error``
    None where the glass was refined with the true priors themselves, which would make every glass their own."""
    if mask < 0.5:
        return CAUSES[0]
    if oracle_error is not None and abs(oracle_error) > over:
        return CAUSES[1]
    if uncertainty > over:
        return CAUSES[2]
    return CAUSES[3]


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=Path("data/synthetic-cpu"))
    parser.add_argument("--split", default="val", choices=("train", "val", "test"))
    parser.add_argument("--priors", type=Path, help="a priors checkpoint (default: the ground truth's alone)")
    parser.add_argument("--over", type=float, default=0.05, help="metres: a glass further off is misplaced")
    parser.add_argument("--out", type=Path, default=Path("outputs/misplaced_glasses"))
    args = parser.parse_args(argv)
    if not args.over > 0:
        parser.error(f"--over must be > 0 metres, got {args.over}")
    learned = priors_baseline(args.priors, parser) if args.priors else None
    frames = SyntheticGlass(args.data, args.split)
    oracle = ClearGraspBaseline(oracle=True)
    oracle.setup("predict")
    truth = refine_split(oracle, frames, "true priors")
    figures = refine_split(learned, frames, "learned priors") if learned else truth
    misplaced = [i for i in np.argsort(-np.abs(figures["error"])) if abs(figures["error"][i]) > args.over]
    rows = [
        {
            "glass": figures["name"][i],
            "error_cm": 100 * float(figures["error"][i]),
            "true_priors_error_cm": 100 * float(truth["error"][i]),
            "mask": float(figures["mask"][i]),
            "uncertainty_cm": 100 * float(figures["uncertainty"][i]),
            "cause": cause(
                figures["mask"][i],
                truth["error"][i] if learned else None,
                figures["uncertainty"][i],
                args.over,
            ),
        }
        for i in misplaced
    ]
    counts = Counter(row["cause"] for row in rows)
    glasses = len(figures["error"])
    source = f"priors `{args.priors}`" if args.priors else "ground-truth priors"
    heading = (
        f"# Glasses the refined depth puts more than {100 * args.over:.0f} cm off\n\n{source}, {args.split} split "
        f"of `{args.data}`: {len(rows)} of {glasses} glasses ("
        + ", ".join(f"{cause_name}: {counts[cause_name]}" for cause_name in CAUSES if counts[cause_name])
        + ")"
    )
    table = [
        "| glass | signed error (cm) | with true priors (cm) | median P(glass) | median uncertainty (cm) | cause |",
        "|---|---:|---:|---:|---:|---|",
    ] + [
        f"| {r['glass']} | {r['error_cm']:+.1f} | {r['true_priors_error_cm']:+.1f} | {r['mask']:.2f} "
        f"| {r['uncertainty_cm']:.1f} | {r['cause']} |"
        for r in rows
    ]
    results = {"glasses": glasses, "misplaced": rows, "causes": {c: counts[c] for c in CAUSES}}
    write_report(args.out, heading, table, "misplaced.json", results)
    return results


if __name__ == "__main__":
    main()
