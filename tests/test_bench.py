"""``make bench``: the stage timer sees every stage of a prediction without changing it, and the bench script
writes a complete report from the toy checkpoints."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest
import torch
from torch.utils.data import default_collate

from conftest import REPO, run_cli, toy_data_args
from test_grasp_sim import ONE_TUMBLER, _benchmark
from transdiff.data.cleargrasp import ClearGrasp
from transdiff.grasp.rollout import GraspRollout
from transdiff.pipeline import TransDiffPipeline
from transdiff.profiling import StageTimer, stage, timed


def test_the_timer_records_each_stage_and_step_and_leaves_the_prediction_unchanged(stage_runs, toy_root):
    checkpoints = stage_runs["checkpoints"]
    pipeline = TransDiffPipeline.from_checkpoint(
        checkpoints["transdiff"], checkpoints["priors"], num_inference_steps=3, num_samples=2
    )
    batch = default_collate([ClearGrasp(toy_root, "test", (64, 80))[i] for i in range(2)])
    untimed = pipeline.run_batch(batch)
    with StageTimer() as timer:
        timed_out = pipeline.run_batch(batch)
    assert set(timer.records) == {
        "priors",
        "global optimization",
        "condition",
        "denoiser step",
        "diffusion",
        "decode",
        "total",
    }
    assert len(timer.records["denoiser step"]) == 3
    assert all(len(timer.records[name]) == 1 for name in timer.records if name != "denoiser step")
    assert sum(timer.records["denoiser step"]) <= timer.records["diffusion"][0] <= timer.records["total"][0]
    assert untimed.keys() == timed_out.keys()
    for key, value in untimed.items():
        assert torch.equal(value, timed_out[key]), key


def test_without_a_timer_nothing_is_wrapped_or_recorded():
    def function(x):
        return x + 1

    assert timed("step", function) is function
    with StageTimer() as outer:
        with StageTimer() as inner, stage("a"):
            pass
        with stage("b"):
            assert timed("c", function)(1) == 2
    assert set(inner.records) == {"a"} and set(outer.records) == {"b", "c"}


def test_the_bench_script_writes_a_complete_report(stage_runs, toy_root, tmp_path):
    checkpoints = stage_runs["checkpoints"]
    out = tmp_path / "bench"
    env = os.environ | {"OMP_NUM_THREADS": "1"}
    args = [
        *("--transdiff-checkpoint", checkpoints["transdiff"], "--priors-checkpoint", checkpoints["priors"]),
        *("--data", str(toy_root), "--fixture", str(tmp_path / "no-fixtures")),
        *("--runs", str(stage_runs["transdiff"]), "--sweep", str(tmp_path / "no-sweep")),
        *("--grasp", str(tmp_path / "no-grasp"), "--sizes", "64x48", "--num-inference-steps", "2,5"),
        *("--repeats", "1", "--threads", "1", "--out", str(out)),
    ]
    result = subprocess.run(
        [sys.executable, str(REPO / "benchmarks" / "bench_pipeline.py"), *args],
        cwd=tmp_path,  # the defaults under outputs/ do not exist here
        env=env,
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    assert "| 64x48 | 2 | 1 |" in result.stdout
    report = (out / "REPORT.md").read_text()
    # the report's row of the one timed configuration holds the medians that timings.json records
    timings = json.loads((out / "timings.json").read_text())
    assert timings["real"] == []  # no fixture frame here
    timed, five = timings["test"][:2]
    assert timed["size"] == [48, 64] and timed["num_inference_steps"] == 2 and timed["num_samples"] == 1
    row = next(line for line in report.splitlines() if line.startswith("| 64x48 | 2 | 1 |"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert float(cells[-2]) == pytest.approx(timed["seconds"]["frame"], abs=5e-4)
    assert float(cells[-3]) == pytest.approx(timed["seconds"]["total"], abs=5e-4)
    assert 0 < timed["seconds"]["total"] <= timed["seconds"]["frame"]
    assert "| peak RSS at 320x240 (every configuration) | | not measured |" in report
    assert "| a frame at 640x480, 20 steps, 3 chains | platform | not measured | 2.0 s | - |" in report
    # the operations: every network stage counts some, the sparse solve none; a frame's are its stages', and
    # the diffusion's its steps'
    flops = five["gflop"]
    assert flops["global optimization"] == 0 and min(flops[s] for s in ("priors", "condition", "decode")) > 0
    networks = ("priors", "condition", "diffusion", "decode")
    assert flops["total"] == pytest.approx(sum(flops[s] for s in networks), rel=1e-6)
    assert flops["diffusion"] == pytest.approx(5 * flops["denoiser step"], rel=1e-6)
    bound = report.split("### 64x48, 5 steps, test frame")[1].split("##")[0]
    assert "| global optimization | - |" in bound and "(as measured)" in bound
    assert f"| decode | {flops['decode']:.2f} |" in bound
    operations = report.split("### The costliest operations, a test frame at 64x48")[1].split("##")[0]
    assert (
        "| `aten::" in operations
        and "| outside torch's operations (the sparse solve, Python) |" in operations
    )
    assert "Left out: the ClearGrasp fixtures are not at" in report
    assert "No timing on the real fixture frame: the ClearGrasp fixtures are not at" in report
    assert "No RMSE against steps" in report and "No grasp runs" in report
    assert "regression: `none`" in report
    assert {p.name for p in out.iterdir()} == {
        "REPORT.md",
        "qualitative.png",
        "time_per_stage.png",
        "timings.json",
    }
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".bench")]  # the temporary folder is gone


@pytest.mark.skipif(not (REPO / "weights" / "cpu" / "weights.json").is_file(), reason="no shipped weights")
def test_the_grasp_glasses_bench_scores_each_glass_and_the_true_priors_bound_the_optimization(
    tmp_path, monkeypatch
):
    """One frame (a tumbler, geometry only) stands in for the rendered grasp frames: the table has a row per
    method, the network-priors optimization is the pipeline's refined depth, and with every prior true the
    optimization puts the glass within millimetres."""
    monkeypatch.syspath_prepend(str(REPO / "benchmarks"))
    import bench_grasp_glasses as bench

    rollout = GraspRollout(_benchmark(tmp_path / "cache", scene=dict(ONE_TUMBLER)))
    frames = tmp_path / "frames"
    frames.mkdir()
    bench.save_frame(rollout.first_frame(0, render_rgb=False), frames / "scene000.npz")
    out = tmp_path / "glasses.md"
    assert bench.main(["--scenes", "1", "--ablate", "--frames", str(frames), "--out", str(out)]) == 0
    rows = {
        cells[0]: [float(c) for c in cells[1:]]
        for line in out.read_text().splitlines()
        if line.startswith("| ") and not line.startswith("| depth")
        for cells in [[c.strip() for c in line.strip("|").split("|")]]
    }
    assert all(row[0] == 1 for row in rows.values())  # one glass, counted by every method
    assert rows["refined, network priors"] == rows["refined (ClearGrasp)"]
    assert rows["refined, all true priors"][1] < 0.5  # cm


def test_the_tolerance_bench_outline_errors_trim_and_grow_the_glass_by_pixels(monkeypatch):
    """``trim`` hands the glass's outer band to the sensor where it has a depth (a tight mask), ``grow`` carries
    the glass's depth over the background beside it (a mask that spills), each exactly that many pixels wide."""
    from types import SimpleNamespace

    import numpy as np

    monkeypatch.syspath_prepend(str(REPO / "benchmarks"))
    from bench_grasp_tolerance import PerturbedSource

    gt = np.full((20, 20), 0.9)
    mask = np.zeros((20, 20), bool)
    mask[5:15, 5:15] = True
    gt[mask] = 0.6
    raw = np.where(mask, 0.85, 0.9)  # the sensor sees through the glass
    raw[5, 5] = 0.0  # a hole: no sensor depth to hand over
    frame = SimpleNamespace(gt_depth=gt, mask=mask, raw_depth=raw)

    trimmed = PerturbedSource("trim", 2).estimate(frame).depth
    band = mask.copy()
    band[7:13, 7:13] = False
    band[5, 5] = False
    np.testing.assert_array_equal(trimmed[band], 0.85)
    np.testing.assert_array_equal(trimmed[~band], gt[~band])

    grown = PerturbedSource("grow", 2).estimate(frame).depth
    rows, cols = np.mgrid[0:20, 0:20]
    gap_rows, gap_cols = (
        np.maximum(np.maximum(5 - rows, rows - 14), 0),
        np.maximum(np.maximum(5 - cols, cols - 14), 0),
    )
    spill = ~mask & (np.hypot(gap_rows, gap_cols) <= 2)  # within 2 px of the glass, corners round
    np.testing.assert_array_equal(grown[spill], 0.6)
    np.testing.assert_array_equal(grown[~spill], gt[~spill])
    with pytest.raises(ValueError, match="unknown error kind"):
        PerturbedSource("shrink", 1)


def test_the_learning_curve_reads_each_checkpoints_steps_and_tabulates_its_evaluation(tmp_path, monkeypatch):
    """Checkpoints of two trainings (their steps read from the files), each evaluated once: a row each, by frames
    then steps, and the figure; a curve with no checkpoint is refused by name."""
    import argparse

    monkeypatch.syspath_prepend(str(REPO / "benchmarks"))
    import bench_learning_curve as bench

    evaluated = []

    def fake_evaluate(checkpoint, data, folder, threads):
        steps = torch.load(checkpoint, weights_only=False)["global_step"]
        evaluated.append(folder.name)
        glass = {"median_error": 0.01 / steps, "under_1cm": steps / 10, "over_5cm": 10 / steps}
        return {
            "test_glass": {"overall": glass},
            "test": {"transparent": {"overall": {"rmse": 0.1 / steps, "delta1.05": 50.0}}},
        }

    for frames, steps in ((100, (10, 20)), (400, (20,))):
        for step in steps:
            (tmp_path / f"run{frames}").mkdir(exist_ok=True)
            torch.save({"global_step": step}, tmp_path / f"run{frames}" / f"step{step}.ckpt")
    monkeypatch.setattr(bench, "evaluate", fake_evaluate)
    monkeypatch.setattr(
        sys,
        "argv",
        [
            "bench",
            "--curve",
            f"100={tmp_path / 'run100'}",
            "--curve",
            f"400={tmp_path / 'run400'}",
            "--out",
            str(tmp_path / "out"),
        ],
    )
    bench.main()
    assert sorted(evaluated) == ["100-10", "100-20", "400-20"]
    rows = [
        line
        for line in (tmp_path / "out" / "learning_curve.md").read_text().splitlines()
        if line.startswith("| 1") or line.startswith("| 4")
    ]
    assert rows == [
        "| 100 | 10 | 0.10 | 1.00 | 1.00 | 0.0100 | 50.00 |",
        "| 100 | 20 | 0.05 | 2.00 | 0.50 | 0.0050 | 50.00 |",
        "| 400 | 20 | 0.05 | 2.00 | 0.50 | 0.0050 | 50.00 |",
    ]
    assert (tmp_path / "out" / "learning_curve.png").stat().st_size > 0
    with pytest.raises(argparse.ArgumentTypeError, match="no checkpoint at"):
        bench.parse_curve(f"50={tmp_path / 'empty'}")
    with pytest.raises(argparse.ArgumentTypeError, match="FRAMES="):
        bench.parse_curve("lots=somewhere")


def test_the_learning_curves_evaluation_overrides_compose_with_a_checkpoint_named_by_lightning(
    tmp_path, monkeypatch
):
    monkeypatch.syspath_prepend(str(REPO / "benchmarks"))
    import bench_learning_curve as bench

    from test_configs import _compose

    checkpoint = tmp_path / "stepstep=0077.ckpt"  # what ModelCheckpoint's filename='step{step:04d}' writes
    overrides = bench.eval_overrides(checkpoint, tmp_path / "data", tmp_path / "out")
    assert overrides[-1] == f"hydra.run.dir='{tmp_path / 'out'}'"
    cfg = _compose("eval", overrides[:-1])
    assert cfg.model.priors_checkpoint == str(checkpoint) and cfg.data.root == str(tmp_path / "data")
    assert cfg.model.uncertainty_modes == 0 and not cfg.model.oracle


def test_a_learning_curve_training_keeps_a_checkpoint_every_n_steps_on_its_first_frames(
    toy_root, tmp_path, monkeypatch
):
    """``callbacks=learning_curve`` with ``data.train_frames``: 4 of the 12 toy frames in batches of 2, a kept
    checkpoint every 2 steps, which the learning curve reads with their steps."""
    monkeypatch.syspath_prepend(str(REPO / "benchmarks"))
    import bench_learning_curve as bench

    run = tmp_path / "priors"
    run_cli(
        "train",
        "experiment=priors",
        "callbacks=learning_curve",
        "callbacks.step_checkpoints.every_n_train_steps=2",
        "model.net.widths=[8,16]",
        *toy_data_args(toy_root, batch_size=2),
        "data.train_frames=4",
        "trainer.max_steps=6",
        "trainer.max_epochs=10",
        "logger=csv",
        "test=false",
        f"hydra.run.dir={run}",
    )
    frames, checkpoints = bench.parse_curve(f"4={run / 'steps'}")
    assert frames == 4 and [c.name for c in checkpoints] == [
        "step000002.ckpt",
        "step000004.ckpt",
        "step000006.ckpt",
    ]
    assert [torch.load(c, weights_only=False)["global_step"] for c in checkpoints] == [2, 4, 6]
    metrics = (run / "csv" / "version_0" / "metrics.csv").read_text().splitlines()
    epochs = {line.split(",")[0] for line in metrics[1:] if line.split(",")[0].isdigit()}
    assert epochs == {"0", "1", "2"}  # 6 steps of 2 frames a step: 3 epochs of the 4 frames, not of all 12


def test_the_prior_swap_bench_faces_the_camera_and_swaps_one_prior_at_a_time(toy_root, monkeypatch):
    """Facing normals point back along each pixel's ray (by hand, fx = 100 about the principal point); each row
    takes its mask, boundaries and normals from the sources it names; the true row through the optimization is
    the oracle's refined depth."""
    monkeypatch.syspath_prepend(str(REPO / "benchmarks"))
    import bench_prior_swap as bench

    from transdiff.models.cleargrasp import ClearGraspBaseline, oracle_priors

    K = torch.tensor([[100.0, 0.0, 1.0], [0.0, 100.0, 1.0], [0.0, 0.0, 1.0]])
    facing = bench.facing_normals({"K": [K], "mask": torch.zeros(1, 1, 3, 3)})
    torch.testing.assert_close(facing[0, :, 1, 1], torch.tensor([0.0, 0.0, -1.0]))
    corner = torch.tensor([0.01, 0.01, -1.0])
    torch.testing.assert_close(facing[0, :, 0, 0], corner / corner.norm())

    batch = default_collate([ClearGrasp(toy_root, "test", (64, 80))[0]])
    true = oracle_priors(batch)
    predicted = {k: torch.rand_like(v) for k, v in true.items()}
    second = {k: torch.rand_like(v) for k, v in true.items()}
    rows = bench.swaps(predicted, true, batch, second)
    glass = batch["mask"] > 0.5
    swapped = rows["true mask and boundaries, predicted normals"]
    assert swapped["mask_prob"] is true["mask_prob"] and swapped["normals"] is predicted["normals"]
    mask_only = rows["true mask, predicted boundaries and normals"]
    assert (
        mask_only["mask_prob"] is true["mask_prob"]
        and mask_only["boundary_prob"] is predicted["boundary_prob"]
    )
    outline_only = rows["true boundaries, predicted mask and normals"]
    assert outline_only["boundary_prob"] is true["boundary_prob"]
    assert (
        outline_only["mask_prob"] is predicted["mask_prob"]
        and outline_only["normals"] is predicted["normals"]
    )
    faced = rows["true mask and boundaries, normals facing the camera on the glass"]["normals"]
    torch.testing.assert_close(
        faced[glass.expand_as(faced)], bench.facing_normals(batch)[glass.expand_as(faced)]
    )
    torch.testing.assert_close(faced[~glass.expand_as(faced)], true["normals"][~glass.expand_as(faced)])
    assert rows["predicted mask and boundaries, --normals-from's normals"]["normals"] is second["normals"]
    # where a frame has no outline label (ClearGrasp's real frames have none) the true rows keep the predicted
    # boundaries; elsewhere they are the labels'
    labels = torch.full_like(batch["boundaries"], -1)
    labels[..., : labels.shape[-1] // 2] = 1
    half = dict(batch, boundaries=labels)
    mixed = bench.labelled_truth(predicted, half)["boundary_prob"]
    left, right = mixed[..., : labels.shape[-1] // 2], mixed[..., labels.shape[-1] // 2 :]
    torch.testing.assert_close(left, oracle_priors(half)["boundary_prob"][..., : labels.shape[-1] // 2])
    assert (left[:, 1] == 1).all()
    torch.testing.assert_close(right, predicted["boundary_prob"][..., labels.shape[-1] // 2 :])
    oracle = ClearGraspBaseline(oracle=True)
    oracle.setup("predict")
    torch.testing.assert_close(
        oracle.optimize(batch, rows["true mask, boundaries and normals"]), oracle.predict_depth(batch)
    )


def test_the_denoiser_correction_bench_groups_glasses_by_their_conditions_error(monkeypatch):
    """Six glasses by hand: the refined depth's signed errors and TransDiff's; a shift of -2 cm for every glass
    shows as the same correction in every group, whatever the condition's error, and as a slope of 0."""
    import numpy as np

    monkeypatch.syspath_prepend(str(REPO / "benchmarks"))
    import bench_denoiser_correction as bench

    refined = np.array([-7.0, -0.5, 0.5, 2.0, 4.0, 9.0])
    groups = bench.groups_by_condition_error(refined, refined - 2.0)
    # no glass between -5 and -1 cm: no row
    assert [(g["from_cm"], g["to_cm"], g["glasses"]) for g in groups] == [
        (-np.inf, -5.0, 1),
        (-1.0, 1.0, 2),
        (1.0, 5.0, 2),
        (5.0, np.inf, 1),
    ]
    assert [g["median_correction_cm"] for g in groups] == [-2.0, -2.0, -2.0, -2.0]
    assert [g["median_error_cm"] for g in groups] == [9.0, 2.0, 1.0, 7.0]  # |-2.5|, |-1.5| -> 2; 0, 2 -> 1
    assert [g["median_refined_error_cm"] for g in groups] == [7.0, 0.5, 3.0, 9.0]
    # a denoiser that knows when: the right glasses stay, the far ones come nearer
    knowing = bench.groups_by_condition_error(refined, np.where(np.abs(refined) < 1, refined, 0.0))
    assert [g["median_correction_cm"] for g in knowing] == [7.0, 0.0, -3.0, -9.0]
    # the slope of the correction against the condition's error: 0 for a shift, -0.5 for halving every error
    assert bench.correction_slope(refined, refined - 2.0) == pytest.approx(0.0, abs=1e-12)
    assert bench.correction_slope(refined, 0.5 * refined) == pytest.approx(-0.5)
    assert np.isnan(bench.correction_slope(np.full(3, 1.0), np.zeros(3)))


def test_the_denoiser_correction_bench_wants_a_checkpoint_with_its_cache(monkeypatch, capsys):
    """A training checkpoint is measured on the refined-depth cache it was trained with: one without the other is
    a usage error that says so, before any model is loaded."""
    monkeypatch.syspath_prepend(str(REPO / "benchmarks"))
    import bench_denoiser_correction as bench

    for argv in (["--checkpoint", "run.ckpt"], ["--cache", "cache"]):
        with pytest.raises(SystemExit) as stop:
            bench.main(argv)
        assert stop.value.code == 2
        assert "--checkpoint and --cache go together" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        bench.main(["--train-frames", "0", "32"])
    assert "--train-frames picks frames of the train split: add --split train" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        bench.main(["--weights", "missing-folder"])
    assert "--weights missing-folder: not found" in capsys.readouterr().err


def test_the_denoiser_correction_bench_measures_a_regression_of_the_refined_depth(monkeypatch):
    """``model=regression model.base=refined`` checkpoints: the refined depth is the batch's, the output the
    network's correction of it (an untrained one: the refined depth itself, a zero correction)."""
    from functools import partial

    from transdiff.models.regression import DepthRegression
    from transdiff.models.unet import UNet

    monkeypatch.syspath_prepend(str(REPO / "benchmarks"))
    import bench_denoiser_correction as bench

    model = DepthRegression(UNet(6, 1, widths=(8, 16)), partial(torch.optim.Adam), base="refined").eval()
    batch = {"rgb": torch.rand(1, 3, 16, 16), "raw_depth": torch.ones(1, 1, 16, 16)}
    batch["refined_depth"] = 1.0 + torch.rand(1, 1, 16, 16)
    with torch.no_grad():
        name, predict = bench.checkpoint_predictor(model)
        out = predict(batch)
    assert name == "regression"
    assert out["refined_depth"] is batch["refined_depth"]
    torch.testing.assert_close(out["depth"], batch["refined_depth"])


def test_the_denoiser_correction_curve_orders_checkpoints_by_step_and_writes_its_figures(
    monkeypatch, tmp_path
):
    """Two checkpoints named against their steps come back earliest first; the curve of two hand-made points
    (every glass's error halved at step 200, only the glasses within 1 cm kept at step 400) has their figures."""
    import json

    import numpy as np

    monkeypatch.syspath_prepend(str(REPO / "benchmarks"))
    import bench_denoiser_correction as bench

    for name, step in (("a.ckpt", 400), ("b.ckpt", 200)):
        torch.save({"state_dict": {}, "global_step": step}, tmp_path / name)
    assert bench.checkpoints_by_step(tmp_path) == [(200, tmp_path / "b.ckpt"), (400, tmp_path / "a.ckpt")]
    with pytest.raises(FileNotFoundError, match="without .ckpt files"):
        bench.checkpoints_by_step(tmp_path / "curve")
    refined = np.array([-7.0, -0.5, 0.5, 2.0, 4.0, 9.0])
    halved = bench.summarise(refined, 0.5 * refined, refined_rmse_m=0.04, rmse_m=0.03)
    assert halved["rmse_ratio"] == pytest.approx(0.75)
    assert halved["within_1cm_pct"] == pytest.approx(100 / 3)  # |-0.25|, |0.25|; 1.0 is not within
    assert halved["median_abs_cm"] == pytest.approx(1.5)  # 0.25 0.25 1 2 3.5 4.5
    assert halved["refined_median_abs_cm"] == pytest.approx(3.0)  # 0.5 0.5 2 4 7 9
    kept = bench.summarise(refined, np.where(np.abs(refined) < 1, refined, 0.0), 0.04, 0.01)
    bench.write_curve(tmp_path / "curve", "regression", "two points", [(200, halved), (400, kept)])
    table = (tmp_path / "curve" / "curve.md").read_text()
    assert "| 200 | 33.3 | 1.50 | -0.50 | 0.0300 | 0.75 |" in table
    assert "| 400 | 100.0 | 0.00 |" in table and "| 0.0100 | 0.25 |" in table
    assert "within 1 cm 33%, median |error| 3.00 cm, transparent RMSE 0.0400 m" in table
    curve = json.loads((tmp_path / "curve" / "curve.json").read_text())
    assert [point["step"] for point in curve] == [200, 400] and "per_glass" not in curve[0]
    assert (tmp_path / "curve" / "curve.png").stat().st_size > 1000


def test_the_denoiser_correction_bench_measures_each_glass_and_the_transparent_rmse(monkeypatch):
    """Two frames by hand, ground truth 1 m: frame 0's glass 1 (the top-left 5x5) 2 cm too far in the refined
    depth and 1 cm in the model's, its glass 2 (top-right) 4 cm too near and then right; frame 1's one glass 3 cm
    too far in both. Off the glass both are metres wrong, which no figure may count."""
    import numpy as np

    monkeypatch.syspath_prepend(str(REPO / "benchmarks"))
    import bench_denoiser_correction as bench

    ids = torch.zeros(2, 1, 10, 10, dtype=torch.long)
    ids[0, :, :5, :5], ids[0, :, :5, 5:], ids[1, :, 5:, :] = 1, 2, 1
    gt = torch.ones(2, 1, 10, 10)
    off = 3.0 * (ids == 0)
    refined = gt + off + 0.02 * (ids == 1) - 0.04 * (ids == 2)
    refined[1] = gt[1] + off[1] + 0.03 * (ids[1] == 1)
    depth = gt + off + 0.01 * (ids == 1)
    depth[1] = refined[1]
    batch = {"gt_depth": gt, "glass_ids": ids, "mask": (ids > 0).float()}
    errors = bench.condition_and_output_errors(lambda _: {"depth": depth, "refined_depth": refined}, [batch])
    np.testing.assert_allclose(errors["refined_cm"], [2.0, -4.0, 3.0], atol=1e-5)
    np.testing.assert_allclose(errors["output_cm"], [1.0, 0.0, 3.0], atol=1e-5)
    # per frame over its glass pixels, then the mean over frames
    assert errors["refined_rmse_m"] == pytest.approx((np.sqrt((0.02**2 + 0.04**2) / 2) + 0.03) / 2, rel=1e-5)
    assert errors["rmse_m"] == pytest.approx((np.sqrt(0.01**2 / 2) + 0.03) / 2, rel=1e-5)


def test_the_misplaced_glasses_bench_gives_each_glass_its_figures_and_first_cause(monkeypatch):
    """A toy frame by hand: glass 1 (40 pixels) placed 8 cm too far, half of it under the mask at P = 0.9 and
    half at 0.2 (median 0.55), its uncertainty 3 cm; glass 2 (20 pixels) 1 cm too near, unmasked; a 10-pixel
    glass 3 is too small to count. Causes follow their order: mask, true priors, uncertainty, else held wrongly."""
    import numpy as np

    monkeypatch.syspath_prepend(str(REPO / "benchmarks"))
    import bench_misplaced_glasses as bench

    ids = torch.zeros(1, 1, 10, 10, dtype=torch.long)
    ids[..., :4, :] = 1
    ids[..., 4:6, :] = 2
    ids[..., 6, :] = 3
    gt = torch.full((1, 1, 10, 10), 0.8)
    depth = gt + 0.08 * (ids == 1) - 0.01 * (ids == 2)
    mask = torch.where(ids == 1, 0.9, 0.0)
    mask[..., 2:4, :] = 0.2
    out = {"depth": depth, "mask_prob": mask, "uncertainty": 0.03 * (ids == 1).float()}
    figures = bench.glass_figures(out, {"gt_depth": gt, "glass_ids": ids, "sample_id": ["val/000007"]})
    assert figures["name"] == ["val/000007 #1", "val/000007 #2"]
    np.testing.assert_allclose(figures["error"], [0.08, -0.01], atol=1e-6)
    np.testing.assert_allclose(figures["mask"], [0.55, 0.0], atol=1e-6)
    np.testing.assert_allclose(figures["uncertainty"], [0.03, 0.0], atol=1e-6)
    assert bench.cause(0.4, 0.5, 0.5, over=0.05) == "mask misses it"
    assert bench.cause(0.55, -0.06, 0.5, over=0.05) == "true priors too"
    assert bench.cause(0.55, 0.01, 0.06, over=0.05) == "floats (uncertain)"
    assert bench.cause(0.55, 0.01, 0.03, over=0.05) == "held wrongly (sure)"
    # refined with the true priors alone: the glass is theirs, so it floats or is held wrongly
    assert bench.cause(1.0, None, 0.06, over=0.05) == "floats (uncertain)"


def test_the_sampling_bench_measures_each_setting_on_the_same_refined_depth(monkeypatch, tmp_path):
    """A stand-in model on two frames by hand (ground truth 1 m, one glass each, 2 and 4 cm too far in the refined
    depth): its chain halves the refined depth's error at 2 steps and keeps it at 5, and with several chains its
    spread is the error itself, which ranks the errors perfectly (AUSE 0)."""

    monkeypatch.syspath_prepend(str(REPO / "benchmarks"))
    import bench_sampling as bench

    ids = torch.zeros(2, 1, 10, 10, dtype=torch.long)
    ids[:, :, 2:8, 2:8] = 1
    gt = torch.ones(2, 1, 10, 10)
    ramp = torch.linspace(0.0, 0.02, 10).view(1, 1, 1, 10)  # uneven errors, for a ranking to rank
    refined = gt + (ids == 1) * (torch.tensor([0.02, 0.04]).view(2, 1, 1, 1) + ramp)
    batch = {"gt_depth": gt, "glass_ids": ids, "mask": (ids > 0).float(), "refined_depth": refined}
    calls = []

    class StandIn:
        def eval(self):
            return self

        def refine(self, batch, uncertainty):
            return {"depth": batch["refined_depth"], "uncertainty": (batch["refined_depth"] - gt).abs()}

        def sample(self, batch, refined_depth, steps, chains, generator, refined_uncertainty, eta):
            calls.append((steps, chains, eta, refined_depth is batch["refined_depth"]))
            depth = gt + (refined_depth - gt) * (0.5 if steps == 2 else 1.0)
            return {"depth": depth} | ({"uncertainty": (depth - gt).abs()} if chains > 1 else {})

    settings = [(2, 1, 0.0), (2, 3, 1.0), (5, 1, 0.0)]
    refined_tally, tallies = bench.ablate(StandIn(), [batch], settings)
    assert calls == [(2, 1, 0.0, True), (2, 3, 1.0, True), (5, 1, 0.0, True)]
    halved = bench.setting_figures(refined_tally, tallies[(2, 1, 0.0)])
    assert halved["rmse_ratio"] == pytest.approx(0.5)
    assert halved["correction_slope"] == pytest.approx(-0.5)
    # glasses 3.0 and 5.0 cm off (the ramp's median), halved: 1.5 and 2.5
    assert halved["refined_median_abs_cm"] == pytest.approx(4.0, abs=0.01)
    assert halved["median_abs_cm"] == pytest.approx(2.0, abs=0.01)
    assert "ause_ratio_chains" not in halved
    spread = bench.setting_figures(refined_tally, tallies[(2, 3, 1.0)])
    assert spread["ause_ratio_chains"] == pytest.approx(0.0, abs=1e-9)
    kept = bench.setting_figures(refined_tally, tallies[(5, 1, 0.0)])
    assert kept["rmse_ratio"] == pytest.approx(1.0) and kept["correction_slope"] == pytest.approx(0.0)
    # the refined depth's uncertainty is its error, too
    refined = bench.setting_figures(refined_tally, refined_tally)
    assert refined["ause_ratio_refined"] == pytest.approx(0.0, abs=1e-9)
    rows = [
        {"steps": s, "chains": c, "eta": e} | bench.setting_figures(refined_tally, t)
        for (s, c, e), t in tallies.items()
    ]
    lines = bench.table(refined, rows)
    assert lines[3].startswith("| 2 | 1 | 0 |") and "| 0.500 |" in lines[3] and lines[3].endswith("| - | - |")
    assert lines[4].startswith("| 2 | 3 | 1 |") and "| 0.00 |" in lines[4]


def test_the_sampling_bench_refuses_bad_settings_before_loading_a_model(monkeypatch, capsys):
    monkeypatch.syspath_prepend(str(REPO / "benchmarks"))
    import bench_sampling as bench

    for argv, message in (
        (["--eta", "0", "-1"], "--eta must be >= 0"),
        (["--steps", "0"], "--steps, --chains and --frames must be >= 1"),
        (["--weights", "missing-folder"], "--weights missing-folder: not found"),
    ):
        with pytest.raises(SystemExit) as stop:
            bench.main(argv)
        assert stop.value.code == 2 and message in capsys.readouterr().err
