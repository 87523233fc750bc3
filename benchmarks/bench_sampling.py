"""The sampling ablation (issue: the diffusion must earn its place): one TransDiff at DDIM steps x chains x eta,
every setting on the same frames and the same refined depth, against that refined depth.

Per setting: the transparent RMSE (the mean over frames, as the test metrics) and its ratio to the refined
depth's, per glass the median |error| of the glasses' own medians, the share within 1 cm and beyond 5 cm, the
correction's slope against the refined depth's signed error (-1 undoes every glass's error, 0 is one shift for
all; ``bench_denoiser_correction``), and with more than one chain how well the chains' spread alone ranks the
errors (AUSE / random; 1 is chance) and the spread combined with the refined depth's uncertainty as the pipeline
combines them. The chain's depth only: neither the pipeline's median over the glass nor the sensor's depth kept
off it (their figures are ``transdiff-eval``'s). ``eta`` 0 is DDIM (chains differ by their starting noise), 1
adds DDPM's noise at every step; a model's ``prediction_type`` is a property of its training, so the
prediction types are compared as models (``--checkpoint`` of a run trained with another one).

Run: ``python benchmarks/bench_sampling.py [--weights <folder> | --checkpoint <ckpt>] [--cache <refine
folder>/cache] --data data/synthetic-cpu --split val [--steps 2 5 10 20] [--chains 1 5] [--eta 0 1]``: the
refined depth of each frame is the cache's or, without one, the model's own priors and global optimization,
computed once a frame for every setting (about 1 s a frame on 2 cores). Writes ``REPORT.md`` and
``sampling.json`` to ``--out``.
"""

from __future__ import annotations

import argparse
import itertools
from collections import defaultdict
from functools import partial
from pathlib import Path

import numpy as np
import torch
from bench_denoiser_correction import summarise
from common import refuse_missing_paths, write_report
from torch.utils.data import DataLoader
from tqdm import tqdm

from transdiff.data.datamodule import DepthDataModule
from transdiff.data.synthetic import SyntheticGlass
from transdiff.metrics.depth import per_image_metrics
from transdiff.metrics.glass import per_glass_errors
from transdiff.metrics.uncertainty import per_image_uncertainty, summarize_uncertainty
from transdiff.models.checkpoint import model_from_checkpoint
from transdiff.models.transdiff import TransDiff, combined_uncertainty
from transdiff.pipeline import TransDiffPipeline


class Tally:
    """One setting's per-glass signed errors (m), per-frame transparent RMSE and AUSE rows over the frames."""

    def __init__(self):
        self.glasses, self.rmse, self.counted = [], [], []
        self.ause: dict[str, list] = defaultdict(list)

    def add(self, depth, batch, spreads: dict[str, torch.Tensor | None]) -> None:
        gt, transparent = batch["gt_depth"], batch["mask"] > 0.5
        self.glasses.append(per_glass_errors(depth, gt, batch["glass_ids"], signed=True)[0])
        values, counted = per_image_metrics(depth, gt, transparent)
        self.rmse.append(values[:, 0])
        self.counted.append(counted)
        for name, spread in spreads.items():
            if spread is not None:
                self.ause[name].append(per_image_uncertainty(depth, spread, gt, transparent))

    def signed_cm(self) -> np.ndarray:
        return 100 * torch.cat(self.glasses).numpy()

    def rmse_m(self) -> float:
        counted = torch.cat(self.counted)
        return float(torch.cat(self.rmse)[counted].mean())

    def ause_ratios(self) -> dict[str, float]:
        return {
            f"ause_ratio_{name}": summarize_uncertainty(
                torch.cat([v for v, _ in rows]), torch.cat([c for _, c in rows])
            )["ause_ratio"]
            for name, rows in self.ause.items()
        }


def ablate(
    model: TransDiff, loader, settings: list[tuple[int, int, float]], seed: int = 0
) -> tuple[Tally, dict[tuple[int, int, float], Tally]]:
    """The refined depth's tally and each (steps, chains, eta) setting's, every setting from the same refined
    depth of each batch and its own generator (seeded once: a setting's chains do not depend on the others)."""
    refined = Tally()
    tallies = {setting: Tally() for setting in settings}
    generators = {setting: torch.Generator().manual_seed(seed) for setting in settings}
    model.eval()
    for batch in tqdm(loader, desc="frames", unit="batch"):
        with torch.no_grad():
            intermediate = model.refine(batch, uncertainty=True)
            refined_depth, refined_uncertainty = intermediate["depth"], intermediate.get("uncertainty")
            refined.add(refined_depth, batch, {"refined": refined_uncertainty})
            for setting in settings:
                steps, chains, eta = setting
                out = model.sample(
                    batch,
                    refined_depth,
                    steps,
                    chains,
                    generators[setting],
                    refined_uncertainty=refined_uncertainty,
                    eta=eta,
                )
                spread = out.get("uncertainty")
                combined = (
                    None
                    if spread is None or refined_uncertainty is None
                    else combined_uncertainty(spread, refined_uncertainty)
                )
                tallies[setting].add(out["depth"], batch, {"chains": spread, "combined": combined})
    return refined, tallies


def setting_figures(refined: Tally, tally: Tally) -> dict:
    """``bench_denoiser_correction.summarise``'s figures of one setting, with the share beyond 5 cm and the AUSE
    ratios; the per-glass lists left out."""
    refined_cm, output_cm = refined.signed_cm(), tally.signed_cm()
    figures = summarise(refined_cm, output_cm, refined.rmse_m(), tally.rmse_m())
    figures.pop("per_glass")
    figures.pop("groups")
    figures["beyond_5cm_pct"] = float(100 * np.mean(np.abs(output_cm) > 5))
    figures["refined_beyond_5cm_pct"] = float(100 * np.mean(np.abs(refined_cm) > 5))
    return figures | tally.ause_ratios()


def ratio_cell(figures: dict, name: str) -> str:
    """An AUSE ratio, or a dash where there is none (one chain has no spread)."""
    value = figures.get(name, float("nan"))
    return "-" if np.isnan(value) else f"{value:.2f}"


def table(refined: dict, rows: list[dict]) -> list[str]:
    """The report's table: the refined depth first, a row per setting."""
    lines = [
        "| DDIM steps | chains | eta | transparent RMSE (m) | x refined | median per glass (cm) | within 1 cm (%) "
        "| beyond 5 cm (%) | correction slope | AUSE / random: chains' spread | chains + refined |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
        f"| refined depth | | | {refined['refined_rmse_m']:.4f} | 1.00 | {refined['refined_median_abs_cm']:.2f} "
        f"| {refined['refined_within_1cm_pct']:.1f} | {refined['refined_beyond_5cm_pct']:.1f} | | "
        f"| {ratio_cell(refined, 'ause_ratio_refined')} |",
    ]
    for row in rows:
        lines.append(
            f"| {row['steps']} | {row['chains']} | {row['eta']:g} | {row['rmse_m']:.4f} | {row['rmse_ratio']:.3f} "
            f"| {row['median_abs_cm']:.2f} | {row['within_1cm_pct']:.1f} | {row['beyond_5cm_pct']:.1f} "
            f"| {row['correction_slope']:+.3f} | {ratio_cell(row, 'ause_ratio_chains')} "
            f"| {ratio_cell(row, 'ause_ratio_combined')} |"
        )
    return lines


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    source = parser.add_mutually_exclusive_group()
    source.add_argument("--weights", type=Path, help="a weights folder (default: the shipped one)")
    source.add_argument("--checkpoint", type=Path, help="a TransDiff training checkpoint")
    parser.add_argument("--cache", type=Path, help="a refined-depth cache (transdiff-refine) for the frames")
    parser.add_argument("--data", type=Path, default=Path("data/synthetic-cpu"))
    parser.add_argument("--split", default="val", choices=("val", "test"))
    parser.add_argument("--frames", type=int, help="the split's first N frames only")
    parser.add_argument("--steps", type=int, nargs="+", default=[2, 5, 10, 20])
    parser.add_argument("--chains", type=int, nargs="+", default=[1, 5])
    parser.add_argument("--eta", type=float, nargs="+", default=[0.0, 1.0])
    parser.add_argument("--out", type=Path, default=Path("outputs/sampling"))
    args = parser.parse_args(argv)
    refuse_missing_paths(
        parser, {"--weights": args.weights, "--checkpoint": args.checkpoint, "--cache": args.cache}
    )
    if min(args.steps) < 1 or min(args.chains) < 1 or (args.frames is not None and args.frames < 1):
        parser.error("--steps, --chains and --frames must be >= 1")
    if min(args.eta) < 0:
        parser.error("--eta must be >= 0 (0: deterministic DDIM, 1: DDPM's noise at each step)")
    if args.checkpoint is None:
        model = TransDiffPipeline.from_pretrained(args.weights).model
        name = f"weights `{args.weights or 'shipped'}`"
    else:
        model = model_from_checkpoint(str(args.checkpoint), expected_stage=TransDiff.stage)
        name = f"checkpoint `{args.checkpoint}`"
    data = DepthDataModule(
        root=str(args.data),
        dataset=partial(SyntheticGlass),
        refined_cache=str(args.cache) if args.cache else None,
    )
    frames = data.split(args.split)
    if args.frames is not None:
        frames = torch.utils.data.Subset(frames, range(min(args.frames, len(frames))))
    settings = list(itertools.product(args.steps, args.chains, args.eta))
    refined_tally, tallies = ablate(model, DataLoader(frames, batch_size=4), settings)
    refined = setting_figures(refined_tally, refined_tally)
    rows = [
        {"steps": s, "chains": c, "eta": e} | setting_figures(refined_tally, tally)
        for (s, c, e), tally in tallies.items()
    ]
    heading = (
        f"# Sampling ablation: DDIM steps x chains x eta\n\n{name} ({model.diffusion_config.prediction_type} "
        f"prediction{', zero-SNR betas' if model.diffusion_config.rescale_betas_zero_snr else ''}), "
        f"{args.split} split of `{args.data}`, {len(frames)} frames, {refined['glasses']} glasses; the refined "
        f"depth {'of the cache `' + str(args.cache) + '`' if args.cache else 'of its own priors'}. The chain's "
        "depth only (no median over the glass, no sensor depth kept off it)."
    )
    results = {"source": name, "refined": refined, "settings": rows}
    write_report(args.out, heading, table(refined, rows), "sampling.json", results)
    return results


if __name__ == "__main__":
    main()
