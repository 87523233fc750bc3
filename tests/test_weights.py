"""Weights folders (transdiff.weights): export and load give the checkpoint's depth; a changed, missing or foreign
file is refused by name; the shipped weights reproduce their full-precision run."""

from __future__ import annotations

import json
import sys
from importlib.metadata import entry_points

import numpy as np
import pytest
import torch
from omegaconf import OmegaConf
from PIL import Image
from safetensors.torch import load_file

from conftest import run_cli, toy_data_args
from test_infer import infer, plane_scene
from transdiff.configs import upgrade_model_config
from transdiff.experiment import warm_start
from transdiff.io import file_sha256
from transdiff.models.checkpoint import build_model
from transdiff.pipeline import PipelineSettings, TransDiffPipeline
from transdiff.weights import (
    INDEX_FILE,
    REFERENCE_FILE,
    SHIPPED_WEIGHTS,
    WeightsError,
    export_weights,
    load_part,
    read_index,
)

SIZE = (64, 80)


@pytest.fixture(scope="module")
def exported(stage_runs, tmp_path_factory) -> dict:
    checkpoints = stage_runs["checkpoints"]
    parts = {"transdiff": checkpoints["transdiff"], "priors": checkpoints["priors"]}
    base = tmp_path_factory.mktemp("weights")
    return {
        dtype: export_weights(
            parts,
            base / dtype,
            dtype,
            card="# toy",
            extra={"data": "toy", "metrics": {"transdiff": {"rmse": 0.1}}, "commands": {"priors": "train"}},
        )
        for dtype in ("float32", "float16")
    } | {"checkpoints": checkpoints}


def _depth(pipeline: TransDiffPipeline) -> np.ndarray:
    rgb, depth, K = plane_scene(SIZE)
    return pipeline(rgb, depth, K, image_size=SIZE)["depth"]


def test_from_pretrained_gives_the_checkpoints_depth(exported):
    checkpoints = exported["checkpoints"]
    reference = _depth(
        TransDiffPipeline.from_checkpoint(
            checkpoints["transdiff"], checkpoints["priors"], num_inference_steps=2
        )
    )
    full = _depth(TransDiffPipeline.from_pretrained(exported["float32"], num_inference_steps=2))
    np.testing.assert_allclose(full, reference, atol=1e-6)
    half = _depth(TransDiffPipeline.from_pretrained(exported["float16"], num_inference_steps=2))
    assert np.median(np.abs(half - reference)) < 1e-3  # metres
    index = read_index(exported["float16"])
    assert index["data"] == "toy" and index["image_size"] == list(SIZE)
    assert index["parts"]["transdiff"]["model_config"]["refiner"]["priors_checkpoint"] is None
    assert "| transdiff | `transdiff.safetensors` |" in (exported["float16"] / "MODEL_CARD.md").read_text()


def test_eval_of_a_weights_folder_matches_its_checkpoint(exported, toy_root, tmp_path):
    """transdiff-eval weights=<folder> scores the folder's transdiff with its priors, as ckpt_path does the run."""
    fewer = ["++model_overrides.num_inference_steps=2", "++model_overrides.num_samples=1"]
    rmse = {}
    for name, source in {
        "checkpoint": f"ckpt_path={exported['checkpoints']['transdiff']}",
        "weights": f"weights={exported['float32']}",
    }.items():
        run_cli("evaluate", source, *toy_data_args(toy_root), *fewer, f"hydra.run.dir={tmp_path / name}")
        metrics = json.loads((tmp_path / name / "metrics.json").read_text())
        assert metrics["model_config"]["num_inference_steps"] == 2
        rmse[name] = metrics["test"]["transparent"]["overall"]["rmse"]
    assert rmse["weights"] == pytest.approx(rmse["checkpoint"], rel=1e-5)
    both = run_cli(
        "evaluate",
        f"ckpt_path={exported['checkpoints']['transdiff']}",
        f"weights={exported['float32']}",
        *toy_data_args(toy_root),
        f"hydra.run.dir={tmp_path / 'both'}",
        check=False,
    )
    assert both.returncode != 0 and "not both" in both.stderr


def test_the_refined_depth_of_published_priors_is_keyed_by_their_file(exported):
    """A refined-depth cache is checked against its priors by content: a weights folder's priors by their file's
    sha256, a priors checkpoint given in their place by its own."""
    folder, checkpoint = exported["float16"], exported["checkpoints"]["priors"]
    published = TransDiffPipeline.from_pretrained(folder).model.refiner.cache_key(SIZE)["priors"]
    assert published == {"sha256": read_index(folder)["parts"]["priors"]["sha256"]}
    replaced = TransDiffPipeline.from_pretrained(folder, priors_checkpoint=checkpoint).model.refiner
    assert replaced.cache_key(SIZE)["priors"] == {"sha256": file_sha256(checkpoint)}


def test_init_weights_starts_a_training_from_the_published_part_and_refuses_another_architecture(exported):
    folder = exported["float32"]
    config = OmegaConf.create(upgrade_model_config(read_index(folder)["parts"]["transdiff"]["model_config"]))
    model = build_model(config)
    published = load_part(folder, "transdiff").state_dict()
    assert not torch.equal(model.state_dict()["denoiser.out.0.weight"], published["denoiser.out.0.weight"])
    warm_start(model, folder)
    model.setup("fit")  # no autoencoder checkpoint: the published codec, which its denoiser knows, stays
    assert all(torch.equal(model.state_dict()[k], v) for k, v in published.items())
    config.denoiser.channels *= 2
    with pytest.raises(WeightsError, match=f"{folder}: its 'transdiff' part has another architecture"):
        warm_start(build_model(config), folder)


def test_a_changed_missing_or_foreign_weights_file_is_refused_by_name(exported, tmp_path):
    import shutil

    folder = shutil.copytree(exported["float16"], tmp_path / "w")
    file = folder / "priors.safetensors"
    file.write_bytes(file.read_bytes()[:-8] + b"\0" * 8)
    with pytest.raises(
        WeightsError, match=r"priors.safetensors: its sha256 is not the one weights.json records"
    ):
        TransDiffPipeline.from_pretrained(folder)
    file.unlink()
    with pytest.raises(WeightsError, match=r"priors.safetensors: missing; restore it"):
        TransDiffPipeline.from_pretrained(folder)
    index = json.loads((folder / INDEX_FILE).read_text())
    (folder / INDEX_FILE).write_text(json.dumps(index | {"format": 99}))
    with pytest.raises(WeightsError, match="weights format 99, but this version reads format 1"):
        TransDiffPipeline.from_pretrained(folder)
    with pytest.raises(WeightsError, match="has no part 'regression'"):
        load_part(exported["float16"], "regression")
    with pytest.raises(WeightsError, match="is a 'priors' model, expected 'transdiff'"):
        load_part(exported["float16"], "priors", "transdiff")
    with pytest.raises(WeightsError, match="no weights index"):
        TransDiffPipeline.from_pretrained(tmp_path)


def test_export_replaces_one_part_of_a_published_set_and_keeps_the_others_files(
    exported, tmp_path, monkeypatch, capsys
):
    """``transdiff-export --priors <ckpt> --base <folder>``: new priors with the published diffusion."""
    from transdiff.cli import export

    rgb, depth, K = plane_scene(SIZE)
    monkeypatch.setattr(export, "_reference_frame", lambda root: {"rgb": rgb, "raw_depth": depth, "K": K})
    base = exported["float16"]
    priors = exported["checkpoints"]["priors"]
    out = export.main(["--priors", str(priors), "--base", str(base), "--out", str(tmp_path / "new")])
    old, new = read_index(base), read_index(out)
    assert new["parts"]["transdiff"] == old["parts"]["transdiff"]
    kept, published = ((folder / "transdiff.safetensors").read_bytes() for folder in (out, base))
    assert kept == published
    # another dtype writes the part anew, from the same weights
    wider = export.main(
        ["--priors", str(priors), "--base", str(base), "--dtype", "float32", "--out", str(tmp_path / "f32")]
    )
    kept, published = (load_file(str(folder / "transdiff.safetensors")) for folder in (wider, base))
    assert kept.keys() == published.keys() and all(kept[k].dtype == torch.float32 for k in kept)
    assert all(torch.equal(kept[k], published[k].float()) for k in kept)
    assert (
        read_index(wider)["parts"]["transdiff"]["source_checkpoint"]
        == old["parts"]["transdiff"]["source_checkpoint"]
    )
    assert new["parts"]["priors"]["source_checkpoint"] == str(priors)
    assert new["sources"] == {"priors": str(priors), "transdiff": str(base)}
    assert new["data"] == "toy"  # the base's records stay, but not the figures and commands of its models
    assert "metrics" not in new and "commands" not in new
    same = read_index(export.main(["--base", str(base), "--out", str(tmp_path / "same")]))
    assert same["metrics"] == old["metrics"] and same["commands"] == old["commands"]  # no part replaced
    # the card is the base's (no log of replacements: weights.json's sources say what replaced which part)
    card = (out / "MODEL_CARD.md").read_text()
    assert card.startswith("# toy") and card.count("## Files") == 1
    # a card of its own replaces it, and the settings it records can be set
    text = tmp_path / "card.md"
    text.write_text("# Mine\n\nTrained longer: mask IoU 0.95.\n")
    again = export.main(
        ["--transdiff", str(exported["checkpoints"]["transdiff"]), "--base", str(out), "--card", str(text),
         "--pipeline", "glass_median_px=3", "keep_raw_outside_mask=true", "--out", str(tmp_path / "again")]
    )  # fmt: skip
    card = (again / "MODEL_CARD.md").read_text()
    assert card.startswith("# Mine\n\nTrained longer") and card.count("## Files") == 1
    assert read_index(again)["pipeline"] | {"precision": "32"} == {
        "num_inference_steps": None, "num_samples": None, "eta": 0.0, "keep_raw_outside_mask": True,
        "keep_raw_margin_px": None, "glass_median_px": 3, "precision": "32", "uncertainty": True,
    }  # fmt: skip
    with pytest.raises(SystemExit):
        export.main(["--base", str(out), "--pipeline", "glass_median=3", "--out", str(tmp_path / "typo")])
    assert "unknown pipeline setting(s) ['glass_median']" in capsys.readouterr().err
    # a published set is not overwritten by another export unless asked
    with pytest.raises(SystemExit):
        export.main(["--priors", str(priors), "--base", str(base), "--out", str(out)])
    assert "already holds a published set" in capsys.readouterr().err
    # the command as the shell runs it (the installed console script) exits 0: make weights goes on
    (script,) = [e for e in entry_points(group="console_scripts") if e.name == "transdiff-export"]
    monkeypatch.setattr(sys, "argv", ["transdiff-export", "--priors", str(priors), "--base", str(base), "--out",
                                      str(tmp_path / "command")])  # fmt: skip
    with pytest.raises(SystemExit) as exit_status:
        sys.exit(script.load()())
    assert exit_status.value.code is None and read_index(tmp_path / "command")["sources"]["priors"] == str(
        priors
    )
    replaced = export.main(["--priors", str(priors), "--base", str(base), "--out", str(out), "--replace"])
    assert read_index(replaced)["parts"]["priors"]["source_checkpoint"] == str(priors)
    # the reference is the published diffusion with the new full-precision priors; the folder reproduces it
    reference = np.load(out / REFERENCE_FILE)
    pipeline = TransDiffPipeline.from_pretrained(
        out, num_inference_steps=export.REFERENCE_STEPS, num_samples=1
    )
    assert np.median(np.abs(pipeline(rgb, depth, K)["depth"] - reference["depth"])) < 1e-3


@pytest.mark.skipif(
    not (SHIPPED_WEIGHTS / INDEX_FILE).is_file(), reason=f"no shipped weights in {SHIPPED_WEIGHTS}"
)
def test_the_shipped_half_precision_weights_give_their_full_precision_depth():
    """``reference.npz`` holds the full-precision model's depth on a test frame, written at export: the model's
    own (the pipeline's default settings, not the folder's recommended post-processing, which keeps the sensor's
    depth off the glass)."""
    reference = np.load(SHIPPED_WEIGHTS / REFERENCE_FILE)
    pipeline = TransDiffPipeline.from_pretrained(
        settings=PipelineSettings(num_samples=1, num_inference_steps=int(reference["num_inference_steps"]))
    )
    rgb, depth, K = (reference[k] for k in ("rgb", "raw_depth", "K"))
    completed = pipeline(rgb, depth, K)["depth"]
    assert np.median(np.abs(completed - reference["depth"])) < 1e-3  # metres


def frame_files(folder, size=(48, 64)) -> list:
    """``--rgb --depth --fx --fy --cx --cy`` of the plane scene, written into ``folder``."""
    rgb, depth, K = plane_scene(size)
    np.save(folder / "depth.npy", depth)
    Image.fromarray(rgb).save(folder / "rgb.png")
    intrinsics = ["--fx", K[0, 0], "--fy", K[1, 1], "--cx", K[0, 2], "--cy", K[1, 2]]
    return ["--rgb", folder / "rgb.png", "--depth", folder / "depth.npy", *map(str, intrinsics)]


def test_infer_runs_from_a_weights_folder_and_refuses_a_priors_checkpoint_without_its_model(
    exported, tmp_path, capsys
):
    source = frame_files(tmp_path)
    out = tmp_path / "out"
    status, text = infer(
        capsys, "--weights", exported["float16"], *source, "--out", out, "--num-inference-steps", "2"
    )
    assert status == 0, text
    summary = json.loads((out / "frame.json").read_text())
    assert summary["weights"] == str(exported["float16"]) and summary["checkpoint"] is None
    assert np.isfinite(np.load(out / "depth.npy")).all()
    status, text = infer(capsys, "--priors-checkpoint", source[1], *source, "--out", tmp_path / "o2")
    assert status == 2 and "--priors-checkpoint goes with --checkpoint" in text


@pytest.mark.skipif(
    not (SHIPPED_WEIGHTS / INDEX_FILE).is_file(), reason=f"no shipped weights in {SHIPPED_WEIGHTS}"
)
def test_infer_with_no_model_flag_uses_the_shipped_weights(tmp_path):
    """As a new user runs it: no checkpoint, a frame of another size than the weights' 320x240."""
    out = tmp_path / "out"
    run_cli("infer", *frame_files(tmp_path, (96, 128)), "--out", out)
    assert json.loads((out / "frame.json").read_text())["weights"] == str(SHIPPED_WEIGHTS)
    completed = np.load(out / "depth.npy")
    assert completed.shape == (96, 128) and np.isfinite(completed).all()


@pytest.mark.skipif(
    not (SHIPPED_WEIGHTS / INDEX_FILE).is_file(), reason=f"no shipped weights in {SHIPPED_WEIGHTS}"
)
def test_infer_on_the_real_cleargrasp_frame_with_the_shipped_weights(fixtures_dir, tmp_path):
    """The README's first command on ClearGrasp's real D435 frame (1280x720): every output, no model flag."""
    folder = fixtures_dir / "cleargrasp" / "real-val" / "d435"
    sample = "000000153"
    out = tmp_path / "out"
    run_cli(
        "infer",
        "--rgb", folder / f"{sample}-transparent-rgb-img.jpg",
        "--depth", folder / f"{sample}-transparent-depth-img.exr",
        "--intrinsics", folder / "camera_intrinsics.yaml",
        "--out", out, "--grasps",
    )  # fmt: skip
    names = {p.name for p in out.iterdir()}
    assert {"depth.png", "depth.exr", "depth.npy", "uncertainty.npy", "cloud.ply", "panel.png"} <= names
    assert {"grasps.json", "frame.json"} <= names
    depth = np.load(out / "depth.npy")
    assert depth.shape == (720, 1280) and np.isfinite(depth).all()


@pytest.mark.skipif(
    not (SHIPPED_WEIGHTS / INDEX_FILE).is_file(), reason=f"no shipped weights in {SHIPPED_WEIGHTS}"
)
def test_a_priors_checkpoint_replaces_the_shipped_priors_of_the_grasp_source(stage_runs):
    """``transdiff-grasp method=transdiff checkpoints.priors=<ckpt>``: a priors run with the shipped diffusion."""
    from transdiff.grasp.sources import build_source
    from transdiff.models.checkpoint import model_from_checkpoint

    checkpoint = stage_runs["checkpoints"]["priors"]
    priors = build_source("transdiff", priors_checkpoint=checkpoint).pipeline.model.refiner.priors
    expected = model_from_checkpoint(checkpoint).state_dict()
    assert priors.state_dict().keys() == expected.keys()
    assert all(torch.equal(v, expected[k]) for k, v in priors.state_dict().items())
    with pytest.raises(FileNotFoundError, match="checkpoints.priors=missing.ckpt does not exist"):
        build_source("transdiff", priors_checkpoint="missing.ckpt")
