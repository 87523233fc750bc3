"""One pipeline, installable: with the shipped weights' recommended settings, ``transdiff-eval``, the grasp
benchmark's depth source, ``transdiff-infer`` and the Python call give the same depth on one frame; a built wheel,
installed without the checkout, runs its entry points from another folder on the weights it carries."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from conftest import REPO, run_cli
from transdiff.data.cleargrasp import ClearGrasp
from transdiff.data.toy import ToySceneConfig, write_toy_cleargrasp
from transdiff.grasp.observe import Observation
from transdiff.grasp.sources import build_source
from transdiff.io import safe_name
from transdiff.pipeline import TransDiffPipeline
from transdiff.weights import INDEX_FILE, SHIPPED_WEIGHTS, WEIGHTS_ENV, read_index

pytestmark = pytest.mark.skipif(
    not (SHIPPED_WEIGHTS / INDEX_FILE).is_file(), reason=f"no shipped weights in {SHIPPED_WEIGHTS}"
)
#: metres: the paths run in other processes, whose thread counts may differ
SAME_DEPTH = 1e-4


@pytest.fixture(scope="module")
def frame(tmp_path_factory) -> dict:
    """One toy frame at the weights' own 320x240 (nothing resized on any path), as the test split of a set in
    ClearGrasp's layout and as the files a user hands ``transdiff-infer``."""
    root = tmp_path_factory.mktemp("one-frame")
    write_toy_cleargrasp(root, {"test": 1}, seed=3, config=ToySceneConfig(320, 240))
    sample = ClearGrasp(root, "test", (240, 320))[0]
    rgb = np.round(sample["rgb"].permute(1, 2, 0).numpy() * 255).astype(np.uint8)
    depth, K = sample["raw_depth"][0].numpy(), sample["K"].numpy()
    Image.fromarray(rgb).save(root / "rgb.png")
    np.save(root / "depth.npy", depth)
    intrinsics = [
        f"--{k}={v!r}"
        for k, v in zip(("fx", "fy", "cx", "cy"), map(float, K[[0, 1, 0, 1], [0, 1, 2, 2]]), strict=True)
    ]
    files = ["--rgb", str(root / "rgb.png"), "--depth", str(root / "depth.npy"), *intrinsics]
    return {"root": root, "sample": sample, "rgb": rgb, "depth": depth, "K": K, "files": files}


def test_eval_grasp_infer_and_the_call_give_the_same_depth(frame, tmp_path):
    pipeline = TransDiffPipeline.from_pretrained()
    recommended = read_index(SHIPPED_WEIGHTS)["pipeline"]
    assert recommended["keep_raw_outside_mask"] and recommended["glass_median_px"] == 5
    assert recommended["keep_raw_margin_px"] == 20
    assert pipeline.settings.glass_median_px == 5 and pipeline.settings.keep_raw_outside_mask
    assert pipeline.settings.keep_raw_margin_px == 20
    called = pipeline(frame["rgb"], frame["depth"], frame["K"])["depth"]

    run_cli(
        "evaluate", f"weights={SHIPPED_WEIGHTS}", "data=cleargrasp", f"data.root={frame['root']}",
        "data.num_workers=0", "save_predictions=true", f"hydra.run.dir={tmp_path / 'eval'}",
    )  # fmt: skip
    sample = frame["sample"]
    evaluated = np.load(tmp_path / "eval" / "predictions" / f"{safe_name(sample['sample_id'])}.npy")
    metrics = json.loads((tmp_path / "eval" / "metrics.json").read_text())
    assert metrics["pipeline"] == {**recommended, "num_inference_steps": 2, "num_samples": 1, "eta": 0.0}

    observation = Observation(
        rgb=frame["rgb"].astype(np.float32) / 255, raw_depth=frame["depth"], gt_depth=sample["gt_depth"][0].numpy(),
        instance=np.zeros(frame["depth"].shape, np.int32), mask=sample["mask"][0].numpy(),
        normals=sample["normals"].permute(1, 2, 0).numpy(), boundaries=sample["boundaries"][0].numpy(), K=frame["K"],
        world_from_camera=np.eye(4), rendered=True,
    )  # fmt: skip
    grasped = build_source("transdiff")(observation).depth

    run_cli("infer", *frame["files"], "--out", str(tmp_path / "infer"))
    inferred = np.load(tmp_path / "infer" / "depth.npy")

    for name, depth in {"eval": evaluated, "grasp": grasped, "infer": inferred}.items():
        assert np.abs(depth - called).max() < SAME_DEPTH, name
    # the recommended settings did run: off the glass the sensor's own depth is kept, to the bit
    assert (called == frame["depth"]).mean() > 0.5


def test_a_departing_setting_is_recorded_with_the_evaluation(frame, tmp_path):
    run_cli(
        "evaluate", f"weights={SHIPPED_WEIGHTS}", "data=cleargrasp", f"data.root={frame['root']}",
        "data.num_workers=0", "++pipeline.glass_median_px=0", "++pipeline.num_samples=1",
        f"hydra.run.dir={tmp_path}",
    )  # fmt: skip
    settings = json.loads((tmp_path / "metrics.json").read_text())["pipeline"]
    assert (
        settings["glass_median_px"] == 0
        and settings["num_samples"] == 1
        and settings["keep_raw_outside_mask"]
    )


def test_save_pretrained_round_trips_the_model_and_its_settings(tmp_path):
    pipeline = TransDiffPipeline.from_pretrained(num_inference_steps=1, num_samples=1, glass_median_px=3)
    folder = pipeline.save_pretrained(tmp_path / "mine")
    loaded = TransDiffPipeline.from_pretrained(folder)
    assert loaded.settings == pipeline.settings
    rgb, depth, K = (np.load(SHIPPED_WEIGHTS / "reference.npz")[k] for k in ("rgb", "raw_depth", "K"))
    assert np.array_equal(loaded(rgb, depth, K)["depth"], pipeline(rgb, depth, K)["depth"])


def test_the_scheduler_is_the_pipelines_and_can_be_swapped():
    from diffusers import DDIMScheduler, DPMSolverMultistepScheduler

    pipeline = TransDiffPipeline.from_pretrained(
        num_samples=1, keep_raw_outside_mask=False, glass_median_px=0
    )
    assert (
        isinstance(pipeline.scheduler, DDIMScheduler)
        and pipeline.scheduler is not pipeline.model.sampling_scheduler
    )
    rgb, depth, K = (np.load(SHIPPED_WEIGHTS / "reference.npz")[k] for k in ("rgb", "raw_depth", "K"))
    ddim = pipeline(rgb, depth, K, num_inference_steps=2)
    pipeline.scheduler = DPMSolverMultistepScheduler.from_config(pipeline.scheduler.config)
    solver = pipeline(rgb, depth, K, num_inference_steps=2)
    # another solver of the same chain: another depth, of the same frame
    assert not np.array_equal(solver["depth"], ddim["depth"])
    assert np.median(np.abs(solver["depth"] - ddim["depth"])) < 0.05
    generator = torch.Generator().manual_seed(1)
    assert np.isfinite(pipeline(rgb, depth, K, num_inference_steps=2, generator=generator)["depth"]).all()


def test_eta_makes_the_chains_stochastic_and_is_refused_below_zero():
    """DDIM's eta reaches the chains from the pipeline's settings: at 1 a seeded call repeats itself and another
    seed gives another depth; at 0 the chains differ by their starting noise only."""
    rgb, depth, K = (np.load(SHIPPED_WEIGHTS / "reference.npz")[k] for k in ("rgb", "raw_depth", "K"))

    def run(eta, seed):
        pipeline = TransDiffPipeline.from_pretrained(
            num_samples=1, num_inference_steps=5, eta=eta, keep_raw_outside_mask=False, glass_median_px=0
        )
        return pipeline(rgb, depth, K, generator=torch.Generator().manual_seed(seed))["depth"]

    stochastic = run(1.0, 0)
    assert np.array_equal(stochastic, run(1.0, 0))
    assert not np.array_equal(stochastic, run(1.0, 1))
    assert not np.array_equal(stochastic, run(0.0, 0))
    assert np.median(np.abs(stochastic - run(0.0, 0))) < 0.05
    with pytest.raises(ValueError, match="eta must be >= 0"):
        TransDiffPipeline.from_pretrained(eta=-0.1)


def test_the_python_call_refuses_nan_depth_as_the_cli_does():
    pipeline = TransDiffPipeline.from_pretrained(num_samples=1)
    depth = np.ones((48, 64), np.float32)
    depth[3, 4] = np.nan
    with pytest.raises(ValueError, match="1 NaN/inf .* mark missing depth with 0"):
        pipeline(np.zeros((48, 64, 3), np.uint8), depth, np.eye(3))


def test_the_default_weights_follow_the_environment(tmp_path, monkeypatch):
    monkeypatch.setenv(WEIGHTS_ENV, str(tmp_path))
    with pytest.raises(ValueError, match=f"{tmp_path}/weights.json: no weights index.*{WEIGHTS_ENV}"):
        TransDiffPipeline.from_pretrained()


def _run(command: list, cwd: Path, env: dict) -> subprocess.CompletedProcess:
    result = subprocess.run(command, cwd=cwd, env=env, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, f"{command} failed:\n{result.stdout[-2000:]}\n{result.stderr[-4000:]}"
    return result


def test_a_wheel_runs_from_outside_the_checkout(frame, tmp_path):
    """Not editable: the wheel's files only (its configs and weights as package data), from another folder."""
    wheels, site, elsewhere = tmp_path / "wheels", tmp_path / "site", tmp_path / "elsewhere"
    elsewhere.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PROJECT_ROOT", WEIGHTS_ENV)}
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "-q"]
    _run([*pip, "wheel", "--no-deps", "--no-build-isolation", "-w", str(wheels), str(REPO)], elsewhere, env)
    (wheel,) = wheels.glob("transdiff-*.whl")
    _run([*pip, "install", "--no-deps", "--target", str(site), str(wheel)], elsewhere, env)
    # the dependencies from this environment, the package from the wheel alone
    env |= {"PYTHONPATH": str(site)}
    located = _run([sys.executable, "-c", "import transdiff; print(transdiff.__file__)"], elsewhere, env)
    assert located.stdout.strip() == str(site / "transdiff" / "__init__.py")

    help_text = _run([str(site / "bin" / "transdiff-eval"), "--help"], elsewhere, env).stdout
    assert "weights" in help_text and "Powered by Hydra" in help_text
    _run([str(site / "bin" / "transdiff-infer"), *frame["files"], "--out", "completed"], elsewhere, env)
    record = json.loads((elsewhere / "completed" / "frame.json").read_text())
    assert record["weights"] == str(site / "transdiff" / "pretrained" / "cpu")
    depth = np.load(elsewhere / "completed" / "depth.npy")
    assert depth.shape == (240, 320) and np.isfinite(depth).all() and (depth > 0).mean() > 0.99
