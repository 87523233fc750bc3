"""The refined-depth cache: what it stores, resuming, and refusing a cache made by other priors or settings."""

from __future__ import annotations

import json
from functools import partial

import numpy as np
import pytest
import torch

from conftest import run_cli
from transdiff.data.cleargrasp import ClearGrasp
from transdiff.data.datamodule import DepthDataModule
from transdiff.data.refined_cache import (
    RefinedDepthCache,
    RefinedDepthChoice,
    StaleCacheError,
)
from transdiff.io import file_sha256, safe_name
from transdiff.models.cleargrasp import ClearGraspBaseline
from transdiff.refine import build_cache


def _oracle(**settings) -> ClearGraspBaseline:
    return ClearGraspBaseline(oracle=True, **settings)


def test_cache_holds_the_refined_depth_and_priors_and_resumes(toy_root, tmp_path):
    dataset = ClearGrasp(toy_root, "test", image_size=(64, 80))
    model = _oracle()
    counts = build_cache(model, [dataset], tmp_path / "cache", batch_size=3)
    assert counts == {"computed": 4, "skipped": 0}
    cache = RefinedDepthCache(tmp_path / "cache", model.cache_key((64, 80)))
    batch = torch.utils.data.default_collate([dataset[i] for i in range(len(dataset))])
    expected = model.refine(batch)
    for i, sample_id in enumerate(batch["sample_id"]):
        stored = cache[sample_id]
        np.testing.assert_allclose(stored["depth"], expected["depth"][i, 0].numpy(), atol=1e-6)
        assert stored["boundary_prob"].shape == (3, 64, 80) and stored["normals"].shape == (3, 64, 80)
        # the uncertainty in half precision, and what a loader adds to a sample
        np.testing.assert_allclose(
            stored["uncertainty"], expected["uncertainty"][i, 0].numpy(), rtol=1e-3, atol=1e-6
        )
        conditioning = cache.conditioning(sample_id)
        assert set(conditioning) == {"refined_depth", "refined_uncertainty"}
        np.testing.assert_array_equal(conditioning["refined_depth"], stored["depth"])
        # the glass got depth back: the raw holes on the mask are filled
        glass = batch["mask"][i, 0].numpy() & (batch["gt_depth"][i, 0].numpy() > 0)
        assert (stored["depth"][glass] > 0).all()
    (tmp_path / "cache" / f"{safe_name(batch['sample_id'][0])}.npz").unlink()  # as if interrupted
    assert build_cache(model, [dataset], tmp_path / "cache") == {"computed": 1, "skipped": 3}
    with pytest.raises(KeyError, match="not in the refined-depth cache"):
        cache["no/such/sample"]


def test_a_cache_of_part_of_the_train_split_holds_just_those_frames(toy_root, tmp_path):
    """What ``transdiff-refine data.train_frames=[8,12]`` builds: the denoiser's held-apart train frames only."""
    dataset = ClearGrasp(toy_root, "train", image_size=(64, 80))
    held_apart = torch.utils.data.Subset(dataset, range(8, 12))
    assert build_cache(_oracle(), [held_apart], tmp_path / "cache") == {"computed": 4, "skipped": 0}
    stored = sorted(p.stem for p in (tmp_path / "cache").glob("*.npz"))
    assert stored == sorted(safe_name(dataset.frames[i].sample_id) for i in range(8, 12))


def test_a_cache_made_with_other_settings_or_priors_is_refused(toy_root, tmp_path):
    dataset = ClearGrasp(toy_root, "val", image_size=(64, 80))
    build_cache(_oracle(), [dataset], tmp_path / "cache")
    other = _oracle(min_boundary_weight=0.05)
    with pytest.raises(StaleCacheError, match="other min_boundary_weight"):
        RefinedDepthCache(tmp_path / "cache", other.cache_key((64, 80)))
    with pytest.raises(StaleCacheError, match="overwrite=true"):
        build_cache(other, [dataset], tmp_path / "cache")
    assert build_cache(other, [dataset], tmp_path / "cache", overwrite=True)["computed"] == len(dataset)
    RefinedDepthCache(tmp_path / "cache", other.cache_key((64, 80)))
    with pytest.raises(StaleCacheError, match="other image_size"):
        RefinedDepthCache(tmp_path / "cache", other.cache_key((32, 40)))
    # learned priors are keyed by the checkpoint's content: a retrained file under the same name is another key
    checkpoint = tmp_path / "priors.ckpt"
    checkpoint.write_bytes(b"weights one")
    first = file_sha256(checkpoint)
    checkpoint.write_bytes(b"weights two")
    assert file_sha256(checkpoint) != first


def test_the_refine_command_builds_a_cache_of_the_train_frames_it_names(toy_root, tmp_path):
    run_cli(
        "refine",
        "model=cleargrasp_oracle",
        "data=cleargrasp",
        f"data.root={toy_root}",
        "data.image_size=[64,80]",
        "data.train_frames=[10,12]",
        "splits=[train,val]",
        f"out_dir={tmp_path / 'cache'}",
        f"hydra.run.dir={tmp_path / 'run'}",
    )
    train, val = (ClearGrasp(toy_root, split, image_size=(64, 80)) for split in ("train", "val"))
    expected = [train.frames[10], train.frames[11], *val.frames]  # 2 of the 12 train frames, all 4 of val
    stored = sorted(p.stem for p in (tmp_path / "cache").glob("*.npz"))
    assert stored == sorted(safe_name(f.sample_id) for f in expected)
    assert (tmp_path / "cache" / "key.json").is_file()


def test_the_refined_uncertainty_is_taken_within_its_band_of_the_predicted_glass(toy_root):
    """``uncertainty_band_px``: the energy's looseness near the glass (the oracle's mask here), none far from it,
    where a hole in the raw depth (made here in a corner) is filled but is no glass."""
    batch = torch.utils.data.default_collate([ClearGrasp(toy_root, "test", image_size=(64, 80))[0]])
    batch["raw_depth"][..., :8, :8] = 0.0
    assert not batch["mask"][..., :16, :16].any()
    everywhere = _oracle(uncertainty_band_px=0).refine(batch)["uncertainty"][0, 0]
    banded = _oracle(uncertainty_band_px=2).refine(batch)["uncertainty"][0, 0]
    assert everywhere[:8, :8].min() > 0 and not banded[:8, :8].any()
    glass = batch["mask"][0, 0]
    assert banded[glass].median() > 0.3 * everywhere[glass].median()
    assert _oracle(uncertainty_band_px=2).cache_key((64, 80)) != _oracle(uncertainty_band_px=0).cache_key(
        (64, 80)
    )


def test_a_train_frame_draws_its_condition_from_the_caches_of_several_priors(toy_root, tmp_path):
    """``data.train_refined_caches``: the same train frame with another priors' refined depth (here the oracle's
    shifted by 1 m, under another priors key), val with ``refined_cache``'s only; a cache made by other settings
    than the others is refused."""
    train = ClearGrasp(toy_root, "train", image_size=(64, 80))
    build_cache(_oracle(), [train], tmp_path / "a")
    other = tmp_path / "b"
    other.mkdir()
    key = json.loads((tmp_path / "a" / "key.json").read_text())
    (other / "key.json").write_text(json.dumps({**key, "priors": {"sha256": "0" * 64}}))
    for path in (tmp_path / "a").glob("*.npz"):
        with np.load(path) as data:
            np.savez(other / path.name, **{**data, "depth": data["depth"] + 1.0})
    module = DepthDataModule(
        partial(ClearGrasp),
        str(toy_root),
        image_size=(64, 80),
        refined_cache=str(tmp_path / "a"),
        train_refined_caches=[str(other)],
    )
    sample_id = train.frames[0].sample_id
    first = RefinedDepthCache(tmp_path / "a").conditioning(sample_id)["refined_depth"]
    torch.manual_seed(0)
    drawn = [module.split("train")[0]["refined_depth"][0].numpy() for _ in range(40)]
    shifted = [bool(np.allclose(d, first + 1.0)) for d in drawn]
    assert all(s or np.allclose(d, first) for s, d in zip(shifted, drawn, strict=True))
    assert 5 < sum(shifted) < 35  # both caches drawn, about half each
    val = module.split("val")
    assert isinstance(val.refined, RefinedDepthCache) and val.refined.directory == tmp_path / "a"

    (other / "key.json").write_text(
        json.dumps({**key, "priors": {"sha256": "0" * 64}, "mask_dilation_px": 9})
    )
    with pytest.raises(StaleCacheError, match="other mask_dilation_px"):
        RefinedDepthChoice([RefinedDepthCache(tmp_path / "a"), RefinedDepthCache(other)])
    with pytest.raises(ValueError, match="data.refined_cache"):
        DepthDataModule(partial(ClearGrasp), str(toy_root), train_refined_caches=[str(other)])
