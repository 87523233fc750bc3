"""The fixture frames measured at every validation (``callbacks.fixtures.FixtureEvaluation``)."""

from __future__ import annotations

import json
from functools import partial
from pathlib import Path
from types import SimpleNamespace

import pytest
import torch

from test_priors import small_priors
from transdiff.callbacks.fixtures import FixtureEvaluation
from transdiff.data.cleargrasp import ClearGrasp
from transdiff.metrics.glass import per_glass_errors
from transdiff.models.cleargrasp import ClearGraspBaseline
from transdiff.models.raw import RawDepth
from transdiff.models.regression import DepthRegression
from transdiff.models.task import as_lightning
from transdiff.models.unet import UNet

SIZE = (48, 64)
#: the published priors, small enough to run on two fixture frames at SIZE
PRIORS = Path(__file__).parents[1] / "weights" / "candidates" / "priors-lite0-dice-seed7-462.ckpt"


def _logged(
    callback: FixtureEvaluation, model, monkeypatch, refined_cache: str | None = None
) -> dict[str, float]:
    """What one validation's end logs, the callback set up as a training at SIZE (on ``refined_cache``) sets
    it up."""
    task = as_lightning(model)
    logged: dict[str, float] = {}
    monkeypatch.setattr(task, "log_dict", lambda values, **_: logged.update(values))
    datamodule = SimpleNamespace(image_size=SIZE, refined_cache=refined_cache)
    callback.setup(SimpleNamespace(datamodule=datamodule), task, "fit")
    callback.on_validation_epoch_end(SimpleNamespace(sanity_checking=False), task)
    return logged


def _frame(fixtures_dir, subset: str) -> dict:
    sample = ClearGrasp(fixtures_dir / "cleargrasp", "test", SIZE, subsets=[subset])[0]
    return {k: v[None] if torch.is_tensor(v) else [v] for k, v in sample.items()}


def _expected(depth: torch.Tensor, frame: dict) -> dict[str, float]:
    glass = (frame["mask"] > 0.5) & (frame["gt_depth"] > 0)
    errors = per_glass_errors(depth, frame["gt_depth"], frame["glass_ids"])[0]
    return {
        "rmse": float(((depth - frame["gt_depth"])[glass] ** 2).mean().sqrt()),
        "glass_median_error": float(torch.quantile(errors, 0.5)),
    }


def test_a_depth_model_is_measured_on_each_fixture_frame(fixtures_dir, monkeypatch):
    logged = _logged(FixtureEvaluation(str(fixtures_dir / "cleargrasp")), RawDepth(), monkeypatch)
    for name, subset in (("real", "real-*"), ("blender", "synthetic-*")):
        frame = _frame(fixtures_dir, subset)
        for key, value in _expected(frame["raw_depth"], frame).items():
            assert logged[f"fixtures/{name}/{key}"] == pytest.approx(value, rel=1e-5), (name, key)
    # the raw sensor on glass: tens of centimetres off (holes read as 0, the table behind)
    assert logged["fixtures/real/rmse"] > 0.1


def test_priors_are_measured_by_the_depth_completed_from_them(fixtures_dir, monkeypatch):
    torch.manual_seed(0)
    priors = small_priors().eval()
    logged = _logged(FixtureEvaluation(str(fixtures_dir / "cleargrasp")), priors, monkeypatch)
    refiner = ClearGraspBaseline(uncertainty_modes=0)
    refiner.use_priors(small_priors().eval())
    refiner.priors.load_state_dict(priors.state_dict())
    frame = _frame(fixtures_dir, "real-*")
    with torch.no_grad():
        expected = _expected(refiner.predict_depth(frame), frame)
    assert logged["fixtures/real/rmse"] == pytest.approx(expected["rmse"], rel=1e-5)
    assert logged["fixtures/real/glass_median_error"] == pytest.approx(
        expected["glass_median_error"], rel=1e-5
    )
    # the training model is left as it was: trainable
    assert all(p.requires_grad for p in priors.parameters())


class _OffGlass(RawDepth):
    """The ground truth, 2 cm too far on the glass, and wrong by metres off it (which no figure may count)."""

    def predict_depth(self, batch: dict) -> torch.Tensor:
        glass = batch["mask"] > 0.5
        return torch.where(glass, batch["gt_depth"] + 0.02, batch["gt_depth"] + 3.0)


def test_the_figures_are_those_of_a_known_error(fixtures_dir, monkeypatch):
    logged = _logged(FixtureEvaluation(str(fixtures_dir / "cleargrasp")), _OffGlass(), monkeypatch)
    assert set(logged) == {
        f"fixtures/{n}/{k}" for n in ("real", "blender") for k in ("rmse", "glass_median_error")
    }
    assert all(value == pytest.approx(0.02, abs=1e-6) for value in logged.values()), logged


class _ByGlass(RawDepth):
    """The ground truth, each glass too far by its id in centimetres."""

    def predict_depth(self, batch: dict) -> torch.Tensor:
        return batch["gt_depth"] + 0.01 * batch["glass_ids"]


def test_the_median_of_two_glasses_is_their_mean(fixtures_dir, monkeypatch):
    """The real frame's two glasses 1 and 2 cm off: its figure is 1.5 cm, as every report's median, not the
    lower of the two (the Blender frame's three: the middle one, 2 cm)."""
    assert _frame(fixtures_dir, "real-*")["glass_ids"].unique().tolist() == [0, 1, 2]
    logged = _logged(FixtureEvaluation(str(fixtures_dir / "cleargrasp")), _ByGlass(), monkeypatch)
    assert logged["fixtures/real/glass_median_error"] == pytest.approx(0.015, abs=1e-6)
    assert logged["fixtures/blender/glass_median_error"] == pytest.approx(0.02, abs=1e-6)


def test_without_the_fixture_folder_nothing_is_logged(tmp_path, monkeypatch):
    assert _logged(FixtureEvaluation(str(tmp_path / "absent")), RawDepth(), monkeypatch) == {}


def _refined_depth_model() -> DepthRegression:
    """``model=regression model.base=refined`` with a head that is not zero: its depth is not its condition."""
    torch.manual_seed(0)
    model = DepthRegression(UNet(6, 1, widths=(8, 16)), partial(torch.optim.Adam), base="refined")
    torch.nn.init.normal_(model.net.head.weight, std=0.05)
    return model.eval()


def _cache(folder: Path, key: dict) -> str:
    folder.mkdir()
    (folder / "key.json").write_text(json.dumps(key))
    return str(folder)


def test_a_model_of_the_cached_refined_depth_corrects_the_refined_depth_of_the_cache_s_priors(
    fixtures_dir, tmp_path, monkeypatch
):
    """``model=regression model.base=refined``: the fixture frames' condition is the refined depth that the
    refiner of data.refined_cache (checkpoints.priors, the default global optimization) gives them."""
    refiner = ClearGraspBaseline(priors_checkpoint=str(PRIORS))  # transdiff-refine's defaults
    cache = _cache(tmp_path / "cache", refiner.cache_key(SIZE))
    model = _refined_depth_model()
    logged = _logged(
        FixtureEvaluation(str(fixtures_dir / "cleargrasp"), str(PRIORS)), model, monkeypatch, cache
    )
    for name, subset in (("real", "real-*"), ("blender", "synthetic-*")):
        frame = _frame(fixtures_dir, subset)
        with torch.no_grad():
            refined = refiner.predict_depth(frame)
            depth = model.predict_depth(frame | {"refined_depth": refined})
        assert not torch.allclose(depth, refined)
        for key, value in _expected(depth, frame).items():
            assert logged[f"fixtures/{name}/{key}"] == pytest.approx(value, rel=1e-5), (name, key)


@pytest.mark.parametrize("priors", [None, str(PRIORS)])
def test_a_model_of_the_cached_refined_depth_without_its_refiner_is_not_measured_and_says_why(
    priors, fixtures_dir, tmp_path, monkeypatch, caplog
):
    """No checkpoints.priors, or priors and settings other than those that made data.refined_cache: the
    fixtures' condition would not be the training's, so a warning says why, nothing is logged, and the
    validation goes on."""
    other = ClearGraspBaseline(priors_checkpoint=str(PRIORS), delete_threshold=0.3).cache_key(SIZE)
    cache = _cache(tmp_path / "cache", other)
    callback = FixtureEvaluation(str(fixtures_dir / "cleargrasp"), priors)
    with caplog.at_level("WARNING"):
        assert _logged(callback, _refined_depth_model(), monkeypatch, cache) == {}
    assert "not measured on them" in caplog.text
    assert (
        "checkpoints.priors=" if priors is None else "cache was made with other delete_threshold"
    ) in caplog.text
