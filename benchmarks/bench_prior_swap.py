"""Which prior holds the glass back? The global optimization on frames with one prior at a time swapped.

Per frame (the fixture frames beside the checkout, or ``--data``'s test split), the same global optimization
(``model=cleargrasp``) runs on priors assembled from three sources: the ``--priors`` checkpoint's, the ground
truth's (its boundaries the predicted ones where the frame has no outline label: the real frames), and two
that need no network: normals that face the camera on the glass (the round-profile rule at the
outline still turns them away there), and with ``--normals-from`` a second checkpoint's normals under the first's
mask and boundaries. The rows say which swap moves the glass error, per glass (median |error| over its pixels),
and so which prior to work on next.

Run: ``python benchmarks/bench_prior_swap.py --priors weights/candidates/priors-462.ckpt [--normals-from <ckpt>]
[--data data/synthetic-cpu --frames 20] [--out outputs/prior_swap]`` (seconds a frame, 1 thread).
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from common import fixture_frames, fixtures_dir, priors_baseline
from torch.utils.data import DataLoader, Dataset, Subset

from transdiff.data.dataset import spread_indices
from transdiff.data.sample import UNLABELLED
from transdiff.data.synthetic import SyntheticGlass
from transdiff.geometry.camera import pixel_rays
from transdiff.io import write_atomic
from transdiff.metrics.glass import per_glass_errors
from transdiff.models.cleargrasp import ClearGraspBaseline, oracle_priors

Priors = dict[str, torch.Tensor]


def facing_normals(batch: Mapping) -> torch.Tensor:
    """(B, 3, H, W) unit normals pointing back along each pixel's ray: a surface seen face-on everywhere."""
    rays = [pixel_rays(K.numpy(), *batch["mask"].shape[-2:]) for K in batch["K"]]
    return -F.normalize(torch.from_numpy(np.stack(rays)).permute(0, 3, 1, 2).float(), dim=1)


def labelled_truth(predicted: Priors, batch: Mapping) -> Priors:
    """The ground truth's priors, with the predicted boundaries where the frame has no outline label: ClearGrasp's
    real frames come without them, and "no label" read as "no boundary" cuts nowhere, which ties the glass to the
    background behind it."""
    true = oracle_priors(batch)
    unlabelled = batch["boundaries"] == UNLABELLED
    return true | {
        "boundary_prob": torch.where(unlabelled, predicted["boundary_prob"], true["boundary_prob"])
    }


def swaps(predicted: Priors, true: Priors, batch: Mapping, second: Priors | None) -> dict[str, Priors]:
    """The rows: each a full set of priors for the optimization (``true``: :func:`labelled_truth`)."""
    glass = batch["mask"] > 0.5
    facing = facing_normals(batch)
    rows = {
        "all predicted": predicted,
        "true mask, predicted boundaries and normals": predicted | {"mask_prob": true["mask_prob"]},
        "true boundaries, predicted mask and normals": predicted | {"boundary_prob": true["boundary_prob"]},
        "true mask and boundaries, predicted normals": true | {"normals": predicted["normals"]},
        "true mask, boundaries and normals": true,
        "true mask and boundaries, normals facing the camera on the glass": true
        | {"normals": torch.where(glass, facing, true["normals"])},
        "predicted mask and boundaries, normals facing the camera on the predicted glass": predicted
        | {"normals": torch.where(predicted["mask_prob"] > 0.5, facing, predicted["normals"])},
    }
    if second is not None:
        rows["predicted mask and boundaries, --normals-from's normals"] = predicted | {
            "normals": second["normals"]
        }
        rows["true mask and boundaries, --normals-from's normals"] = true | {"normals": second["normals"]}
    return rows


def measure(frames: Dataset, model: ClearGraspBaseline, second: ClearGraspBaseline | None) -> dict[str, dict]:
    """Per row: transparent RMSE over the frames and every glass's median |error| (cm)."""
    squared: dict[str, list[torch.Tensor]] = {}
    glasses: dict[str, list[float]] = {}
    for batch in DataLoader(frames, batch_size=1):
        with torch.no_grad():
            predicted = model.predict_priors(batch)
            second_priors = second.predict_priors(batch) if second else None
            rows = swaps(predicted, labelled_truth(predicted, batch), batch, second_priors)
        valid = (batch["mask"] > 0.5) & (batch["gt_depth"] > 0)
        for name, priors in rows.items():
            depth = model.optimize(batch, priors)
            squared.setdefault(name, []).append(((depth - batch["gt_depth"])[valid]) ** 2)
            errors, _, _ = per_glass_errors(depth, batch["gt_depth"], batch["glass_ids"])
            glasses.setdefault(name, []).extend((100 * errors).tolist())
    return {
        name: {
            "rmse_m": float(torch.cat(squared[name]).mean().sqrt()),
            "glass_errors_cm": [round(e, 2) for e in glasses[name]],
            "median_glass_error_cm": float(np.median(glasses[name])) if glasses[name] else float("nan"),
        }
        for name in squared
    }


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--priors", type=Path, required=True, help="the priors checkpoint under test")
    parser.add_argument("--normals-from", type=Path, help="a second priors checkpoint whose normals to try")
    parser.add_argument("--data", type=Path, help="a synthetic set: its test split too")
    parser.add_argument("--frames", type=int, default=20, help="test frames of --data, spread over the split")
    parser.add_argument("--out", type=Path, default=Path("outputs/prior_swap"))
    args = parser.parse_args(argv)
    sets: dict[str, Dataset] = fixture_frames()
    if args.data is not None:
        test = SyntheticGlass(args.data, "test")
        sets[f"{args.data.name} (test)"] = Subset(test, spread_indices(args.frames, len(test)))
    if not sets:
        parser.error(f"nothing to measure: give --data <set>, or put the fixtures at {fixtures_dir()}")
    model = priors_baseline(args.priors, parser)
    second = priors_baseline(args.normals_from, parser) if args.normals_from else None
    results = {name: measure(frames, model, second) for name, frames in sets.items()}
    lines = []
    for name, rows in results.items():
        lines += [
            f"### {name}",
            "",
            "| priors | transparent RMSE (m) | median glass error (cm) | each glass (cm) |",
        ]
        lines += ["|---|---:|---:|---|"]
        lines += [
            f"| {row} | {r['rmse_m']:.3f} | {r['median_glass_error_cm']:.2f} | "
            + ", ".join(f"{e:.1f}" for e in r["glass_errors_cm"])
            + " |"
            for row, r in rows.items()
        ]
        lines.append("")
    table = "\n".join(lines)
    print(table)
    args.out.mkdir(parents=True, exist_ok=True)
    write_atomic(args.out / "prior_swap.json", lambda path: path.write_text(json.dumps(results, indent=1)))
    write_atomic(args.out / "prior_swap.md", lambda path: path.write_text(table))
    return results


if __name__ == "__main__":
    main()
