"""The fixture frames measured at every validation (``callbacks.fixtures.FixtureEvaluation``)."""

from __future__ import annotations

from types import SimpleNamespace

import pytest
import torch

from test_priors import small_priors
from transdiff.callbacks.fixtures import FixtureEvaluation
from transdiff.data.cleargrasp import ClearGrasp
from transdiff.metrics.glass import per_glass_errors
from transdiff.models.cleargrasp import ClearGraspBaseline
from transdiff.models.raw import RawDepth
from transdiff.models.task import as_lightning

SIZE = (48, 64)


def _logged(callback: FixtureEvaluation, model, monkeypatch) -> dict[str, float]:
    """What one validation's end logs, the callback set up as a training at SIZE sets it up."""
    task = as_lightning(model)
    logged: dict[str, float] = {}
    monkeypatch.setattr(task, "log_dict", lambda values, **_: logged.update(values))
    callback.setup(SimpleNamespace(datamodule=SimpleNamespace(image_size=SIZE)), task, "fit")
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
        "glass_median_error": float(errors.median()),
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


def test_without_the_fixture_folder_nothing_is_logged(tmp_path, monkeypatch):
    assert _logged(FixtureEvaluation(str(tmp_path / "absent")), RawDepth(), monkeypatch) == {}


def test_a_model_of_the_cached_refined_depth_is_not_measured_and_says_so(fixtures_dir, monkeypatch, caplog):
    """``model=regression model.base=refined`` needs the refined depth of data.refined_cache, which the fixture
    frames have not: a warning, nothing logged, and the validation goes on."""
    from functools import partial

    from transdiff.models.regression import DepthRegression
    from transdiff.models.unet import UNet

    model = DepthRegression(UNet(6, 1, widths=(8, 16)), partial(torch.optim.Adam), base="refined")
    with caplog.at_level("WARNING"):
        assert _logged(FixtureEvaluation(str(fixtures_dir / "cleargrasp")), model, monkeypatch) == {}
    assert "not measured on them" in caplog.text
