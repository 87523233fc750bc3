"""The paper's tables from hand-written metrics.json files: rows, their order, sections, subsets, errors."""

import json
from pathlib import Path

import pytest

from transdiff.cli.tables import main as tables_main
from transdiff.profiling import FrameTarget, Measurement, OperationProfile, TimingTargets
from transdiff.report import (
    bound_table,
    find_runs,
    glass_table,
    method_name,
    metrics_table,
    operations_table,
    paper_tables,
    pipeline_label,
    targets_table,
)

TRANSDIFF = "transdiff.models.transdiff.TransDiff"
SYNTHETIC = "/data/synthetic-cpu"
HEADER = "| method | RMSE | REL | MAE | δ1.05 | δ1.10 | δ1.25 | images |"
ABLATION_HEADER = "| {} | REL | RMSE | MAE | δ1.05 | δ1.10 | δ1.25 | images |"
RULE = "|---|---|---|---|---|---|---|---|"
SECTION_CELLS = " |" * 7  # the 7 cells after the title: 6 metrics and images


def _entry(v: float, images: int) -> dict:
    return {
        "rmse": v,
        "rel": v / 10,
        "mae": v / 2,
        "delta1.05": 50 + v,
        "delta1.10": 60 + v,
        "delta1.25": 70 + v,
        "num_images": images,
    }


def _row(name: str, v: float, images: int = 8, ablation: bool = False) -> str:
    """The row :func:`_entry` gives, in the methods' or the ablations' column order."""
    rmse, rel, mae = f"{v:.3f}", f"{v / 10:.3f}", f"{v / 2:.3f}"
    first = [rel, rmse, mae] if ablation else [rmse, rel, mae]
    cells = [*first, f"{50 + v:.2f}", f"{60 + v:.2f}", f"{70 + v:.2f}"]
    return f"| {name} | " + " | ".join(cells) + f" | {images} |"


def _write(run: Path, config: dict, v: float, data_root: str = SYNTHETIC, subsets: bool = True) -> None:
    """A metrics.json with test value ``v`` overall, ``v`` on test-known and ``v + 0.1`` on test-novel."""
    per_subset = {"test-known": _entry(v, 4), "test-novel": _entry(v + 0.1, 4)} if subsets else {}
    transparent = {"overall": _entry(v, 8), "per_subset": per_subset}
    every_pixel = {
        "overall": _entry(v / 2, 8),
        "per_subset": {k: _entry(e["rmse"] / 2, 4) for k, e in per_subset.items()},
    }
    run.mkdir(parents=True)
    payload = {
        "model": config["_target_"],
        "model_config": config,
        "data_root": data_root,
        "test": {"transparent": transparent, "all": every_pixel},
    }
    (run / "metrics.json").write_text(json.dumps(payload))


def _transdiff(
    mode: str = "standard", steps: int = 20, conditioning: str = "refined", target: int = 20
) -> dict:
    return {
        "_target_": TRANSDIFF,
        "training_mode": mode,
        "num_inference_steps": steps,
        "target_steps": target,
        "conditioning": conditioning,
    }


@pytest.fixture()
def runs(tmp_path) -> tuple[Path, Path]:
    """A baselines sweep (numbered Hydra jobs) and a folder of TransDiff ablation runs, two datasets."""
    sweep, ablations = tmp_path / "multirun", tmp_path / "ablations"
    _write(sweep / "0", {"_target_": "transdiff.models.raw.RawDepth"}, 0.5)
    _write(sweep / "11", {"_target_": "transdiff.models.regression.DepthRegression", "max_depth": 3.0}, 0.25)
    _write(sweep / "3", {"_target_": "transdiff.models.regression.DepthRegression", "max_depth": 2.0}, 0.2)
    _write(sweep / "2", {"_target_": "transdiff.models.cleargrasp.ClearGraspBaseline", "oracle": True}, 0.3)
    _write(sweep / "4", {"_target_": "my.models.Fancy"}, 0.4)
    (sweep / "5").mkdir()  # a job that did not test: no test section
    (sweep / "5" / "metrics.json").write_text(
        json.dumps({"model": "x.Y", "data_root": SYNTHETIC, "test": {}})
    )
    _write(ablations / "headline", _transdiff(), 0.1)
    for steps, v in ((5, 0.15), (2, 0.3), (15, 0.11), (10, 0.12)):
        _write(ablations / f"eval-t{steps}", _transdiff(steps=steps), v)
    for target, v in ((5, 0.13), (10, 0.115)):
        _write(ablations / f"target-t{target}", _transdiff("target_steps", steps=target, target=target), v)
    _write(ablations / "rgb", _transdiff(conditioning="only_rgb"), 0.14)
    _write(ablations / "rgb-t5", _transdiff(steps=5, conditioning="only_rgb"), 0.2)  # in no ablation table
    _write(ablations / "transcg", _transdiff(), 0.05, data_root="/data/TransCG", subsets=False)
    _write(
        sweep / "6",
        {"_target_": "transdiff.models.raw.RawDepth"},
        0.6,
        data_root="/data/TransCG",
        subsets=False,
    )
    return sweep, ablations


def _tables(markdown: str) -> dict[str, dict[str, list[str]]]:
    """``{table title: {sub-heading: table lines}}``."""
    tables = {}
    for block in markdown.split("\n## ")[1:]:
        title, *parts = block.split("\n### ")
        tables[title.strip()] = {
            heading: body.strip().splitlines() for heading, body in (part.split("\n", 1) for part in parts)
        }
    return tables


def test_method_names():
    assert (
        method_name({"_target_": "transdiff.models.cleargrasp.ClearGraspBaseline", "oracle": False})
        == "cleargrasp"
    )
    assert method_name({"_target_": "transdiff.models.cleargrasp.ClearGraspBaseline", "oracle": True}) == (
        "cleargrasp_oracle"
    )
    assert method_name(_transdiff()) == "transdiff"
    assert method_name(_transdiff(conditioning="only_rgb")) == "transdiff_only_rgb"
    assert method_name({"_target_": "some.where.Else"}) == "Else"


def test_methods_tables_one_per_dataset_baselines_first_and_shared_names_told_apart(runs):
    tables = _tables(paper_tables(runs))
    assert _row("raw", 0.5) == "| raw | 0.500 | 0.050 | 0.250 | 50.50 | 60.50 | 70.50 | 8 |"
    synthetic = tables["Methods (paper tables I, II): synthetic-cpu"]
    assert list(synthetic) == [
        "all test images, transparent pixels",
        "all test images, every pixel with ground truth",
        "test-known, transparent pixels",
        "test-known, every pixel with ground truth",
        "test-novel, transparent pixels",
        "test-novel, every pixel with ground truth",
    ]
    assert synthetic["all test images, every pixel with ground truth"][2:4] == [
        _row("raw", 0.25),
        _row("cleargrasp_oracle", 0.15),
    ]
    assert synthetic["all test images, transparent pixels"] == [
        HEADER,
        RULE,
        _row("raw", 0.5),
        _row("cleargrasp_oracle", 0.3),
        _row("regression (3)", 0.2),
        _row("regression (11)", 0.25),
        _row("transdiff_only_rgb", 0.14),
        _row("transdiff", 0.1),
        _row("Fancy", 0.4),
    ]
    assert synthetic["test-novel, transparent pixels"][2:4] == [
        _row("raw", 0.6, 4),
        _row("cleargrasp_oracle", 0.4, 4),
    ]
    transcg = tables["Methods (paper tables I, II): TransCG"]
    assert transcg == {
        "all test images, transparent pixels": [HEADER, RULE, _row("raw", 0.6), _row("transdiff", 0.05)],
        "all test images, every pixel with ground truth": [
            HEADER,
            RULE,
            _row("raw", 0.3),
            _row("transdiff", 0.025),
        ],
    }


def test_methods_table_without_a_headline_transdiff_names_its_setting_and_ranks_its_uncertainty(tmp_path):
    _write(tmp_path / "raw", {"_target_": "transdiff.models.raw.RawDepth"}, 0.5, subsets=False)
    _write(tmp_path / "k2", _transdiff("target_steps", steps=2, target=2), 0.1, subsets=False)
    _write(tmp_path / "k2-t5", _transdiff("target_steps", steps=5, target=2), 0.12, subsets=False)
    metrics = json.loads((tmp_path / "k2" / "metrics.json").read_text())
    overall = {"ause_rmse": 0.006, "ause_rmse_random": 0.012, "ause_ratio": 0.5, "num_images": 8}
    metrics["test_uncertainty"] = {"overall": overall, "per_subset": {}}
    (tmp_path / "k2" / "metrics.json").write_text(json.dumps(metrics))
    report = paper_tables([tmp_path])
    table = _tables(report)["Methods (paper tables I, II): synthetic-cpu"][
        "all test images, transparent pixels"
    ]
    assert table[2:] == [
        _row("raw", 0.5),
        _row("transdiff (K = 2, 2 steps)", 0.1),
        _row("transdiff (K = 2, 5 steps)", 0.12),
    ]
    assert "| transdiff (K = 2, 2 steps) | 0.0060 | 0.0120 | 0.500 | 8 |" in report
    assert "| raw | 0.0" not in report.split("uncertainty's ranking")[1]  # the raw depth reports none


def test_a_transdiff_row_says_how_its_pipeline_ran(tmp_path):
    """``transdiff-eval`` records the pipeline settings in metrics.json; the row carries them."""
    _write(tmp_path / "k2", _transdiff("target_steps", steps=2, target=2), 0.1, subsets=False)
    metrics = json.loads((tmp_path / "k2" / "metrics.json").read_text())
    metrics["pipeline"] = {
        "num_inference_steps": 2, "num_samples": 5, "keep_raw_outside_mask": True, "glass_median_px": 5,
        "precision": "32",
    }  # fmt: skip
    (tmp_path / "k2" / "metrics.json").write_text(json.dumps(metrics))
    table = _tables(paper_tables([tmp_path]))["Methods (paper tables I, II): synthetic-cpu"]
    label = "transdiff (K = 2, 2 steps x 5 chains, sensor depth off the glass, 5 px glass median)"
    assert table["all test images, transparent pixels"][2:] == [_row(label, 0.1)]
    assert pipeline_label(metrics["pipeline"] | {"num_samples": 1, "glass_median_px": 0}) == (
        "2 steps, sensor depth off the glass"
    )
    assert pipeline_label(metrics["pipeline"] | {"num_samples": 1, "keep_raw_margin_px": 20}) == (
        "2 steps, sensor depth off the glass beyond 20 px, 5 px glass median"
    )
    assert pipeline_label(metrics["pipeline"] | {"eta": 1.0, "keep_raw_outside_mask": False}) == (
        "2 steps x 5 chains, eta 1, 5 px glass median"
    )


def test_inference_steps_table_in_the_papers_sections_and_columns(runs):
    tables = _tables(paper_tables(runs))
    steps = tables["Inference steps (paper table III): synthetic-cpu"]
    assert steps["all test images, transparent pixels"] == [
        ABLATION_HEADER.format("inference steps"),
        RULE,
        _row("t=20", 0.1, ablation=True),
        "| *Directly change inference without training* |" + SECTION_CELLS,
        _row("t=15", 0.11, ablation=True),
        _row("t=10", 0.12, ablation=True),
        _row("t=5", 0.15, ablation=True),
        _row("t=2", 0.3, ablation=True),
        "| *Train with different inference steps* |" + SECTION_CELLS,
        _row("t=10", 0.115, ablation=True),
        _row("t=5", 0.13, ablation=True),
    ]
    assert steps["test-known, transparent pixels"][2] == _row("t=20", 0.1, 4, ablation=True)
    assert tables["Inference steps (paper table III): TransCG"] == {
        "all test images, transparent pixels": [
            ABLATION_HEADER.format("inference steps"),
            RULE,
            _row("t=20", 0.05, ablation=True),
        ]
    }


def test_conditioning_table_a_section_per_dataset(runs):
    conditioning = _tables(paper_tables(runs))["Conditioning (paper table IV)"]
    assert conditioning["all test images, transparent pixels"] == [
        ABLATION_HEADER.format("conditioning"),
        RULE,
        "| *TransCG* |" + SECTION_CELLS,
        _row("refined", 0.05, ablation=True),
        "| *synthetic-cpu* |" + SECTION_CELLS,
        _row("refined", 0.1, ablation=True),
        _row("only_rgb", 0.14, ablation=True),
    ]
    # TransCG has no test-novel subset: its section is left out there
    assert conditioning["test-novel, transparent pixels"] == [
        ABLATION_HEADER.format("conditioning"),
        RULE,
        "| *synthetic-cpu* |" + SECTION_CELLS,
        _row("refined", 0.2, 4, ablation=True),
        _row("only_rgb", 0.24, 4, ablation=True),
    ]


def test_no_ablation_tables_without_transdiff_runs(runs):
    sweep, _ = runs
    titles = list(_tables(paper_tables([sweep])))
    assert titles == ["Methods (paper tables I, II): TransCG", "Methods (paper tables I, II): synthetic-cpu"]
    assert len(find_runs([sweep, sweep / "0"])) == 6  # each run once; the untested job left out


def test_metrics_table_keeps_its_mapping_form(runs):
    sweep, _ = runs
    metrics = json.loads((sweep / "0" / "metrics.json").read_text())
    assert metrics_table({"sensor": metrics}, subset="test-known").splitlines() == [
        HEADER,
        RULE,
        _row("sensor", 0.5, 4),
    ]


def test_the_command_prints_and_writes_the_tables(runs, capsys):
    sweep, ablations = runs
    assert tables_main([str(sweep), str(ablations)]) == 0
    printed = capsys.readouterr()
    written = (sweep / "tables.md").read_text()
    assert printed.out == written + "\n"
    assert written.startswith(f"# Test metrics of 16 runs under `{sweep}`, `{ablations}`\n")
    assert f"wrote {sweep / 'tables.md'}" in printed.err


def test_directories_without_metrics_are_clear_errors(runs, tmp_path, capsys):
    empty = tmp_path / "empty"
    empty.mkdir()
    assert tables_main([str(runs[0]), str(empty)]) == 1
    assert f"{empty}: no metrics.json in it or below it" in capsys.readouterr().err
    assert tables_main([str(tmp_path / "nowhere")]) == 1
    assert "not a directory" in capsys.readouterr().err
    untested = tmp_path / "untested"
    _write(untested / "0", {"_target_": "transdiff.models.raw.RawDepth"}, 0.5)
    (untested / "0" / "metrics.json").write_text(json.dumps({"model": "x", "test": {}}))
    with pytest.raises(ValueError, match="has test metrics"):
        paper_tables([untested])
    assert not (untested / "tables.md").exists()


def test_glass_table_rows_in_centimetres_and_percent(runs):
    sweep, _ = runs
    metrics = json.loads((sweep / "2" / "metrics.json").read_text())
    row = {"median_error": 0.0123, "under_1cm": 40.0, "under_2cm": 62.5, "under_5cm": 97.5, "over_5cm": 2.5}
    metrics["test_glass"] = {
        "overall": row | {"num_glasses": 40},
        "per_subset": {"test-known": row | {"median_error": 0.004, "num_glasses": 20}},
    }
    without = json.loads((sweep / "0" / "metrics.json").read_text())  # no per-glass metrics: no row
    lines = glass_table({"oracle": metrics, "sensor": without}).splitlines()
    assert lines[2:] == ["| oracle | 1.23 | 40 | 62 | 98 | 2 | 40 |"]
    assert (
        glass_table({"oracle": metrics}, subset="test-known").splitlines()[2]
        == "| oracle | 0.40 | 40 | 62 | 98 | 2 | 20 |"
    )
    assert len(glass_table({"oracle": metrics}, subset="test-novel").splitlines()) == 2


def test_shared_names_are_told_apart_when_absolute_and_relative_folders_mix(runs, monkeypatch):
    """``make tables DIRS="$PWD/outputs/x outputs/y"``: the folders a user types, resolved before compared."""
    sweep, _ = runs
    monkeypatch.chdir(sweep.parent)
    tables = _tables(paper_tables([sweep.resolve() / "3", Path(sweep.name) / "11"]))
    rows = tables["Methods (paper tables I, II): synthetic-cpu"]["all test images, transparent pixels"]
    assert rows[2:] == [_row("regression (3)", 0.2), _row("regression (11)", 0.25)]


def _measurement(size, steps, chains, frame, rss=700.0):
    return Measurement(
        size=size,
        num_inference_steps=steps,
        num_samples=chains,
        seconds={"priors": 0.1, "global optimization": 0.2, "diffusion": 0.08, "total": 0.4, "frame": frame},
        step_seconds=[0.04, 0.04],
        memory_mb={"rss": rss},
        gflop={"priors": 5.0, "global optimization": 0.0, "diffusion": 6.0, "total": 11.0},
    )


def test_the_bound_table_puts_each_stage_at_the_machines_peak():
    """By hand at 100 GFLOP/s: priors 5 GFLOP in 0.1 s run at 50 GFLOP/s, half the peak, 0.05 s at it; the
    diffusion 6 GFLOP in 0.08 s, 75%, 0.06 s; the sparse solve stays 0.2 s: the model's floor 0.31 s."""
    table = bound_table(_measurement((240, 320), 2, 1, 0.45), peak_gflops=100.0)
    assert "| priors | 5.00 | 0.100 | 50 | 50% | 0.050 |" in table
    assert "| global optimization | - | 0.200 | - | - | 0.200 (as measured) |" in table
    assert "| diffusion | 6.00 | 0.080 | 75 | 75% | 0.060 |" in table
    assert "| the model | 11.00 | 0.400 | | | 0.310 |" in table
    assert "condition" not in table  # a stage that did not run has no row


def test_the_targets_table_matches_each_target_to_its_configuration_and_frame():
    test = [_measurement((240, 320), 2, 1, 0.45), _measurement((240, 320), 5, 1, 0.62, rss=1100.0)]
    real = [_measurement((240, 320), 2, 1, 0.9)]
    targets = TimingTargets(
        frames=(
            FrameTarget((240, 320), 2, 1, 0.5, "platform"),
            FrameTarget((240, 320), 2, 1, 0.5, "platform", real=True),
            FrameTarget((240, 320), 5, 1, 1.0, "paper"),
            FrameTarget((480, 640), 2, 1, 2.0, "platform"),
        ),
        memory_size=(240, 320),
        memory_mb=1000.0,
    )
    lines = targets_table(test, real, targets).splitlines()
    assert lines[2:] == [
        "| a frame at 320x240, 2 steps, 1 chain | platform | 0.450 s | 0.5 s | pass |",
        "| the real frame at 320x240, 2 steps, 1 chain | platform | 0.900 s | 0.5 s | FAIL |",
        "| a frame at 320x240, 5 steps, 1 chain | paper | 0.620 s | 1.0 s | pass |",
        "| a frame at 640x480, 2 steps, 1 chain | platform | not measured | 2.0 s | - |",
        "| peak RSS at 320x240 (every configuration) | | 1100 MB | 1000 MB | FAIL |",
    ]


def test_the_operations_table_keeps_the_costliest_and_what_is_outside_torch():
    profile = OperationProfile([("aten::conv", 10, 0.3), ("aten::add", 4, 0.1), ("aten::mul", 2, 0.05)], 1.0)
    lines = operations_table(profile, count=2).splitlines()
    assert lines[2:] == [
        "| `aten::conv` | 10 | 0.300 | 30% |",
        "| `aten::add` | 4 | 0.100 | 10% |",
        "| outside torch's operations (the sparse solve, Python) | | 0.550 | 55% |",
    ]
