"""Clutter removal with one depth method: rounds over seeded scenes, an attempt log, metrics, picture strips.

A round (:meth:`GraspRollout.run_scene`) loads a scene into PyBullet and repeats: observe it from the wrist camera
at the simulator's poses, complete the depth with the method, plan, execute the best grasp. It ends when the table
is clear, when no grasp is found, after ``max_consecutive_failures`` failures in a row, or after
``max_attempts``. Every attempt is a row of ``attempts.csv`` (rewritten atomically after each scene), and the
first ``strip_scenes`` scenes get a picture strip of their attempts.

:meth:`GraspRollout.run` is the rollout interface of the platform: ``run(pipeline) -> dict[str, float]`` for a
depth source, a method name, a TransDiff pipeline or a depth model (:func:`transdiff.grasp.sources.as_source`).
"""

from __future__ import annotations

import csv
import json
import logging
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from transdiff.geometry.camera import project
from transdiff.grasp import metrics
from transdiff.grasp.grasp_format import GRASP_COLUMNS, transform_grasps
from transdiff.grasp.gripper import GraspWorld, GripperConfig, execute_grasp, hand_urdf
from transdiff.grasp.observe import Observation, observe
from transdiff.grasp.planner import AntipodalPlanner, PlannerConfig
from transdiff.grasp.scenes import GraspScene, GraspSceneConfig, build_scene, scene_seeds, with_poses
from transdiff.grasp.sources import DepthEstimate, DepthSource, as_source
from transdiff.io import write_atomic
from transdiff.synth.scene import Scene
from transdiff.synth.sensor import SensorConfig

log = logging.getLogger(__name__)

#: the attempt log's columns (then the grasp in GraspNet's 17 columns, camera frame, prefixed ``grasp_``)
ATTEMPT_COLUMNS = (
    "method",
    "round",
    "scene",
    "scene_seed",
    "attempt",
    "objects",
    "remaining",
    "success",
    "removed",
    "reason",
    "target",
    "held",
    "fallen",
    "plan_seconds",
    "depth_seconds",
    "sim_seconds",
    "grasps_found",
    "uncertainty_at_contacts",
    "target_error",
    "target_bias",
)


@dataclass
class GraspBenchmarkConfig:
    num_scenes: int = 120
    seed: int = 0
    scene: GraspSceneConfig = field(default_factory=GraspSceneConfig)
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    gripper: GripperConfig = field(default_factory=GripperConfig)
    sensor: SensorConfig = field(default_factory=SensorConfig)
    #: "auto": path-trace the RGB only for methods that look at it; true / false: always / never
    render_rgb: bool | str = "auto"
    spp: int = 32
    variant: str = "auto"
    #: Dr.Jit threads for rendering (None: every core)
    threads: int | None = None
    #: where V-HACD decompositions of the glasses are cached (shared with the synthetic set's)
    cache_dir: str = "data/synthetic-cpu/.cache"
    max_consecutive_failures: int = 2
    #: attempts per round at most (None: 2 x objects + 2)
    max_attempts: int | None = None
    #: pass the method's uncertainty to the planner (its score then avoids uncertain contacts)
    use_uncertainty: bool = True
    #: picture strips of the attempts of the first this many scenes
    strip_scenes: int = 3
    #: remaining objects settle this long in the simulator before the first picture
    initial_settle_seconds: float = 1.0


@dataclass
class RoundResult:
    rows: list[dict]
    info: dict
    frames: list[dict] = field(default_factory=list)


class GraspRollout:
    """Runs the benchmark's scenes with a depth source; ``out_dir`` (optional) receives the CSVs and strips."""

    def __init__(self, config: GraspBenchmarkConfig, out_dir: str | Path | None = None, planner=None):
        self.config = config
        self.out_dir = Path(out_dir) if out_dir is not None else None
        self.cache_dir = Path(config.cache_dir)
        self.seeds = scene_seeds(config.seed, config.num_scenes)
        #: called as planner(depth, K, world_from_camera, uncertainty=, segmentation=) -> PlanResult
        self.planner = planner if planner is not None else AntipodalPlanner(config.planner)
        self._hand_file: Path | None = None

    @property
    def hand_file(self) -> Path:
        if self._hand_file is None:
            self._hand_file = hand_urdf(self.cache_dir)
        return self._hand_file

    def scene(self, index: int) -> GraspScene:
        if not 0 <= index < len(self.seeds):
            raise IndexError(f"scene {index} is not one of the benchmark's {len(self.seeds)} scenes")
        return build_scene(self.config.scene, self.seeds[index], self.cache_dir, index)

    def _render_rgb(self, source: DepthSource) -> bool:
        if self.config.render_rgb == "auto":
            return bool(source.needs_rgb)
        return bool(self.config.render_rgb)

    def observe(self, scene: Scene, grasp_scene: GraspScene, attempt: int, render_rgb: bool) -> Observation:
        """The wrist camera's frame of ``scene`` (``grasp_scene`` at the simulator's poses) before ``attempt``;
        the sensor's noise is seeded by the scene and the attempt, so every method sees the same raw depth."""
        config = self.config
        return observe(
            scene,
            np.random.default_rng([grasp_scene.seed, attempt, 1]),
            config.sensor,
            render_rgb=render_rgb,
            spp=config.spp,
            variant=config.variant,
            threads=config.threads,
            sample_id=f"{grasp_scene.name}-{attempt}",
        )

    def first_frame(self, index: int, render_rgb: bool = True) -> Observation:
        """The frame of scene ``index`` that its round's first attempt plans on (after the scene settles)."""
        grasp_scene = self.scene(index)
        with GraspWorld(grasp_scene, self.hand_file, self.config.gripper) as world:
            world.settle(self.config.initial_settle_seconds)
            scene = with_poses(grasp_scene, world.poses())
        return self.observe(scene, grasp_scene, 0, render_rgb)

    def run_scene(self, index: int, source: DepthSource, keep_frames: bool = False) -> RoundResult:
        """One round on scene ``index``: its attempt rows, a summary of the round, and (``keep_frames``) what the
        strip shows of each attempt."""
        config = self.config
        grasp_scene = self.scene(index)
        rows, frames = [], []
        objects = len(grasp_scene.scene.objects)
        limit = config.max_attempts or 2 * objects + 2
        end, failures = "max_attempts", 0
        with GraspWorld(grasp_scene, self.hand_file, config.gripper) as world:
            world.settle(config.initial_settle_seconds)
            for attempt in range(limit):
                if not world.bodies:
                    end = "cleared"
                    break
                scene = with_poses(grasp_scene, world.poses())
                observation = self.observe(scene, grasp_scene, attempt, self._render_rgb(source))
                estimate = source(observation)
                uncertainty = estimate.uncertainty if config.use_uncertainty else None
                plan = self.planner(
                    estimate.depth,
                    observation.K,
                    observation.world_from_camera,
                    uncertainty=uncertainty,
                    segmentation=observation.instance,
                )
                if len(plan.grasps) == 0:
                    end = "no_grasp"
                    if keep_frames:
                        frames.append(_frame(observation, estimate, None, "no grasp"))
                    break
                grasp = plan.grasps[0]
                world_grasp = transform_grasps(grasp[None], observation.world_from_camera)[0]
                started = time.perf_counter()
                outcome = execute_grasp(world, world_grasp)
                sim_seconds = time.perf_counter() - started
                row = {
                    "method": source.name,
                    "round": grasp_scene.name,
                    "scene": index,
                    "scene_seed": grasp_scene.seed,
                    "attempt": attempt,
                    "objects": objects,
                    "remaining": len(scene.objects),
                    "success": int(outcome.success),
                    "removed": len(outcome.held) if outcome.success else 0,
                    "reason": outcome.reason,
                    "target": int(grasp[16]),
                    "held": ";".join(str(i) for i in outcome.held),
                    "fallen": ";".join(str(i) for i in outcome.fallen),
                    "plan_seconds": round(plan.seconds, 4),
                    "depth_seconds": round(estimate.seconds, 4),
                    "sim_seconds": round(sim_seconds, 4),
                    "grasps_found": len(plan.grasps),
                    "uncertainty_at_contacts": ""
                    if uncertainty is None
                    else _contact_uncertainty(plan, uncertainty, config.planner.width_margin),
                }
                row |= _target_error(observation, estimate.depth, int(grasp[16]))
                row |= {
                    f"grasp_{name}": float(value) for name, value in zip(GRASP_COLUMNS, grasp, strict=True)
                }
                rows.append(row)
                if keep_frames:
                    label = f"{'success' if outcome.success else outcome.reason} (object {int(grasp[16])})"
                    frames.append(_frame(observation, estimate, grasp, label))
                failures = 0 if outcome.success else failures + 1
                if failures >= config.max_consecutive_failures:
                    end = "failures"
                    break
            else:
                end = "cleared" if not world.bodies else "max_attempts"
        info = {
            "method": source.name,
            "round": grasp_scene.name,
            "scene": index,
            "objects": objects,
            "attempts": len(rows),
            "removed": sum(r["removed"] for r in rows),
            "end": end,
            "shapes": ";".join(o.name for o in grasp_scene.scene.objects),
        }
        return RoundResult(rows, info, frames)

    def run(
        self,
        pipeline,
        scene_indices: list[int] | None = None,
        name: str | None = None,
        progress: bool = True,
    ) -> dict[str, float]:
        """Every scene (or ``scene_indices``) with ``pipeline``; returns :func:`metrics.summarize`'s numbers and
        writes ``attempts.csv``, ``rounds.csv``, ``metrics.json`` and strips to ``out_dir`` when it is set."""
        source = as_source(pipeline, name)
        indices = list(range(self.config.num_scenes)) if scene_indices is None else list(scene_indices)
        rows, rounds = [], []
        started = time.perf_counter()
        for position, index in enumerate(
            tqdm(indices, desc=f"grasp {source.name}", unit="scene", disable=not progress)
        ):
            result = self.run_scene(index, source, keep_frames=position < self.config.strip_scenes)
            rows += result.rows
            rounds.append(result.info)
            if self.out_dir is not None:
                self.write_logs(rows, rounds)
                if result.frames:
                    self.write_strip(result)
        summary = self.summarize(rows, rounds)
        summary["seconds"] = time.perf_counter() - started
        if self.out_dir is not None:
            self.write_metrics(source.name, summary, rows)
        return summary

    @staticmethod
    def summarize(rows: list[dict], rounds: list[dict]) -> dict[str, float]:
        empty = [r["objects"] for r in rounds if r["attempts"] == 0]
        return metrics.summarize(rows, empty)

    # --- files ---------------------------------------------------------------------------------------------

    def write_logs(self, rows: list[dict], rounds: list[dict]) -> None:
        columns = list(ATTEMPT_COLUMNS) + [f"grasp_{name}" for name in GRASP_COLUMNS]
        _write_csv(self.out_dir / "attempts.csv", columns, rows)
        _write_csv(
            self.out_dir / "rounds.csv",
            ["method", "round", "scene", "objects", "attempts", "removed", "end", "shapes"],
            rounds,
        )

    def write_metrics(self, method: str, summary: dict[str, float], rows: list[dict]) -> Path:
        payload = {
            "task": "grasp",
            "method": method,
            "grasp": summary,
            "by_target_error": metrics.success_by_target_error(rows),
            "config": json.loads(json.dumps(asdict(self.config), default=str)),
        }
        path = self.out_dir / "metrics.json"
        write_atomic(path, lambda tmp: tmp.write_text(json.dumps(payload, indent=2, sort_keys=True) + "\n"))
        return path

    def write_strip(self, result: RoundResult) -> Path:
        from transdiff.grasp.strip import attempt_strip
        from transdiff.visualize import save_figure

        title = f"{result.info['method']}: {result.info['round']} ({result.info['shapes']}), ended: {result.info['end']}"
        figure = attempt_strip(result.frames, title)
        return save_figure(figure, self.out_dir / "strips" / f"{result.info['round']}.png")


def _target_error(observation: Observation, depth: np.ndarray, target: int) -> dict[str, float | str]:
    """The method's depth error (m) on the grasped object, the glass the attempt stands or falls with: the median
    |error| and the median signed error (negative: nearer than it is) over its pixels with ground truth; empty for
    a grasp on no known object."""
    pixels = (observation.instance == target) & (observation.gt_depth > 0) & (depth > 0)
    if target <= 0 or not pixels.any():
        return {"target_error": "", "target_bias": ""}
    error = depth[pixels] - observation.gt_depth[pixels]
    return {
        "target_error": round(float(np.median(np.abs(error))), 5),
        "target_bias": round(float(np.median(error)), 5),
    }


def _contact_uncertainty(plan, uncertainty: np.ndarray, width_margin: float) -> float:
    """The method's uncertainty (m) at the chosen grasp's two contacts (their projections into the image): the
    hand opened ``width_margin`` beyond each contact."""
    grasp = plan.grasps[0]
    rotation, centre = grasp[4:13].reshape(3, 3), grasp[13:16]
    half = max(grasp[1] / 2 - width_margin, 0.0)
    values = []
    for side in (-1.0, 1.0):
        point = centre + side * half * rotation[:, 1]
        if point[2] <= 0:
            continue
        u, v = np.round(project(point, plan.K)).astype(int)
        if 0 <= v < uncertainty.shape[0] and 0 <= u < uncertainty.shape[1]:
            values.append(float(uncertainty[v, u]))
    return round(float(np.mean(values)), 5) if values else float("nan")


def _frame(observation: Observation, estimate: DepthEstimate, grasp, label: str) -> dict:
    return {
        "rgb": observation.rgb if observation.rendered else None,
        "raw_depth": observation.raw_depth,
        "depth": estimate.depth,
        "gt_depth": observation.gt_depth,
        "K": observation.K,
        "grasp": None if grasp is None else np.asarray(grasp),
        "label": label,
    }


def _write_csv(path: Path, columns: list[str], rows: list[dict]) -> None:
    def write(tmp: Path) -> None:
        with open(tmp, "w", newline="") as handle:
            writer = csv.DictWriter(handle, fieldnames=columns, extrasaction="ignore")
            writer.writeheader()
            writer.writerows(rows)

    write_atomic(path, write)
