"""TransDiff's stages through the entry points: priors -> autoencoder -> refined-depth cache -> diffusion -> eval."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from conftest import run_cli, toy_data_args
from transdiff.data.cleargrasp import ClearGrasp
from transdiff.io import safe_name
from transdiff.models.checkpoint import model_from_checkpoint


def test_the_diffusion_stage_trains_tests_and_reports_uncertainty(stage_runs):
    metrics = json.loads((stage_runs["transdiff"] / "metrics.json").read_text())
    assert metrics["model_config"]["conditioning"] == "refined"
    assert metrics["model_config"]["autoencoder_checkpoint"] == stage_runs["checkpoints"]["autoencoder"]
    overall = metrics["test"]["transparent"]["overall"]
    assert np.isfinite(overall["rmse"]) and overall["num_images"] == 4
    uncertainty = metrics["test_uncertainty"]["overall"]
    assert uncertainty["num_images"] == 4 and uncertainty["ause_rmse_random"] > 0
    checkpoint = torch.load(stage_runs["checkpoints"]["transdiff"], map_location="cpu", weights_only=False)
    assert checkpoint["transdiff"]["stage"] == "transdiff"
    assert not any(
        key.startswith("refiner.") for key in checkpoint["state_dict"]
    )  # the priors live elsewhere
    assert any(key.startswith("codec.") for key in checkpoint["state_dict"])  # the frozen codec travels along


def test_eval_reproduces_the_training_test_and_takes_fewer_steps(stage_runs, toy_root, tmp_path):
    trained = json.loads((stage_runs["transdiff"] / "metrics.json").read_text())
    checkpoint = stage_runs["checkpoints"]["transdiff"]
    run_cli(
        "evaluate", f"ckpt_path={checkpoint}", *toy_data_args(toy_root), f"hydra.run.dir={tmp_path / 'same'}"
    )
    same = json.loads((tmp_path / "same" / "metrics.json").read_text())
    # sampling is seeded: the same checkpoint gives the same depth. Not to the bit: where the training ran the
    # fixture frames through the global optimization at every validation (callbacks.fixture_frames), its test
    # differed from a fresh process's by 1e-4 (relative; 0 without them, the model's state unchanged by them)
    expected = trained["test"]["transparent"]["overall"]["rmse"]
    assert same["test"]["transparent"]["overall"]["rmse"] == pytest.approx(expected, rel=1e-3)
    run_cli(
        "evaluate",
        f"ckpt_path={checkpoint}",
        *toy_data_args(toy_root),
        "++model_overrides.num_inference_steps=2",
        "++model_overrides.num_samples=1",
        "save_predictions=true",
        f"hydra.run.dir={tmp_path / 'two'}",
    )
    two = json.loads((tmp_path / "two" / "metrics.json").read_text())
    assert two["model_config"]["num_inference_steps"] == 2
    # one chain: no spread between chains, but the refined depth's own uncertainty is still ranked
    assert two["test_uncertainty"]["overall"]["num_images"] > 0
    # what it saved is the 2-step, 1-chain depth of the checkpoint: the same first batch, predicted here
    model = model_from_checkpoint(checkpoint).eval()
    reader = ClearGrasp(toy_root, "test", (64, 80))
    batch = torch.utils.data.default_collate([reader[i] for i in range(3)])  # data.eval_batch_size=3
    with torch.no_grad():
        expected = model.predict(batch, num_inference_steps=2, num_samples=1)["depth"][:, 0].numpy()
        twenty = model.predict(batch, num_inference_steps=20, num_samples=1)["depth"][:, 0].numpy()
    for i, sample_id in enumerate(batch["sample_id"]):
        saved = np.load(tmp_path / "two" / "predictions" / f"{safe_name(sample_id)}.npy")
        np.testing.assert_allclose(saved, expected[i], atol=1e-6)
    # the steps matter (the toy decoder leans on the refined depth: tens of microns), more than the check above
    assert np.abs(expected - twenty).max() > 1e-5


def test_a_cache_made_by_other_priors_is_refused(stage_runs, toy_root, tmp_path):
    result = run_cli(
        "train",
        "experiment=transdiff",
        *toy_data_args(toy_root),
        *stage_runs["links"],
        f"data.refined_cache={stage_runs['refined']}",
        "model.refiner.oracle=true",
        "model.refiner.priors_checkpoint=null",
        "debug=fdr",
        f"hydra.run.dir={tmp_path}",
        check=False,
    )
    assert result.returncode != 0
    assert "cache was made with other priors" in result.stderr


def test_without_an_autoencoder_checkpoint_training_says_what_to_do(toy_root, tmp_path):
    result = run_cli(
        "train",
        "experiment=transdiff",
        *toy_data_args(toy_root),
        "model.refiner.oracle=true",
        "model.refiner.priors_checkpoint=null",
        "data.refined_cache=null",
        "debug=fdr",
        f"hydra.run.dir={tmp_path}",
        check=False,
    )
    assert result.returncode != 0
    assert "checkpoints.autoencoder=" in result.stderr


def test_pipeline_on_the_cleargrasp_fixture_sample(stage_runs, fixtures_dir):
    """The trained toy pipeline on ClearGrasp's real files: learned priors, global optimization, diffusion."""
    from transdiff.pipeline import TransDiffPipeline

    pipeline = TransDiffPipeline.from_checkpoint(
        stage_runs["checkpoints"]["transdiff"], priors_checkpoint=stage_runs["checkpoints"]["priors"]
    )
    dataset = ClearGrasp(root=fixtures_dir / "cleargrasp", split="test", image_size=(240, 320))
    sample = dataset[0]
    batch = {k: v[None] if isinstance(v, torch.Tensor) else [v] for k, v in sample.items()}
    out = pipeline.run_batch(batch)
    assert out["depth"].shape == out["uncertainty"].shape == out["refined_depth"].shape == (1, 1, 240, 320)
    assert out["mask_prob"].shape == (1, 1, 240, 320) and out["normals"].shape == (1, 3, 240, 320)
    assert torch.isfinite(out["depth"]).all() and float(out["depth"].min()) >= 0
    # outside the glass the global optimization keeps the sensor's depth
    raw = batch["raw_depth"]
    keep = (raw > 0) & (out["mask_prob"] < 0.5)
    keep &= torch.nn.functional.max_pool2d((out["mask_prob"] >= 0.5).float(), 7, 1, 3) == 0
    assert torch.allclose(out["refined_depth"][keep], raw[keep], atol=0.02)
