"""``transdiff-export``: publish the models of a ``make cpu`` run (or of checkpoints) as a weights folder.

    transdiff-export outputs/cpu --out weights/cpu        # make weights: the plan's transdiff, priors, regression
    transdiff-export --transdiff <ckpt> --priors <ckpt> --out weights/mine
    transdiff-export --priors <ckpt> --base weights/cpu --out weights/cpu  # one part of the set replaced

A folder that already holds a published set is only overwritten with ``--replace`` (or as its own ``--base``):
one set is published, and it is replaced when a better one is measured, not by the next run's export.

Writes ``weights.json``, ``<part>.safetensors`` (half precision unless ``--dtype``), ``MODEL_CARD.md`` (data,
commands, metrics of each run, the half-precision check) and ``reference.npz``: the full-precision checkpoint's
depth on one test frame, which the tests compare the shipped weights against.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
from dataclasses import asdict
from pathlib import Path

import numpy as np
import yaml

from transdiff.data.synthetic import SyntheticGlass
from transdiff.models.base import PlatformModel
from transdiff.models.checkpoint import model_from_checkpoint
from transdiff.models.priors import GeometryPriors
from transdiff.models.transdiff import TransDiff
from transdiff.pipeline import PipelineSettings, TransDiffPipeline
from transdiff.report import read_metrics
from transdiff.stages import DONE_FILE, best_checkpoint
from transdiff.weights import (
    CARD_FILE,
    DTYPES,
    INDEX_FILE,
    SHIPPED_WEIGHTS,
    export_weights,
    load_part,
    read_index,
)

PARTS = ("transdiff", "priors", "regression")
#: the ``make cpu`` stage each part comes from, where its name differs: the published TransDiff is the K = 2
#: training, whose 2 DDIM steps x 5 chains are the weights' setting
PLAN_STAGES = {"transdiff": "transdiff-k2"}
#: DDIM steps and chains of the reference depth (one chain: the comparison needs no sampling spread)
REFERENCE_STEPS = 5


def _reference_frame(data_root: Path) -> dict[str, np.ndarray]:
    """The first test frame of a synthetic set, as a camera gives it (uint8 RGB, raw depth in metres, K)."""
    sample = SyntheticGlass(data_root, "test", None)[0]
    rgb = (sample["rgb"].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)
    return {"rgb": rgb, "raw_depth": sample["raw_depth"][0].numpy(), "K": sample["K"].numpy()}


def _depth(pipeline: TransDiffPipeline, frame: dict) -> np.ndarray:
    return pipeline(frame["rgb"], frame["raw_depth"], frame["K"])["depth"]


def _metrics_lines(runs: dict[str, Path]) -> list[str]:
    lines = ["| run | subset | transparent RMSE (m) | δ1.05 (%) | median glass error (cm) | glasses > 5 cm (%) |",
             "|---|---|---:|---:|---:|---:|"]  # fmt: skip
    for name, run in runs.items():
        metrics = read_metrics(run)
        subsets = metrics["test"]["transparent"]["per_subset"]
        glasses = metrics.get("test_glass", {}).get("per_subset", {})
        for subset, t in subsets.items():
            g = glasses.get(subset, {})
            lines.append(
                f"| {name} | {subset} | {t['rmse']:.4f} | {t['delta1.05']:.1f} "
                f"| {100 * g.get('median_error', float('nan')):.2f} | {g.get('over_5cm', float('nan')):.1f} |"
            )
    return lines


def plan_card(
    plan_dir: Path, data_root: Path, half_error_mm: float, checkpoints: dict[str, Path]
) -> tuple[str, dict]:
    """The model card's text and ``weights.json``'s extra keys from a ``make cpu`` folder; the metrics are those
    of the runs whose checkpoints are published."""
    manifest = json.loads((data_root / "manifest.json").read_text())
    splits = {name: len(ids) for name, ids in manifest.get("splits", {}).items()}
    stages = {p.parent.name: json.loads(p.read_text()) for p in sorted(plan_dir.glob(f"*/{DONE_FILE}"))}
    # <run>/checkpoints/<file>.ckpt -> <run>; ClearGrasp's figures are the priors with the global optimization
    runs = {
        part: Path(checkpoints[part]).parents[1]
        for part in ("transdiff", "regression")
        if part in checkpoints
    }
    if "eval-cleargrasp" in stages:
        runs["eval-cleargrasp"] = plan_dir / "eval-cleargrasp"
    commands = [
        f"- `{name}` ({record['wall_s'] / 60:.1f} min): `{portable_command(record['command'])}`"
        for name, record in stages.items()
    ]
    card = f"""# TransDiff weights: the `cpu` profile

Trained on our synthetic glass only (`make data`: generator {manifest.get("generator_version")}, profile
`{manifest.get("profile")}`, {manifest.get("num_scenes")} scenes at {manifest.get("width")}x{manifest.get("height")},
splits {splits}), on 2 CPU cores. Depth in metres; the networks work at {manifest.get("height")}x{manifest.get("width")}
(`transdiff-infer` resizes any frame to it and back). Real glass looks different from these renders: expect
the figures below to be optimistic on a real camera's frames.

Half precision changes the depth by {half_error_mm:.3f} mm (median over the reference frame) against the
full-precision checkpoint (`reference.npz`, {REFERENCE_STEPS} DDIM steps, one chain).

## Test metrics of the runs (transparent pixels)

{chr(10).join(_metrics_lines(runs))}

`eval-cleargrasp` is the priors part with the global optimization (ClearGrasp's method).

## Commands (`make cpu`, {portable_command(str(plan_dir.resolve()))})

{chr(10).join(commands)}
"""
    extra = {
        "data": {
            "root": str(data_root),
            "generator_version": manifest.get("generator_version"),
            "splits": splits,
        },
        "half_precision_median_error_mm": half_error_mm,
        "metrics": {name: read_metrics(run).get("test") for name, run in runs.items()},
        "commands": {name: portable_command(record["command"]) for name, record in stages.items()},
    }
    return card, extra


def _pipeline(parts: dict, steps: int) -> TransDiffPipeline:
    """The TransDiff pipeline of ``parts`` (checkpoints or published models), with the priors part as its
    priors (which may be other than those the transdiff checkpoint names: its refiner's)."""
    transdiff, priors = parts["transdiff"], parts["priors"]
    if not isinstance(transdiff, PlatformModel):
        transdiff = model_from_checkpoint(transdiff, expected_stage=TransDiff.stage)
    priors_checkpoint = None if isinstance(priors, PlatformModel) else str(priors)
    if priors_checkpoint is not None:
        priors = model_from_checkpoint(priors_checkpoint, expected_stage=GeometryPriors.stage)
    if transdiff.refiner is not None:
        transdiff.refiner.use_priors(priors, priors_checkpoint)
    return TransDiffPipeline(transdiff, num_inference_steps=steps, num_samples=1)


def recorded_settings(folder: Path, options: list[str], parser: argparse.ArgumentParser) -> dict:
    """The pipeline settings a new folder records: those of ``folder`` (where it holds a set) updated by the
    ``KEY=VALUE`` options, checked by :class:`PipelineSettings`."""
    settings = read_index(folder).get("pipeline", {}) if (folder / INDEX_FILE).is_file() else {}
    for option in options:
        key, sep, value = option.partition("=")
        if not sep:
            parser.error(f"--pipeline {option}: expected KEY=VALUE")
        settings[key] = yaml.safe_load(value)
    try:
        return asdict(PipelineSettings.from_mapping(settings, "--pipeline"))
    except (TypeError, ValueError) as error:
        parser.error(str(error))


def _base_card(base: Path) -> str:
    """The published card of ``base`` without its files table, which export writes anew."""
    return (base / CARD_FILE).read_text().split("\n## Files\n")[0].rstrip()


def portable_command(command: str) -> str:
    """A recorded command as anyone runs it from a checkout: no interpreter path, paths relative to the checkout."""
    root = f"{Path(os.environ.get('PROJECT_ROOT') or Path.cwd()).resolve()}/"
    return command.replace(f"{sys.executable} ", "python ").replace(root, "")


def main(argv: list[str] | None = None) -> Path:
    parser = argparse.ArgumentParser(prog="transdiff-export", description=__doc__.splitlines()[0])
    parser.add_argument("plan_dir", nargs="?", type=Path, help="a `make cpu` folder (outputs/cpu)")
    for part in PARTS:
        stage = PLAN_STAGES.get(part, part)
        parser.add_argument(
            f"--{part}", type=Path, help=f"the {part} checkpoint (default: the plan's {stage} best)"
        )
    parser.add_argument(
        "--base",
        type=Path,
        help="a published weights folder whose parts stand in for those not given (replace one part of a set)",
    )
    parser.add_argument(
        "--card", type=Path,
        help="a Markdown file: the card's text (what the model is, its data, use and limits, figures); default: "
        "the plan's generated card, or the --base card (weights.json `sources` records what replaced which part)",
    )  # fmt: skip
    parser.add_argument(
        "--data", type=Path, default=Path("data/synthetic-cpu"), help="the set it was trained on"
    )
    parser.add_argument(
        "--out", type=Path, default=SHIPPED_WEIGHTS, help="default: the shipped set, %(default)s"
    )
    parser.add_argument("--dtype", default="float16", choices=sorted(DTYPES))
    parser.add_argument(
        "--pipeline", nargs="+", default=[], metavar="KEY=VALUE",
        help="the recommended pipeline settings the folder records (transdiff.pipeline.PipelineSettings fields, "
        "e.g. glass_median_px=5), on top of those --base (else the set in --out) records",
    )  # fmt: skip
    parser.add_argument(
        "--replace", action="store_true", help="overwrite the published set in --out (compare its card first)"
    )
    args = parser.parse_args(argv)
    # weights/cpu is a link to the package's folder: stage beside, and replace, the folder itself
    args.out = args.out.resolve()
    published = (args.out / INDEX_FILE).is_file()
    if published and not args.replace and (args.base is None or args.base.resolve() != args.out):
        parser.error(
            f"{args.out} already holds a published set (its figures: {args.out / CARD_FILE}); a new one replaces "
            "it only when it measures better: compare, then pass --replace (make weights ARGS=--replace), or "
            "write elsewhere with --out"
        )
    settings = recorded_settings(args.base if args.base is not None else args.out, args.pipeline, parser)
    checkpoints = {p: getattr(args, p) for p in PARTS if getattr(args, p)}
    if args.plan_dir is not None:
        for part in PARTS:
            stage = args.plan_dir / PLAN_STAGES.get(part, part)
            if part not in checkpoints and (stage / DONE_FILE).is_file():
                checkpoints[part] = best_checkpoint(stage)
    base_parts = (
        [] if args.base is None else [p for p in read_index(args.base)["parts"] if p not in checkpoints]
    )
    parts = dict(checkpoints) | {part: load_part(args.base, part) for part in base_parts}
    if not {"transdiff", "priors"} <= set(parts):
        parser.error(
            "need the transdiff and priors parts: pass a `make cpu` folder, --transdiff --priors, or --base"
        )
    frame = _reference_frame(args.data)
    reference = _depth(_pipeline(parts, REFERENCE_STEPS), frame)
    staging = args.out.with_name(f".{args.out.name}.check")
    export_weights(parts, staging, args.dtype)
    half = _depth(
        TransDiffPipeline.from_pretrained(staging, num_inference_steps=REFERENCE_STEPS, num_samples=1), frame
    )
    error_mm = float(np.median(np.abs(half - reference)) * 1000)
    if args.plan_dir is not None:
        card, extra = plan_card(args.plan_dir, args.data, error_mm, checkpoints)
    elif args.base is not None:
        card = _base_card(args.base)
        # the base's test figures and commands are those of the models it had: gone with any part replaced
        stale = ("metrics", "commands") if checkpoints else ()
        dropped = ("format", "image_size", "parts", *stale)
        kept = {k: v for k, v in read_index(args.base).items() if k not in dropped}
        extra = kept | {"half_precision_median_error_mm": error_mm}
    else:
        card = f"# Weights `{args.out.name}`\n\nHalf precision changes the depth by {error_mm:.3f} mm (median).\n"
        extra = {"half_precision_median_error_mm": error_mm}
    if args.card is not None:
        card = args.card.read_text()
    extra["sources"] = {p: portable_command(str(c)) for p, c in checkpoints.items()} | {
        p: f"{args.base}" for p in base_parts
    }
    extra["pipeline"] = settings
    reference_arrays = frame | {"depth": reference, "num_inference_steps": np.array(REFERENCE_STEPS)}
    out = export_weights(parts, args.out, args.dtype, card, extra, reference_arrays)
    shutil.rmtree(staging, ignore_errors=True)
    kept = f" (kept from {args.base}: {', '.join(base_parts)})" if base_parts else ""
    print(f"wrote {out}: {', '.join(checkpoints)}{kept}; half precision: {error_mm:.3f} mm median change")
    return out


def console_main() -> None:
    """The ``transdiff-export`` command: :func:`main`, exit status 0. The folder ``main`` returns is for Python
    callers: a console script hands its return value to ``sys.exit``, which exits 1 for anything but a number."""
    main()


if __name__ == "__main__":
    console_main()
