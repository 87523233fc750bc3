"""The depth methods of the grasp benchmark behind one interface: an :class:`Observation` in, depth out.

- ``raw``: the sensor's depth as it is (holes and see-through depth on the glass);
- ``ground_truth``: the exact depth (the oracle: what the planner and the gripper can do with perfect depth);
Without a checkpoint, the learned methods load the default weights (:func:`transdiff.weights.default_weights`).

- ``regression``: any depth-model checkpoint (:func:`transdiff.experiment.model_from_checkpoint`, then
  ``predict_depth``), e.g. the regression baseline's;
- ``cleargrasp``: ClearGrasp's pipeline (priors from a GeometryPriors checkpoint, then global optimization);
- ``transdiff``: :class:`transdiff.pipeline.TransDiffPipeline` (the weights' recommended settings, or a
  checkpoint's), which also gives the uncertainty (the refined depth's, with the spread of the chains when it
  draws several).

:func:`as_source` also wraps live objects: a :class:`TransDiffPipeline`, a TransDiff model being trained (the
rollout callback: wrapped in a pipeline of the given settings), any other
:class:`~transdiff.models.base.DepthCompletionModel`, or a source itself.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from transdiff.grasp.observe import Observation
from transdiff.weights import load_part

METHODS = ("raw", "ground_truth", "regression", "cleargrasp", "transdiff")


@dataclass
class DepthEstimate:
    depth: np.ndarray  # (H, W) metres, 0 = missing
    uncertainty: np.ndarray | None = (
        None  # (H, W) metres (TransDiff: the refined depth's and the chains' spread)
    )
    seconds: float = 0.0


class DepthSource:
    """A depth method: ``source(observation) -> DepthEstimate``. ``needs_rgb`` says whether it looks at the RGB
    (the benchmark skips the path tracing for sources that do not)."""

    name = "source"
    needs_rgb = False

    def __call__(self, observation: Observation) -> DepthEstimate:
        started = time.perf_counter()
        estimate = self.estimate(observation)
        estimate.seconds = time.perf_counter() - started
        return estimate

    def estimate(self, observation: Observation) -> DepthEstimate:
        raise NotImplementedError


class RawSource(DepthSource):
    name = "raw"

    def estimate(self, observation: Observation) -> DepthEstimate:
        return DepthEstimate(observation.raw_depth.copy())


class GroundTruthSource(DepthSource):
    name = "ground_truth"

    def estimate(self, observation: Observation) -> DepthEstimate:
        return DepthEstimate(observation.gt_depth.copy())


def _numpy_map(tensor: torch.Tensor, size: tuple[int, int]) -> np.ndarray:
    """(1, 1, h, w) or (1, h, w) -> (H, W) float32, nearest-neighbour resized to the observation if needed."""
    tensor = tensor.detach().float().reshape(1, 1, *tensor.shape[-2:])
    if tuple(tensor.shape[-2:]) != tuple(size):
        tensor = F.interpolate(tensor, size=size, mode="nearest-exact")
    return tensor[0, 0].cpu().numpy()


class ModelSource(DepthSource):
    """A :class:`~transdiff.models.base.DepthCompletionModel`: ``predict_depth`` on the observation's batch, in
    eval mode without gradients (the model's mode is put back afterwards, so a model being trained can be used)."""

    needs_rgb = True

    def __init__(self, model, name: str = "model", device: str | torch.device | None = None):
        self.model, self.name = model, name
        self.device = torch.device(device) if device is not None else None

    def _device(self) -> torch.device:
        if self.device is not None:
            return self.device
        parameter = next(iter(self.model.parameters()), None)
        return parameter.device if parameter is not None else torch.device("cpu")

    def estimate(self, observation: Observation) -> DepthEstimate:
        device = self._device()
        batch = {
            k: v.to(device) if isinstance(v, torch.Tensor) else v for k, v in observation.batch().items()
        }
        training = self.model.training
        self.model.eval()
        try:
            with torch.no_grad():
                depth = self.model.predict_depth(batch)
        finally:
            self.model.train(training)
        return DepthEstimate(_numpy_map(depth, observation.raw_depth.shape))


class PipelineSource(DepthSource):
    """A :class:`~transdiff.pipeline.TransDiffPipeline`, its chains seeded per observation (``seed``)."""

    needs_rgb = True

    def __init__(self, pipeline, name: str = "transdiff", seed: int = 0):
        self.pipeline, self.name, self.seed = pipeline, name, seed

    def estimate(self, observation: Observation) -> DepthEstimate:
        generator = torch.Generator(device=self.pipeline.device).manual_seed(self.seed)
        out = self.pipeline.run_batch(observation.batch(), generator=generator)
        size = observation.raw_depth.shape
        uncertainty = out.get("uncertainty")
        return DepthEstimate(
            _numpy_map(out["depth"], size), None if uncertainty is None else _numpy_map(uncertainty, size)
        )


def _require_file(path: str, what: str, key: str) -> Path:
    file = Path(path)
    if not file.is_file():
        raise FileNotFoundError(f"method={what}: {key}={path} does not exist")
    return file


def build_source(
    method: str,
    checkpoint: str | None = None,
    priors_checkpoint: str | None = None,
    device: str = "cpu",
    pipeline_options: Mapping | None = None,
) -> DepthSource:
    """The depth source named ``method`` (one of :data:`METHODS`), with a clear error for a missing input;
    ``pipeline_options`` are TransDiff's :class:`~transdiff.pipeline.PipelineSettings` fields that depart from
    the weights' (or the checkpoint's) settings (a ``None`` value: not departing)."""
    pipeline_options = dict(pipeline_options or {})
    if method == "raw":
        return RawSource()
    if method == "ground_truth":
        return GroundTruthSource()
    if method == "regression":
        from transdiff.models.base import DepthCompletionModel
        from transdiff.models.checkpoint import model_from_checkpoint

        if checkpoint:
            model = model_from_checkpoint(_require_file(checkpoint, method, "sources.regression.checkpoint"))
        else:
            model = load_part(None, "regression")
        if not isinstance(model, DepthCompletionModel):
            raise TypeError(f"{checkpoint}: holds a {type(model).__name__}, not a depth-completion model")
        return ModelSource(model.to(device), name="regression", device=device)
    if method == "cleargrasp":
        from transdiff.models.cleargrasp import ClearGraspBaseline

        if priors_checkpoint:
            file = _require_file(priors_checkpoint, method, "checkpoints.priors")
            model = ClearGraspBaseline(priors_checkpoint=str(file))
            model.setup("predict")  # loads the priors network now, so a bad checkpoint fails here
        else:
            model = ClearGraspBaseline()
            model.use_priors(load_part(None, "priors"))
        return ModelSource(model.to(device), name="cleargrasp", device=device)
    if method == "transdiff":
        from transdiff.pipeline import TransDiffPipeline

        if priors_checkpoint:
            priors_checkpoint = str(_require_file(priors_checkpoint, method, "checkpoints.priors"))

        if checkpoint:
            file = _require_file(checkpoint, method, "sources.transdiff.checkpoint")
            pipeline = TransDiffPipeline.from_checkpoint(
                file, priors_checkpoint or None, device, **pipeline_options
            )
        else:
            pipeline = TransDiffPipeline.from_pretrained(
                None, device, priors_checkpoint=priors_checkpoint or None, **pipeline_options
            )
        return PipelineSource(pipeline, name="transdiff")
    raise ValueError(f"unknown grasp depth method {method!r}; choose one of: {', '.join(METHODS)}")


def as_source(obj, name: str | None = None, pipeline_options: Mapping | None = None) -> DepthSource:
    """A :class:`DepthSource` for a source, a method name, a TransDiffPipeline, a TransDiff model (run by a
    pipeline of ``pipeline_options``) or another depth model."""
    if isinstance(obj, DepthSource):
        return obj
    if isinstance(obj, str):
        return build_source(obj, pipeline_options=pipeline_options)
    from transdiff.models.base import DepthCompletionModel
    from transdiff.models.transdiff import TransDiff
    from transdiff.pipeline import TransDiffPipeline

    if isinstance(obj, TransDiff):
        obj = TransDiffPipeline(obj, **dict(pipeline_options or {}))
    if isinstance(obj, TransDiffPipeline):
        return PipelineSource(obj, name=name or "transdiff")
    if isinstance(obj, DepthCompletionModel):
        return ModelSource(obj, name=name or type(obj).__name__)
    raise TypeError(
        f"cannot use a {type(obj).__name__} as a depth source: pass a DepthSource, a method name, a "
        "TransDiffPipeline or a depth-completion model"
    )
