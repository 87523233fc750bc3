"""The grasp benchmark in simulation: deterministic scenes, the Panda hand lifting a glass planned on the
ground-truth point cloud, the rollout's logs, the depth sources' errors, the training callback, and
the ``transdiff-grasp`` entry point."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import lightning as L
import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from torch.utils.data import DataLoader, TensorDataset

from conftest import run_cli
from transdiff.callbacks.grasp_rollout import GraspRolloutCallback
from transdiff.cli import CONFIG_DIR
from transdiff.grasp.benchmark import benchmark_config
from transdiff.grasp.grasp_format import MAX_WIDTH, transform_grasps
from transdiff.grasp.gripper import GraspWorld, execute_grasp, hand_urdf
from transdiff.grasp.hand import hand_collides, hand_geometry
from transdiff.grasp.metrics import read_log, summarize
from transdiff.grasp.observe import observe
from transdiff.grasp.planner import PlannerConfig, plan_grasps
from transdiff.grasp.rollout import GraspBenchmarkConfig, GraspRollout
from transdiff.grasp.scenes import GraspSceneConfig, build_scene, scene_seeds, with_poses
from transdiff.grasp.sources import GroundTruthSource, RawSource, build_source
from transdiff.models.base import DepthCompletionModel
from transdiff.models.task import as_lightning

ONE_TUMBLER = {"min_objects": 1, "max_objects": 1, "shapes": ["tumbler"], "variants_per_shape": 1}


@pytest.fixture(scope="session")
def grasp_cache(tmp_path_factory) -> Path:
    """V-HACD decompositions and the hand's URDF, shared by the tests (one tumbler's decomposition: ~1 s)."""
    return tmp_path_factory.mktemp("grasp-cache")


def _benchmark(cache: Path, **overrides) -> GraspBenchmarkConfig:
    values = {
        "num_scenes": 4,
        "seed": 0,
        "cache_dir": str(cache),
        "threads": 1,
        "strip_scenes": 1,
        "scene": dict(ONE_TUMBLER),
    } | overrides
    return benchmark_config(values)


def test_scenes_are_deterministic_for_a_seed(grasp_cache):
    config = GraspSceneConfig(min_objects=3, max_objects=3, shapes=("tumbler",), variants_per_shape=1)
    seed = scene_seeds(7, 3)[1]
    assert scene_seeds(7, 3)[1] == seed and scene_seeds(7, 5)[:3] == scene_seeds(7, 3)
    first, again = build_scene(config, seed, grasp_cache), build_scene(config, seed, grasp_cache)
    assert [o.name for o in first.scene.objects] == [o.name for o in again.scene.objects]
    for a, b in zip(first.scene.objects, again.scene.objects, strict=True):
        assert np.allclose(a.pose, b.pose, atol=1e-9)
    assert np.allclose(first.scene.camera.world_from_camera, again.scene.camera.world_from_camera)
    assert np.array_equal(first.scene.table.texture, again.scene.table.texture)
    # packed: upright, on the table, apart
    centres = np.array([o.pose[:2, 3] for o in first.scene.objects])
    for o in first.scene.objects:
        assert o.pose[2, 2] > 0.999 and abs(o.pose[2, 3]) < 0.003
    gaps = [np.linalg.norm(centres[i] - centres[j]) for i in range(3) for j in range(i + 1, 3)]
    assert min(gaps) > 2 * 0.03 + config.clearance - 0.01
    other = build_scene(config, scene_seeds(7, 3)[2], grasp_cache)
    assert not np.allclose(centres, [o.pose[:2, 3] for o in other.scene.objects])


def test_the_collision_check_finds_the_points_that_the_plain_plane_test_finds():
    """The box and plane-share shortcuts of hand_collides change no answer: every point within the margin of a
    swept hull's planes counts, no other."""
    hand = hand_geometry(0.05)
    rng = np.random.default_rng(0)

    def plain(points, opening, margin, tolerated):
        inside = sum(
            int(np.all(points @ n.T + (b - n[:, 1] * shift) <= margin, axis=1).sum())
            for (n, b), shift in ((hand.palm, 0.0), (hand.left, opening / 2), (hand.right, -opening / 2))
        )
        return inside > tolerated

    answers = []
    for _ in range(60):
        points = rng.normal(size=(2000, 3)) * 0.15 + [0.0, 0.0, 0.08]
        opening, tolerated = rng.uniform(0.0, MAX_WIDTH), int(rng.integers(0, 60))
        expected = plain(points, opening, 0.002, tolerated)
        assert hand_collides(points, opening, hand, 0.002, tolerated) == expected
        answers.append(expected)
    assert 0 < sum(answers) < len(answers)  # both answers occur


def test_the_hand_lifts_a_glass_planned_on_the_ground_truth_cloud(grasp_cache):
    config = GraspSceneConfig(**{**ONE_TUMBLER, "shapes": ("tumbler",)})
    grasp_scene = build_scene(config, scene_seeds(0, 1)[0], grasp_cache)
    with GraspWorld(grasp_scene, hand_urdf(grasp_cache)) as world:
        world.settle()
        scene = with_poses(grasp_scene, world.poses())
        observation = observe(scene, np.random.default_rng(0), threads=1)
        plan = plan_grasps(
            observation.gt_depth,
            observation.K,
            observation.world_from_camera,
            segmentation=observation.instance,
        )
        assert len(plan.grasps) > 0 and plan.grasps[0, 16] == 1  # on the tumbler (instance 1)
        assert np.all(np.diff(plan.grasps[:, 0]) <= 0)  # best first
        assert np.all((plan.grasps[:, 1] > 0) & (plan.grasps[:, 1] <= MAX_WIDTH))
        grasp = transform_grasps(plan.grasps[:1], observation.world_from_camera)[0]
        before = world.pose(1)[2, 3]
        outcome = execute_grasp(world, grasp)
        assert outcome.success, outcome
        assert outcome.held == [1] and 1 not in world.bodies
        assert outcome.width > 0.03  # held across the glass, not closed on nothing
        assert before < 0.003


def test_the_gear_keeps_the_fingers_centred(grasp_cache):
    """PyBullet ignores URDF <mimic>: with only the first finger driven, the gear constraint moves the second."""
    import pybullet as pb

    grasp_scene = build_scene(GraspSceneConfig(**{**ONE_TUMBLER, "shapes": ("tumbler",)}), 5, grasp_cache)
    with GraspWorld(grasp_scene, hand_urdf(grasp_cache)) as world:
        hand, client = world.hand, world.client
        pose = np.eye(4)
        pose[:3, 3] = [0.5, 0.5, 0.5]
        hand.reset(pose, 0.08)
        first, second = hand.fingers
        pb.setJointMotorControl2(hand.body, second, pb.VELOCITY_CONTROL, force=0, physicsClientId=client)
        pb.setJointMotorControl2(
            hand.body, first, pb.POSITION_CONTROL, targetPosition=0.01, force=20, physicsClientId=client
        )
        for _ in range(240):
            pb.stepSimulation(physicsClientId=client)
        left, right = (pb.getJointState(hand.body, j, physicsClientId=client)[0] for j in hand.fingers)
        assert left == pytest.approx(0.01, abs=2e-3)
        assert right == pytest.approx(left, abs=2e-3)


def test_raw_depth_sees_the_glass_far_worse(grasp_cache):
    config = GraspSceneConfig(**{**ONE_TUMBLER, "shapes": ("tumbler",)})
    scene = build_scene(config, scene_seeds(0, 1)[0], grasp_cache).scene
    observation = observe(scene, np.random.default_rng(0), threads=1)
    on_glass = observation.mask
    assert (observation.gt_depth[on_glass] > 0).all()
    seen = np.abs(observation.raw_depth - observation.gt_depth)[on_glass] < 0.005
    assert seen.mean() < 0.6  # holes, see-through and noise: the sensor model's failure on glass
    args = (observation.K, observation.world_from_camera)
    strict = PlannerConfig(fallback=False)
    assert len(plan_grasps(observation.raw_depth, *args, strict).grasps) < len(
        plan_grasps(observation.gt_depth, *args, strict).grasps
    )
    # with the fallback the planner still commits to a guess on raw depth, scored below every full grasp
    raw, gt = plan_grasps(observation.raw_depth, *args), plan_grasps(observation.gt_depth, *args)
    assert raw.stats.get("fallback") == 1.0 and raw.grasps[0, 0] < 0 <= gt.grasps[0, 0]
    assert "fallback" not in gt.stats


def test_rollout_writes_an_attempt_log_that_gives_its_metrics(grasp_cache, tmp_path):
    rollout = GraspRollout(_benchmark(grasp_cache), tmp_path)
    summary = rollout.run(GroundTruthSource(), scene_indices=[0, 1], progress=False)
    assert summary["sr"] == 1.0 and summary["dr"] == 1.0 and summary["rounds"] == 2
    rows = read_log(tmp_path / "attempts.csv")
    assert len(rows) == summary["attempts"] == 2
    assert summarize(rows)["sr"] == summary["sr"]
    assert {r["method"] for r in rows} == {"ground_truth"} and rows[0]["reason"] == "success"
    assert all(len([k for k in row if k.startswith("grasp_")]) == 17 for row in rows)
    with open(tmp_path / "rounds.csv") as handle:
        assert [r["end"] for r in csv.DictReader(handle)] == ["cleared", "cleared"]
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["grasp"]["sr"] == 1.0
    # the ground truth's error on the grasped glass is nil: both attempts in the first bin
    assert [float(r["target_error"]) for r in rows] == [0.0, 0.0] and rows[0]["target"] > 0
    assert [b["attempts"] for b in metrics["by_target_error"]] == [2, 0, 0, 0, 0]
    assert (tmp_path / "strips" / "scene0000.png").stat().st_size > 0
    # a round ends when no grasp is found: without the fallback, the raw depth of a glass gives none here
    strict = GraspRollout(_benchmark(grasp_cache, planner={"fallback": False}))
    raw = strict.run_scene(0, RawSource())
    assert raw.info["end"] == "no_grasp" and raw.info["attempts"] == 0 and raw.info["removed"] == 0


def test_depth_sources_fail_clearly(tmp_path, monkeypatch):
    from transdiff.weights import WeightsError

    with pytest.raises(ValueError, match="unknown grasp depth method 'magic'.*ground_truth"):
        build_source("magic")
    with pytest.raises(FileNotFoundError, match="does not exist"):
        build_source("regression", checkpoint=str(tmp_path / "missing.ckpt"))
    with pytest.raises(FileNotFoundError, match="checkpoints.priors"):
        build_source("cleargrasp", priors_checkpoint=str(tmp_path / "missing.ckpt"))
    # without a checkpoint, the learned methods load the default weights ($TRANSDIFF_WEIGHTS): a folder with none
    monkeypatch.setenv("TRANSDIFF_WEIGHTS", str(tmp_path / "weights"))
    for method in ("transdiff", "regression", "cleargrasp"):
        with pytest.raises(WeightsError, match=f"{tmp_path / 'weights'}/weights.json: no weights index"):
            build_source(method)
    with pytest.raises(ValueError, match=r"benchmark\.planner: unknown key\(s\) \['frction'\]"):
        benchmark_config({"planner": {"frction": 0.5}})


def test_the_grasp_config_composes():
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        cfg = compose("grasp", overrides=["method=raw", "num_scenes=7", "paths.data_dir=/tmp/d"])
    config = benchmark_config(cfg.benchmark)
    assert config.num_scenes == 7 and config.cache_dir == "/tmp/d/synthetic-cpu/.cache"
    assert config.scene.shapes[0] == "tumbler" and config.planner.uncertainty_weight == 0
    GlobalHydra.instance().clear()


class _Oracle(DepthCompletionModel):
    """A depth model that 'learns' nothing and predicts the ground truth: stands in for a model in training."""

    def __init__(self):
        super().__init__()
        self.weight = torch.nn.Parameter(torch.zeros(()))

    def predict_depth(self, batch: dict) -> torch.Tensor:
        return batch["gt_depth"] + 0 * self.weight

    def training_step(self, batch, batch_idx):
        return (self.weight - 1) ** 2

    def validation_step(self, batch, batch_idx):
        return None

    def configure_optimizers(self):
        return torch.optim.SGD(self.parameters(), lr=0.1)


def test_the_rollout_callback_runs_a_scene_during_training(grasp_cache):
    callback = GraspRolloutCallback(
        every_n_epochs=1,
        num_scenes=1,
        benchmark={"num_scenes": 1, "cache_dir": str(grasp_cache), "threads": 1, "scene": dict(ONE_TUMBLER)},
    )
    data = DataLoader(TensorDataset(torch.zeros(2, 1)), batch_size=1)
    trainer = L.Trainer(
        max_epochs=1,
        limit_train_batches=1,
        limit_val_batches=1,
        num_sanity_val_steps=0,
        logger=False,
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        callbacks=[callback],
    )
    trainer.fit(as_lightning(_Oracle()), train_dataloaders=data, val_dataloaders=data)
    assert trainer.callback_metrics["grasp/sr"] == 1.0
    assert trainer.callback_metrics["grasp/dr"] == 1.0
    assert callback.last["attempts"] == 1


def _one_tumbler_cli(cache: Path) -> list[str]:
    """``transdiff-grasp`` overrides for one scene of one tumbler, one thread, the tests' V-HACD cache."""
    return [
        "num_scenes=1",
        "benchmark.threads=1",
        f"benchmark.cache_dir={cache}",
        "benchmark.scene.max_objects=1",
        "benchmark.scene.shapes=[tumbler]",
        "benchmark.scene.variants_per_shape=1",
    ]


def test_transdiff_grasp_entry_point(grasp_cache, tmp_path):
    run = tmp_path / "run"
    run_cli(
        "grasp",
        "method=ground_truth",
        *_one_tumbler_cli(grasp_cache),
        f"hydra.run.dir={run}",
        timeout=180,
    )
    metrics = json.loads((run / "metrics.json").read_text())
    assert metrics["method"] == "ground_truth" and metrics["grasp"]["sr"] == 1.0
    assert (run / "attempts.csv").is_file() and (run / "strips" / "scene0000.png").is_file()
    failed = run_cli("grasp", "method=nope", f"hydra.run.dir={tmp_path / 'bad'}", check=False)
    assert failed.returncode != 0 and "unknown grasp depth method 'nope'" in failed.stderr


def test_the_uncertainty_aware_score_avoids_uncertain_contacts(grasp_cache):
    config = GraspSceneConfig(min_objects=3, max_objects=3, shapes=("tumbler",), variants_per_shape=1)
    scene = build_scene(config, scene_seeds(7, 3)[1], grasp_cache).scene
    observation = observe(scene, np.random.default_rng(0), threads=1)
    args = (observation.gt_depth, observation.K, observation.world_from_camera)
    blind = plan_grasps(*args, PlannerConfig(max_grasps=5), segmentation=observation.instance)
    favourite = int(blind.grasps[0, 16])
    uncertainty = np.where(observation.instance == favourite, 0.05, 0.001).astype(np.float32)
    aware = plan_grasps(
        *args,
        PlannerConfig(uncertainty_weight=20.0),
        uncertainty=uncertainty,
        segmentation=observation.instance,
    )
    assert int(aware.grasps[0, 16]) != favourite
    strict = plan_grasps(
        *args,
        PlannerConfig(max_contact_uncertainty=0.01),
        uncertainty=uncertainty,
        segmentation=observation.instance,
    )
    assert favourite not in strict.grasps[:, 16] and strict.stats["rejected_uncertainty"] > 0


def test_a_transdiff_checkpoint_runs_through_the_grasp_benchmark(grasp_cache, stage_runs, tmp_path):
    """The toy TransDiff (64x80) on a scene rendered at its size, sensor depth kept off its predicted glass: the
    round is logged and pictured (the toy model's depth is not meant to be grasped)."""
    run = tmp_path / "run"
    run_cli(
        "grasp",
        "method=transdiff",
        *_one_tumbler_cli(grasp_cache),
        "benchmark.spp=4",
        "benchmark.scene.width=80",
        "benchmark.scene.height=64",
        f"checkpoints.priors={stage_runs['checkpoints']['priors']}",
        f"sources.transdiff.checkpoint={stage_runs['checkpoints']['transdiff']}",
        "sources.transdiff.num_inference_steps=2",
        "sources.transdiff.num_samples=2",
        f"hydra.run.dir={run}",
        timeout=300,
    )
    metrics = json.loads((run / "metrics.json").read_text())
    assert metrics["method"] == "transdiff" and metrics["grasp"]["rounds"] == 1
    (round_,) = csv.DictReader((run / "rounds.csv").open())
    attempts = list(csv.DictReader((run / "attempts.csv").open()))
    # the round's summary is its attempts' sum, and its end follows from them
    assert round_["method"] == "transdiff" and int(round_["attempts"]) == len(attempts)
    removed = sum(int(a["removed"]) for a in attempts)
    assert int(round_["removed"]) == removed <= int(round_["objects"])
    assert (round_["end"] == "cleared") == (removed == int(round_["objects"]))
    if round_["end"] == "failures":
        assert [int(a["success"]) for a in attempts[-2:]] == [0, 0]
    successes = sum(int(a["success"]) for a in attempts)
    assert metrics["grasp"]["successes"] == successes and metrics["grasp"]["attempts"] == len(attempts)
    assert (run / "strips" / "scene0000.png").is_file()
