"""``make cpu``'s runner (transdiff.stages): the plan's graph, skipping what is done, resuming a killed stage."""

from __future__ import annotations

import json
import subprocess

import pytest
import yaml

from conftest import REPO
from transdiff.data.datamodule import frame_range
from transdiff.report import read_metrics
from transdiff.stages import DONE_FILE, PlanError, command_line, load_plan, order, print_plan, run_plan


def _write(path, text):
    path.write_text(text)
    return str(path)


def test_the_cpu_plan_orders_every_stage_after_what_it_reads():
    plan = load_plan("cpu")
    ranks = {name: i for i, name in enumerate(order(plan))}
    assert ranks["data"] == 0
    assert plan.stages["transdiff"].needs == {"priors", "autoencoder", "refine"}
    for name, stage in plan.stages.items():
        assert all(ranks[need] < ranks[name] for need in stage.needs), name
    assert "grasp" not in plan.stages  # the hour-long grasp table runs only when asked for
    assert load_plan("cpu", include=["grasp"]).stages["grasp"].needs == {"priors", "regression", "transdiff"}
    # each variant is the published K = 2 training with its change last (Hydra's last value wins), and the
    # only-RGB ablation is the main training with the conditioning changed
    k2, main, only_rgb = (plan.stages[n].args for n in ("transdiff-k2", "transdiff", "transdiff-only_rgb"))
    assert main[: len(k2) - 1] == k2[:-1] and only_rgb[: len(main) - 1] == main[:-1]
    assert "model.conditioning=only_rgb" in only_rgb[len(main) - 1 :]
    # the critical path's priors get every core
    assert plan.stages["priors"].cores == plan.cores and order(plan)[1] == "priors"


def _train_frames(stage) -> range:
    value = [a.split("=", 1)[1] for a in stage.args if a.startswith("data.train_frames=")][-1]
    return frame_range(yaml.safe_load(value))


def test_no_train_frame_of_the_priors_feeds_the_denoiser():
    """The denoiser learns the refined depth's errors on frames the priors never saw: the refine cache and every
    TransDiff training read a range of the train split disjoint from the priors', and every range is one the
    data stage makes."""
    plan = load_plan("cpu")
    made = int(next(a for a in plan.stages["data"].args if a.startswith("train_scenes=")).split("=")[1])
    priors = set(_train_frames(plan.stages["priors"]))
    denoiser = [
        n for n, s in plan.stages.items() if s.command == "refine" or "experiment=transdiff" in s.args
    ]
    assert len(denoiser) == 4
    for name in denoiser:
        frames = _train_frames(plan.stages[name])
        assert len(frames) >= 100 and not priors & set(frames), name
    for name, stage in plan.stages.items():
        if stage.command in ("train", "refine"):
            assert _train_frames(stage).stop <= made, name


def test_a_stage_whose_input_is_missing_is_left_out_and_said(tmp_path, capsys):
    plan_file = _write(
        tmp_path / "p.yaml",
        f"""out_dir: {tmp_path / "out"}
stages:
  there: {{command: eval, requires: {tmp_path}, args: []}}
  gone: {{command: eval, requires: {tmp_path / "no-such-folder"}, args: []}}
  after-gone: {{command: eval, args: [], after: [gone]}}
""",
    )
    plan = load_plan(plan_file)
    assert set(plan.stages) == {"there", "after-gone"} and plan.stages["after-gone"].needs == set()
    assert plan.missing == {"gone": str(tmp_path / "no-such-folder")}
    print_plan(plan)
    lines = capsys.readouterr().out.splitlines()
    assert any(line.split()[0] == "gone" and "left out" in line for line in lines[1:]), lines


def test_the_results_plan_measures_the_published_weights_and_trains_nothing():
    plan = load_plan("results")
    assert {stage.command for stage in plan.stages.values()} == {"generate", "eval", "bench"}
    assert plan.stages["eval-transdiff"].needs == {"data"}
    assert plan.stages["bench"].needs == {
        "eval-raw",
        "eval-cleargrasp",
        "eval-cleargrasp_oracle",
        "eval-transdiff",
    }
    line = " ".join(command_line(plan, plan.stages["eval-transdiff"]))
    # what transdiff-infer runs: the folder's own priors and settings, no refined-depth cache
    assert "weights=weights/cpu" in line and "refined_cache" not in line and "checkpoints.priors" not in line
    for path in (
        REPO / "weights" / "cpu" / "weights.json",
        REPO / "weights" / "candidates" / "priors-lite0-dice-seed7-462.ckpt",
    ):
        assert path.is_file(), f"the results plan reads {path}"
    assert "grasp" not in plan.stages["bench"].needs  # an optional stage left out is not waited for
    with_grasp = load_plan("results", include=["grasp"])
    assert with_grasp.stages["grasp"].optional and "grasp" in with_grasp.stages["bench"].needs
    assert order(with_grasp)[-1] == "bench"


def test_a_plan_that_cannot_run_is_refused_with_its_reason(tmp_path):
    circle = _write(
        tmp_path / "circle.yaml",
        "out_dir: x\nstages:\n  a: {command: eval, args: ['ckpt_path={b.best}']}\n"
        "  b: {command: eval, args: ['ckpt_path={a.best}']}\n",
    )
    with pytest.raises(PlanError, match="need each other"):
        load_plan(circle)
    unknown = _write(
        tmp_path / "unknown.yaml", "out_dir: x\nstages:\n  a: {command: eval, args: ['{c.dir}']}\n"
    )
    with pytest.raises(PlanError, match="unknown stages"):
        load_plan(unknown)
    with pytest.raises(PlanError, match="command must be one of"):
        load_plan(_write(tmp_path / "bad.yaml", "out_dir: x\nstages:\n  a: {command: fit}\n"))
    with pytest.raises(PlanError, match="no such plan"):
        load_plan("no-such-plan")
    with pytest.raises(PlanError, match="lacks"):
        load_plan("cpu", include=["gras"])


def test_the_toy_plan_resumes_a_killed_stage_and_then_skips_every_stage(toy_root, tmp_path, capsys):
    overrides = [f"out_dir={tmp_path / 'plan'}", f"data_root={toy_root}"]
    killed = load_plan("toy", [*overrides, "train_args=[logger=csv,debug=crash]"])
    with pytest.raises(SystemExit, match=r"\['regression'\] failed"):
        run_plan(killed, poll_s=0.2)
    regression = killed.folder("regression")
    assert (regression / "checkpoints" / "last.ckpt").is_file() and not (regression / DONE_FILE).exists()
    assert not killed.is_done("eval-regression")  # it needs the regression's checkpoint

    plan = load_plan("toy", overrides)
    assert "resume=true" in command_line(plan, plan.stages["regression"])
    report = run_plan(plan, poll_s=0.2)
    assert read_metrics(regression)["global_step"] == 4 * 3  # 4 epochs of 12 frames in batches of 4
    assert (regression / "csv" / "version_1").is_dir()  # the resumed attempt, beside the killed one
    evaluated = read_metrics(plan.folder("eval-regression"))
    assert evaluated["checkpoint"] == str(read_metrics(regression)["best_checkpoint"])
    assert evaluated["test"]["transparent"]["overall"]["rmse"] > 0
    text = report.read_text()
    assert "| regression | train |" in text and "| eval-regression | eval |" in text

    records = {name: json.loads((plan.folder(name) / DONE_FILE).read_text()) for name in plan.stages}
    head = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, cwd=REPO
    ).stdout
    assert {r["commit"].rstrip("+") for r in records.values()} == {head.strip()}  # the code each stage ran
    assert f"| {records['regression']['commit']} |" in text
    capsys.readouterr()
    run_plan(load_plan("toy", overrides), poll_s=0.2)
    printed = capsys.readouterr().out
    assert "start " not in printed and printed.count("done, skipped") == 3
    assert {name: json.loads((plan.folder(name) / DONE_FILE).read_text()) for name in plan.stages} == records
