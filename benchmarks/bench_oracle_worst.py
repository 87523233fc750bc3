"""The glasses that the global optimization misplaces even with ground-truth priors, and whether its uncertainty
knows: each glass more than ``--over`` metres off (median over its pixels), with its rank among all glasses by
median uncertainty (1 = the most uncertain).

A glass held by nothing (no contact edge, no sensor hit) floats, and its uncertainty says so (a high rank); a glass
held firmly but wrongly (an outline without its occlusion label joins it to the surface in front) does not show.
Run: ``python benchmarks/bench_oracle_worst.py --data data/synthetic-cpu [--over 0.05]`` (about 0.3 s a frame).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch
from torch.utils.data import DataLoader
from tqdm import tqdm

from transdiff.data.synthetic import SyntheticGlass
from transdiff.metrics.glass import per_glass_errors
from transdiff.models.cleargrasp import ClearGraspBaseline


def main(argv: list[str] | None = None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=Path("data/synthetic-cpu"))
    parser.add_argument("--split", default="test")
    parser.add_argument("--over", type=float, default=0.05, help="metres: a glass further off is listed")
    args = parser.parse_args(argv)
    dataset = SyntheticGlass(args.data, args.split)
    model = ClearGraspBaseline(oracle=True)
    model.setup("predict")
    errors, uncertainties, names = [], [], []
    for batch in tqdm(DataLoader(dataset, batch_size=4), desc="oracle refined depth", unit="batch"):
        with torch.no_grad():
            out = model.refine(batch)
        error, image, glass = per_glass_errors(out["depth"], batch["gt_depth"], batch["glass_ids"])
        # the glass's median uncertainty over the same pixels, as the "error" of ground truth + uncertainty
        gt = batch["gt_depth"]
        spread, _, _ = per_glass_errors(gt + out["uncertainty"], gt, batch["glass_ids"])
        errors.append(error)
        uncertainties.append(spread)
        names += [
            f"{batch['sample_id'][i]} #{g}" for i, g in zip(image.tolist(), glass.tolist(), strict=True)
        ]
    error, spread = torch.cat(errors), torch.cat(uncertainties)
    rank = torch.empty_like(spread, dtype=torch.long)
    rank[torch.argsort(spread, descending=True)] = torch.arange(1, len(spread) + 1)
    worst = [
        {"glass": names[i], "error_cm": 100 * float(error[i]), "uncertainty_rank": int(rank[i])}
        for i in torch.argsort(error, descending=True).tolist()
        if error[i] > args.over
    ]
    print(
        f"{len(worst)} of {len(error)} glasses more than {100 * args.over:.0f} cm off with ground-truth priors:"
    )
    print("| glass | median error (cm) | rank by median uncertainty |\n|---|---:|---:|")
    for row in worst:
        print(f"| {row['glass']} | {row['error_cm']:.1f} | {row['uncertainty_rank']} of {len(error)} |")
    return worst


if __name__ == "__main__":
    main()
