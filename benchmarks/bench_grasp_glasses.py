"""Per-glass depth error on the grasp benchmark's frames, and which geometry prior it comes from.

A grasp stands or falls with the depth of the glass the hand reaches for, so this bench scores methods per glass
on what the grasp benchmark's camera sees: the first frame of each grasp scene (rendered, after the scene
settles: the frame its round's first attempt plans on). Per method it prints the test set's per-glass figures:
the median over glasses of each glass's median |error|, and the share of glasses within 1 and 2 cm and worse
than 5 cm. Methods: the raw sensor, the refined depth (ClearGrasp: priors, then the global optimization) and
TransDiff with the grasp benchmark's settings (``conf/grasp.yaml``'s ``sources.transdiff``).

``--ablate`` runs the global optimization with the priors network's mask, boundaries or normals replaced by the
ground truth's, one at a time and all three: which prior a better network has to fix (with the true normals
without the round outline, as the oracle does).

Run: ``python benchmarks/bench_grasp_glasses.py --scenes 60 [--weights <folder>] [--priors-checkpoint <ckpt>]
[--ablate]``. Frames are cached in ``--frames`` (one ``.npz`` a scene), so a second run, with other priors,
renders nothing.
"""

from __future__ import annotations

import argparse
import copy
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from transdiff.grasp.benchmark import benchmark_config
from transdiff.grasp.observe import Observation
from transdiff.grasp.rollout import GraspRollout
from transdiff.io import write_atomic
from transdiff.metrics.glass import per_glass_errors, summarize_glasses
from transdiff.models.cleargrasp import oracle_priors
from transdiff.pipeline import TransDiffPipeline
from transdiff.weights import SHIPPED_WEIGHTS

#: which priors come from the ground truth in each ``--ablate`` row (m: mask, b: boundaries, n: normals)
ABLATIONS = {"network": "", "true mask": "m", "true boundaries": "b", "true normals": "n", "all true": "mbn"}
PRIOR_KEYS = {"m": "mask_prob", "b": "boundary_prob", "n": "normals"}
FRAME_FIELDS = ("rgb", "raw_depth", "gt_depth", "instance", "mask", "normals", "boundaries", "K")


def save_frame(frame: Observation, path: Path) -> None:
    arrays = {k: getattr(frame, k) for k in (*FRAME_FIELDS, "world_from_camera")}

    def write(tmp: Path) -> None:
        with open(tmp, "wb") as file:  # a file object: savez would append .npz to a path
            np.savez_compressed(file, **arrays)

    write_atomic(path, write)


def cached_frame(rollout: GraspRollout, index: int, folder: Path) -> Observation:
    """The first frame of scene ``index``, rendered once and kept in ``folder`` as ``scene<index>.npz``."""
    path = folder / f"scene{index:03d}.npz"
    if not path.is_file():
        save_frame(rollout.first_frame(index, render_rgb=True), path)
    arrays = np.load(path)
    return Observation(
        **{k: arrays[k] for k in FRAME_FIELDS},
        world_from_camera=arrays["world_from_camera"],
        rendered=True,
        sample_id=path.stem,
    )


def glass_errors(depth: torch.Tensor, frame: Observation) -> torch.Tensor:
    """Median |error| (m) of every glass of the frame with enough pixels (``metrics.glass``)."""
    gt = torch.from_numpy(frame.gt_depth)[None, None].float()
    ids = torch.from_numpy(np.where(frame.mask, frame.instance, 0))[None, None]
    return per_glass_errors(depth.float().reshape(gt.shape), gt, ids)[0]


def table(errors: dict[str, list[torch.Tensor]]) -> list[str]:
    lines = [
        "| depth | glasses | median glass error (cm) | within 1 cm (%) | within 2 cm (%) | worse than 5 cm (%) |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for name, values in errors.items():
        glasses = torch.cat(values)[:, None]
        s = summarize_glasses(glasses, torch.ones(len(glasses), dtype=torch.bool))
        lines.append(
            f"| {name} | {s['num_glasses']} | {100 * s['median_error']:.2f} | {s['under_1cm']:.1f} "
            f"| {s['under_2cm']:.1f} | {s['over_5cm']:.1f} |"
        )
    return lines


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenes", type=int, default=30, help="the first this many benchmark scenes")
    parser.add_argument(
        "--weights", default=str(SHIPPED_WEIGHTS), help="the weights folder (transdiff-export)"
    )
    parser.add_argument("--priors-checkpoint", help="geometry priors instead of the weights folder's")
    parser.add_argument("--ablate", action="store_true", help="also the optimization with true priors")
    parser.add_argument("--cache-dir", default="data/synthetic-cpu/.cache", help="V-HACD cache (make data's)")
    parser.add_argument("--frames", default="outputs/bench/grasp_frames", help="the rendered frames' cache")
    parser.add_argument("--out", default="outputs/bench/grasp_glasses.md")
    args = parser.parse_args(argv)

    # the settings the grasp benchmark runs: the weights' recommended ones (weights.json `pipeline`)
    pipeline = TransDiffPipeline.from_pretrained(args.weights, priors_checkpoint=args.priors_checkpoint)
    refiner = pipeline.model.refiner
    # true normals are the glass's own: like the oracle, the optimization takes no round outline in their place
    true_normals_refiner = copy.copy(refiner)
    true_normals_refiner.outline_band_px = 0
    rollout = GraspRollout(benchmark_config({"num_scenes": args.scenes, "cache_dir": args.cache_dir}))
    folder = Path(args.frames)
    folder.mkdir(parents=True, exist_ok=True)
    errors: dict[str, list[torch.Tensor]] = {
        "raw sensor (holes as 0 m)": [],
        "refined (ClearGrasp)": [],
        "TransDiff": [],
    }
    ablated: dict[str, list[torch.Tensor]] = {f"refined, {name} priors": [] for name in ABLATIONS}
    for index in tqdm(range(args.scenes), desc="grasp frames", unit="scene"):
        frame = cached_frame(rollout, index, folder)
        batch = frame.batch()
        out = pipeline.run_batch(batch, generator=torch.Generator().manual_seed(0))
        errors["raw sensor (holes as 0 m)"].append(glass_errors(batch["raw_depth"], frame))
        errors["refined (ClearGrasp)"].append(glass_errors(out["refined_depth"], frame))
        errors["TransDiff"].append(glass_errors(out["depth"], frame))
        if args.ablate:
            network, true = refiner.predict_priors(batch), oracle_priors(batch)
            for name, which in ABLATIONS.items():
                priors = {key: (true if code in which else network)[key] for code, key in PRIOR_KEYS.items()}
                solver = true_normals_refiner if "n" in which else refiner
                ablated[f"refined, {name} priors"].append(glass_errors(solver.optimize(batch, priors), frame))
    priors = args.priors_checkpoint or f"the priors of {args.weights}"
    lines = [
        f"# Per-glass depth error on the first frames of {args.scenes} grasp scenes, {priors}",
        "",
        f"TransDiff: the diffusion of {args.weights}, {pipeline.settings}.",
        "",
        *table(errors),
    ]
    if args.ablate:
        lines += ["", "The global optimization with priors from the network or the ground truth:", ""]
        lines += table(ablated)
    text = "\n".join(lines) + "\n"
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(out, lambda tmp: tmp.write_text(text))
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
