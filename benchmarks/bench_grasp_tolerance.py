"""How accurate must the glass depth be for grasping? The grasp benchmark on depth blended between the ground
truth and a depth method's estimate.

Each frame's depth is ``gt + alpha * (estimate - gt)`` on the glass pixels (the sensor's exact depth elsewhere), so
``alpha = 0`` is the oracle, ``alpha = 1`` the method itself, and in between the method's own error pattern shrunk
by ``alpha``. The success rate against the glass RMSE it leaves says how far a method is from the accuracy the
planner and gripper need.

Run: ``python benchmarks/bench_grasp_tolerance.py --method transdiff --checkpoint <ckpt> --priors-checkpoint
<ckpt> --alphas 0,0.25,0.5,1 --scenes 30`` (``--method regression --checkpoint <ckpt>`` works too). Prints a row
per alpha (SR, DR, glass RMSE and median error) and writes ``<out>/tolerance.md`` and ``<out>/alpha-*/`` attempt
logs.

``--errors offset:0.01,closer:0.01,noise:0.01,smooth:0.01`` asks which kind of glass error the grasp tolerates:
the ground truth with an error of one kind and size (m) on the glass pixels instead of a method's (``offset``:
farther along the ray, ``closer``: nearer, ``noise``: independent per pixel with that standard deviation,
``smooth``: noise blurred over ``SMOOTH_SIGMA_PX`` and scaled to that standard deviation); no model is loaded.
Two kinds ask what a predicted mask's outline does, their size in pixels: ``trim`` gives the glass's outer band of
that width the sensor's depth where it has one (a mask that is tight, with the raw depth kept outside it), ``grow``
extends the glass's depth that far over the background around it (a mask that spills, with the glass's depth
carried into the spill).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import yaml
from scipy.ndimage import binary_erosion, distance_transform_edt, gaussian_filter

from transdiff.grasp.benchmark import benchmark_config
from transdiff.grasp.rollout import GraspRollout
from transdiff.grasp.sources import DepthEstimate, DepthSource, build_source
from transdiff.io import write_atomic


class BlendedSource(DepthSource):
    """``gt + alpha * (estimate - gt)`` on the glass; records the glass errors it leaves."""

    needs_rgb = True

    def __init__(self, source: DepthSource, alpha: float):
        self.source, self.alpha = source, alpha
        self.name = f"{source.name}-alpha{alpha:g}"
        self.errors: list[np.ndarray] = []

    def estimate(self, observation) -> DepthEstimate:
        gt, glass = observation.gt_depth, observation.mask & (observation.gt_depth > 0)
        blended = gt.copy()
        if self.alpha:  # alpha 0 is the oracle: no need to run the method
            blended[glass] += self.alpha * (self.source(observation).depth[glass] - gt[glass])
        self.errors.append(blended[glass] - gt[glass])
        return DepthEstimate(blended)


#: the blur (pixels at 320x240) of the ``smooth`` error: a glass is 20-60 px wide there
SMOOTH_SIGMA_PX = 6.0
ERROR_KINDS = ("offset", "closer", "noise", "smooth", "trim", "grow")
#: the kinds whose size is in pixels, not metres
OUTLINE_KINDS = ("trim", "grow")


class PerturbedSource(DepthSource):
    """The ground truth with an error of one kind and size (m) on the glass; records the glass errors it leaves."""

    def __init__(self, kind: str, size: float, seed: int = 0):
        if kind not in ERROR_KINDS:
            raise ValueError(f"unknown error kind {kind!r}: use one of {', '.join(ERROR_KINDS)}")
        self.kind, self.size = kind, size
        self.rng = np.random.default_rng(seed)
        self.name = f"{kind}-{size:g}"
        self.errors: list[np.ndarray] = []

    def estimate(self, observation) -> DepthEstimate:
        gt, glass = observation.gt_depth, observation.mask & (observation.gt_depth > 0)
        if self.kind in OUTLINE_KINDS:
            return self._outline(observation, gt, glass)
        if self.kind in ("offset", "closer"):
            error = np.full(gt.shape, self.size if self.kind == "offset" else -self.size)
        else:
            error = self.rng.standard_normal(gt.shape)
            if self.kind == "smooth":
                error = gaussian_filter(error, SMOOTH_SIGMA_PX)
            error *= self.size / max(float(error.std()), 1e-12)
        perturbed = gt.copy()
        perturbed[glass] += error[glass]
        self.errors.append(perturbed[glass] - gt[glass])
        return DepthEstimate(perturbed)

    def _outline(self, observation, gt: np.ndarray, glass: np.ndarray) -> DepthEstimate:
        pixels = int(self.size)
        perturbed = gt.copy()
        if self.kind == "trim":
            band = glass & ~binary_erosion(glass, iterations=pixels)
            sensed = band & (observation.raw_depth > 0)
            perturbed[sensed] = observation.raw_depth[sensed]
        else:
            distance, (rows, cols) = distance_transform_edt(~glass, return_indices=True)
            spill = ~glass & (distance <= pixels) & glass.any()
            perturbed[spill] = np.minimum(gt[spill], gt[rows[spill], cols[spill]])
        self.errors.append(perturbed[glass] - gt[glass])
        return DepthEstimate(perturbed)


def _row(label: str, errors: list[np.ndarray], summary: dict) -> str:
    errors = np.concatenate(errors) if errors else np.zeros(1)
    return (
        f"| {label} | {np.sqrt(np.mean(errors**2)):.4f} | {np.median(np.abs(errors)):.4f} | "
        f"{100 * summary['sr']:.1f} | {100 * summary['dr']:.1f} | {int(summary['attempts'])} |"
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--method", default="transdiff", choices=("transdiff", "regression", "cleargrasp"))
    parser.add_argument("--checkpoint", help="the method's checkpoint (transdiff, regression)")
    parser.add_argument("--priors-checkpoint", help="geometry priors (cleargrasp, transdiff's refiner)")
    parser.add_argument("--num-inference-steps", type=int, default=5, help="TransDiff's DDIM steps")
    parser.add_argument("--alphas", default="0,0.25,0.5,1", help="comma-separated blend factors")
    parser.add_argument(
        "--errors",
        help="kind:size,... on the ground truth instead of a method (kinds: " + ", ".join(ERROR_KINDS) + ")",
    )
    parser.add_argument(
        "--planner",
        nargs="*",
        default=[],
        metavar="KEY=VALUE",
        help="PlannerConfig fields for every run, e.g. friction=0.4",
    )
    parser.add_argument("--scenes", type=int, default=30, help="the first this many benchmark scenes")
    parser.add_argument("--cache-dir", default="data/synthetic-cpu/.cache", help="V-HACD cache (make data's)")
    parser.add_argument("--out", default="outputs/bench/grasp_tolerance")
    args = parser.parse_args(argv)

    out = Path(args.out)
    try:
        planner = {key: yaml.safe_load(value) for key, value in (item.split("=", 1) for item in args.planner)}
    except ValueError:
        parser.error(f"--planner {args.planner}: write KEY=VALUE pairs, e.g. friction=0.4")
    config = benchmark_config(
        {
            "num_scenes": args.scenes,
            "cache_dir": args.cache_dir,
            "render_rgb": not args.errors,
            "planner": planner,
        }
    )
    if args.errors:
        try:
            runs = [
                (kind, float(size)) for kind, size in (item.split(":") for item in args.errors.split(","))
            ]
        except ValueError:
            parser.error(f"--errors {args.errors!r}: write kind:size pairs, e.g. offset:0.01,noise:0.005")
        sources = [
            (
                f"{kind} {size:g} {'px' if kind in OUTLINE_KINDS else 'm'}",
                f"{kind}-{size:g}",
                PerturbedSource(kind, size),
            )
            for kind, size in runs
        ]
        title, first = "the ground truth with one kind of glass error", "error"
    else:
        options = {"num_inference_steps": args.num_inference_steps, "num_samples": 1}
        source = build_source(args.method, args.checkpoint, args.priors_checkpoint, pipeline_options=options)
        alphas = [float(a) for a in args.alphas.split(",")]
        sources = [(f"{a:g}", f"alpha-{a:g}", BlendedSource(source, a)) for a in alphas]
        title, first = f"{args.method} blended with the ground truth", "alpha"
    lines = [
        f"# Grasping against glass depth error: {title}, {args.scenes} scenes"
        + (f", planner {' '.join(args.planner)}" if args.planner else ""),
        "",
        f"| {first} | glass RMSE (m) | glass median abs error (m) | SR (%) | DR (%) | attempts |",
        "|---|---|---|---|---|---|",
    ]
    for label, folder, perturbed in sources:
        summary = GraspRollout(config, out / folder).run(perturbed)
        row = _row(label, perturbed.errors, summary)
        print(row, flush=True)
        lines.append(row)
    text = "\n".join(lines) + "\n"
    write_atomic(out / "tolerance.md", lambda tmp: tmp.write_text(text))
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
