"""The entry points as a user runs them: train, evaluate, sweep, crash and resume, DDP on CPU."""

from __future__ import annotations

import csv
import json
import subprocess
from pathlib import Path

import numpy as np
import OpenEXR
import pytest
import torch

from conftest import REPO, TINY_TRANSDIFF, build_once, run_cli, toy_data_args
from transdiff.data.toy import ToySceneConfig, write_toy_cleargrasp

SWEEPS = REPO / "sweeps"


def small_regression() -> list[str]:
    return ["model=regression", "model.net.widths=[8,16]"]


def read_metrics(run: Path) -> dict:
    return json.loads((run / "metrics.json").read_text())


def csv_rows(path: Path) -> list[dict]:
    with open(path) as handle:
        return list(csv.DictReader(handle))


@pytest.mark.parametrize("model", ["raw", "regression"])
def test_fast_dev_run_of_each_model(model, toy_root, tmp_path):
    overrides = small_regression() if model == "regression" else ["model=raw"]
    run_cli("train", *overrides, *toy_data_args(toy_root), "debug=fdr", f"hydra.run.dir={tmp_path}")
    metrics = read_metrics(tmp_path)
    assert np.isfinite(metrics["test"]["transparent"]["overall"]["rmse"])
    assert metrics["model"].endswith({"raw": "RawDepth", "regression": "DepthRegression"}[model])


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory) -> Path:
    """The README's `make train ARGS='experiment=smoke'`, writing its toy set into a fresh folder."""

    def train(base: Path) -> Path:
        run_cli("train", "experiment=smoke", f"data.root={base / 'toy'}", f"hydra.run.dir={base / 'run'}")
        return base / "run"

    return build_once(tmp_path_factory, "smoke", train)


def test_smoke_experiment_trains_and_beats_the_sensor(smoke_run):
    from transdiff.data.cleargrasp import ClearGrasp
    from transdiff.metrics.depth import DepthMetrics

    rows = csv_rows(smoke_run / "csv" / "version_0" / "metrics.csv")
    assert len([r for r in rows if r.get("train/loss")]) >= 8
    assert len([r for r in rows if r.get("val/rmse")]) == 4
    metrics = read_metrics(smoke_run)
    assert metrics["global_step"] == 32  # 4 epochs x 8 batches of the 32 training scenes
    assert Path(metrics["best_checkpoint"]).is_file()
    assert (smoke_run / "checkpoints" / "last.ckpt").is_file()
    assert sorted(p.name for p in (smoke_run / "panels").glob("*.png")) == [
        "test_epoch004.png",
        "val_epoch000.png",
        "val_epoch002.png",
    ]
    overall = metrics["test"]["transparent"]["overall"]
    assert overall["num_images"] == 8
    assert metrics["test"]["transparent"]["per_subset"]["real-test/toy"]["rmse"] == overall["rmse"]
    # the raw sensor depth on the same frames, measured here
    dataset = ClearGrasp(metrics["data_root"], "test", image_size=(120, 160))
    batch = torch.utils.data.default_collate([dataset[i] for i in range(len(dataset))])
    raw = DepthMetrics()
    raw.update(batch["raw_depth"], batch["gt_depth"], batch["mask"], batch["index"])
    assert overall["rmse"] < 0.5 * raw.compute()["transparent"]["overall"]["rmse"]


def test_overfitting_two_batches_drives_the_loss_down(toy_root, tmp_path):
    run_cli(
        "train",
        *small_regression(),
        *toy_data_args(toy_root),
        "debug=overfit",
        "trainer.max_epochs=40",
        "model.optimizer.lr=3e-3",
        "trainer.log_every_n_steps=1",
        "callbacks=minimal",
        "logger=csv",
        "test=false",
        f"hydra.run.dir={tmp_path}",
    )
    losses = [
        float(r["train/loss"])
        for r in csv_rows(tmp_path / "csv" / "version_0" / "metrics.csv")
        if r.get("train/loss")
    ]
    assert len(losses) == 80
    assert np.mean(losses[-4:]) < 0.5 * np.mean(losses[:4])


def test_eval_of_a_trained_checkpoint_matches_its_training_test(smoke_run, tmp_path):
    metrics = read_metrics(smoke_run)
    run_cli(
        "evaluate",
        f"ckpt_path={metrics['best_checkpoint']}",
        "data=toy",
        f"data.root={Path(metrics['data_root'])}",
        "data.prepare=null",
        f"hydra.run.dir={tmp_path}",
    )
    evaluated = read_metrics(tmp_path)["test"]["transparent"]["overall"]
    assert evaluated["rmse"] == pytest.approx(metrics["test"]["transparent"]["overall"]["rmse"], rel=1e-5)


def test_eval_overrides_of_the_checkpoints_model_config_reach_metrics_json(smoke_run, tmp_path):
    from transdiff.models.checkpoint import CheckpointError, model_from_checkpoint

    trained = read_metrics(smoke_run)
    assert trained["model_config"]["_target_"] == "transdiff.models.regression.DepthRegression"
    assert trained["model_config"]["max_depth"] == 3.0
    assert trained["model_config"]["net"]["widths"] == [16, 32, 64]
    evaluate = [
        f"ckpt_path={trained['best_checkpoint']}",
        "data=toy",
        f"data.root={Path(trained['data_root'])}",
        "data.prepare=null",
    ]
    run_cli("evaluate", *evaluate, "++model_overrides.max_depth=2.5", f"hydra.run.dir={tmp_path / 'a'}")
    evaluated = read_metrics(tmp_path / "a")
    assert evaluated["model_config"] == trained["model_config"] | {"max_depth": 2.5}
    # max_depth scales the network's input and its correction: another model, other numbers
    rmse = evaluated["test"]["transparent"]["overall"]["rmse"]
    assert rmse != pytest.approx(trained["test"]["transparent"]["overall"]["rmse"], rel=1e-5)

    bogus = run_cli(
        "evaluate",
        *evaluate,
        "++model_overrides.max_dpeth=2.5",
        f"hydra.run.dir={tmp_path / 'b'}",
        check=False,
    )
    assert bogus.returncode != 0
    assert "model_overrides key 'max_dpeth' is not in the stored model config" in bogus.stderr
    assert "valid keys there: _target_, base, loss, max_depth, net, optimizer, scheduler" in bogus.stderr
    assert not (tmp_path / "b" / "metrics.json").exists()
    with pytest.raises(CheckpointError, match=r"'net\.depth' .* valid keys there: .*widths"):
        model_from_checkpoint(trained["best_checkpoint"], overrides={"net": {"depth": 3}})


def _read_exr_channel(path: Path) -> np.ndarray:
    with OpenEXR.File(str(path)) as exr:
        pixels = next(iter(exr.channels().values())).pixels
    return np.nan_to_num(np.asarray(pixels, np.float32)[..., 0], nan=0.0)


def _nearest(image: np.ndarray, height: int, width: int) -> np.ndarray:
    rows = np.floor((np.arange(height) + 0.5) * image.shape[0] / height).astype(int)
    columns = np.floor((np.arange(width) + 0.5) * image.shape[1] / width).astype(int)
    return image[rows][:, columns]


def test_eval_raw_on_the_cleargrasp_fixture_agrees_with_an_independent_recomputation(fixtures_dir, tmp_path):
    import cv2

    run_cli(
        "evaluate",
        "model=raw",
        "data=cleargrasp",
        f"data.root={fixtures_dir / 'cleargrasp'}",
        "save_predictions=true",
        f"hydra.run.dir={tmp_path}",
    )
    metrics = read_metrics(tmp_path)
    index = csv_rows(tmp_path / "predictions" / "index.csv")
    assert sorted(r["subset"] for r in index) == ["real-val/d435", "synthetic-val/square-plastic-bottle-val"]
    per_image = []
    for row in index:
        prediction = np.load(tmp_path / "predictions" / row["file"])
        assert prediction.dtype == np.float32 and prediction.shape == (240, 320)
        folder = fixtures_dir / "cleargrasp" / row["subset"]
        stem = row["sample_id"].rsplit("/", 1)[-1]
        if row["subset"].startswith("real"):
            gt = _read_exr_channel(folder / f"{stem}-opaque-depth-img.exr")
            raw = _read_exr_channel(folder / f"{stem}-transparent-depth-img.exr")
            mask = cv2.imread(str(folder / f"{stem}-mask.png"), cv2.IMREAD_UNCHANGED) > 0
        else:
            gt = _read_exr_channel(folder / "depth-imgs-rectified" / f"{stem}-depth-rectified.exr")
            mask = (
                cv2.imread(
                    str(folder / "segmentation-masks" / f"{stem}-segmentation-mask.png"), cv2.IMREAD_UNCHANGED
                )
                > 0
            )
            raw = np.where(mask, 0, gt)
        gt, raw, mask = (_nearest(a, 240, 320) for a in (gt, raw, mask))
        np.testing.assert_allclose(prediction, raw, atol=1e-6)  # the raw baseline returns the sensor depth
        valid = mask & (gt > 0)
        p, g = prediction[valid].astype(np.float64), gt[valid].astype(np.float64)
        with np.errstate(divide="ignore"):
            ratio = np.maximum(p / g, g / p)
        values = {
            "rmse": np.sqrt(np.mean((p - g) ** 2)),
            "rel": np.mean(np.abs(p - g) / g),
            "mae": np.mean(np.abs(p - g)),
            "delta1.05": 100 * np.mean(ratio < 1.05),
            "delta1.10": 100 * np.mean(ratio < 1.10),
            "delta1.25": 100 * np.mean(ratio < 1.25),
        }
        per_image.append(values)
        reported = metrics["test"]["transparent"]["per_subset"][row["subset"]]
        for name, value in values.items():
            assert reported[name] == pytest.approx(value, rel=1e-5, abs=1e-9), (row["subset"], name)
    overall = metrics["test"]["transparent"]["overall"]
    for name in per_image[0]:
        assert overall[name] == pytest.approx(np.mean([v[name] for v in per_image]), rel=1e-5)
    assert overall["num_images"] == 2
    assert list((tmp_path / "panels").glob("test_*.png"))


#: each sweep of sweeps/ and the number of jobs its grid makes
SWEEP_JOBS = {
    "baselines": 5,
    "regression_lr": 4,
    "inference_steps": 4,
    "inference_steps_direct": 5,
    "conditioning": 2,
}


def test_every_sweep_states_its_job_count():
    assert set(SWEEP_JOBS) == {p.stem for p in SWEEPS.glob("*.yaml")}, (
        "give each new sweep its job count here"
    )


@pytest.mark.parametrize("sweep", sorted(SWEEP_JOBS))
def test_each_sweep_runs_with_fast_dev_run(sweep, toy_root, stage_runs, tmp_path):
    """Train sweeps with fast_dev_run; the eval sweep on the toy TransDiff checkpoint."""
    evaluates = "- /eval" in (SWEEPS / f"{sweep}.yaml").read_text()
    specific = {
        "regression_lr": ["model.net.widths=[8,16]"],
        "inference_steps": [*TINY_TRANSDIFF, "model.num_samples=1"],
        "inference_steps_direct": [
            f"ckpt_path={stage_runs['checkpoints']['transdiff']}",
            "++model_overrides.num_samples=1",
        ],
        "conditioning": [*TINY_TRANSDIFF, "model.num_samples=1", "model.num_inference_steps=2"],
    }.get(sweep, [])
    run_cli(
        "evaluate" if evaluates else "train",
        "--config-dir",
        str(SWEEPS),
        "--config-name",
        sweep,
        "++trainer.fast_dev_run=true",
        *specific,
        *stage_runs["links"],
        *toy_data_args(toy_root),
        "logger=none",
        "callbacks=minimal",
        f"hydra.sweep.dir={tmp_path}",
    )
    results = sorted(tmp_path.glob("*/metrics.json"))
    assert len(results) == SWEEP_JOBS[sweep]
    for path in results:
        assert np.isfinite(json.loads(path.read_text())["test"]["transparent"]["overall"]["rmse"])
    if sweep == "inference_steps_direct":
        steps = sorted(json.loads(p.read_text())["model_config"]["num_inference_steps"] for p in results)
        assert steps == [2, 5, 10, 15, 20]


def _checkpoint_step(path: Path) -> int:
    return torch.load(path, map_location="cpu", weights_only=False)["global_step"]


def test_a_killed_run_resumes_to_its_planned_step(toy_root, tmp_path):
    run = tmp_path / "run"
    args = [
        *small_regression(),
        *toy_data_args(toy_root),
        "trainer.max_steps=10",
        "trainer.max_epochs=-1",
        "logger=many",
    ]
    killed = run_cli("train", *args, "debug=crash", f"hydra.run.dir={run}", check=False)
    assert killed.returncode == -9, killed.stderr[-2000:]  # SIGKILLed at step 6: no cleanup ran
    assert not (run / "metrics.json").exists()
    stopped_at = _checkpoint_step(run / "checkpoints" / "last.ckpt")
    assert 0 < stopped_at <= 6
    identifier = (run / "run_id").read_text().strip()

    resumed = subprocess.run(
        ["make", "--no-print-directory", "resume", f"RUN={run}", "ARGS=~callbacks.kill"],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert resumed.returncode == 0, resumed.stderr[-4000:]
    metrics = read_metrics(run)
    assert metrics["global_step"] == 10
    assert (run / "run_id").read_text().strip() == identifier == metrics["run_id"]
    # each attempt has its own CSV log; the second continues from the checkpoint's step
    first = csv_rows(run / "csv" / "version_0" / "metrics.csv")
    second = csv_rows(run / "csv" / "version_1" / "metrics.csv")
    steps = [int(r["step"]) for r in second if r.get("train/loss")]
    assert steps and min(steps) >= stopped_at and max(int(r["step"]) for r in first) <= 6
    # the same wandb run continues: both attempts write to the run with this id
    assert len(list((run / "wandb").glob(f"offline-run-*-{identifier}"))) == 2


def test_ddp_on_two_cpu_processes_trains_and_measures_like_one_process(tmp_path):
    from transdiff.data.cleargrasp import ClearGrasp
    from transdiff.metrics.depth import DepthMetrics
    from transdiff.models.checkpoint import model_from_checkpoint

    # 3 test frames on 2 processes: the distributed sampler pads one process with a repeated frame
    root = write_toy_cleargrasp(
        tmp_path / "toy", {"train": 8, "val": 2, "test": 3}, seed=3, config=ToySceneConfig(80, 64)
    )
    run = tmp_path / "run"
    run_cli(
        "train",
        *small_regression(),
        *toy_data_args(root, batch_size=2),
        "data.eval_batch_size=1",
        "trainer=ddp_cpu",
        "trainer.max_steps=3",
        "logger=none",
        f"hydra.run.dir={run}",
    )
    metrics = read_metrics(run)
    assert metrics["global_step"] == 3
    model = model_from_checkpoint(metrics["best_checkpoint"]).eval()
    dataset = ClearGrasp(root, "test", image_size=(64, 80))
    reference = DepthMetrics()
    with torch.no_grad():
        for i in range(len(dataset)):
            batch = torch.utils.data.default_collate([dataset[i]])
            reference.update(model.predict_depth(batch), batch["gt_depth"], batch["mask"], batch["index"])
    expected = reference.compute()["transparent"]["overall"]
    reported = metrics["test"]["transparent"]["overall"]
    assert reported["num_images"] == 3
    for name in ("rmse", "rel", "mae", "delta1.05", "delta1.25"):
        assert reported[name] == pytest.approx(expected[name], rel=1e-5), name


def test_bad_input_reaches_the_user_as_a_clear_error(tmp_path):
    missing = run_cli(
        "evaluate",
        "model=raw",
        f"data.root={tmp_path / 'nowhere'}",
        f"hydra.run.dir={tmp_path / 'a'}",
        check=False,
    )
    assert missing.returncode != 0 and "data root does not exist" in missing.stderr
    untrained = run_cli("evaluate", "model=regression", f"hydra.run.dir={tmp_path / 'b'}", check=False)
    assert untrained.returncode != 0 and "pass ckpt_path=" in untrained.stderr
    overridden = run_cli(
        "evaluate",
        "model=raw",
        "++model_overrides.max_depth=2",
        f"hydra.run.dir={tmp_path / 'c'}",
        check=False,
    )
    assert overridden.returncode != 0
    assert "model_overrides edit a checkpoint's or weights folder's stored model config" in overridden.stderr
    assert not any((tmp_path / run / "metrics.json").exists() for run in "abc")


def test_corrupt_wrong_and_missing_checkpoints(smoke_run, tmp_path):
    from transdiff.models.checkpoint import CheckpointError, load_checkpoint, model_from_checkpoint

    good = Path(read_metrics(smoke_run)["best_checkpoint"])
    truncated = tmp_path / "truncated.ckpt"
    truncated.write_bytes(good.read_bytes()[:5000])
    with pytest.raises(CheckpointError, match="corrupt or truncated"):
        load_checkpoint(truncated)
    with pytest.raises(CheckpointError, match="does not exist"):
        load_checkpoint(tmp_path / "none.ckpt")
    with pytest.raises(CheckpointError, match="is a 'regression' checkpoint, expected a 'priors' one"):
        model_from_checkpoint(good, expected_stage="priors")
    foreign = tmp_path / "foreign.ckpt"
    torch.save({"state_dict": {}}, foreign)
    with pytest.raises(CheckpointError, match="holds no TransDiff model config"):
        model_from_checkpoint(foreign)
