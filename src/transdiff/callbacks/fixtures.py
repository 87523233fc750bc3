"""Frames nobody here rendered, measured at every validation: the foreign-frame figure beside the synthetic one.

Our renders are a proxy; what users run on is a real camera's frame. The public-format fixture frames (a real
ClearGrasp D435 frame and a ClearGrasp Blender render, ``../shared/fixtures/cleargrasp`` beside the checkout) are
few, so they decide nothing alone, but a training whose synthetic validation improves while they get worse is
learning our renders: this callback puts both in the same log, every validation.
"""

from __future__ import annotations

import copy
import logging
from pathlib import Path

import lightning as L
import torch
from torch.utils.data import DataLoader

from transdiff.metrics.depth import per_image_metrics, summarize
from transdiff.metrics.glass import per_glass_errors, summarize_glasses

log = logging.getLogger(__name__)

#: the fixture frames by the name they are logged under, and the ClearGrasp subsets that hold them
FRAMES = {"real": "real-*", "blender": "synthetic-*"}
LOG_GROUP = "fixtures"


class FixtureEvaluation(L.Callback):
    """At the end of every validation, the model's depth on each fixture frame: ``fixtures/<frame>/rmse``
    (transparent pixels, metres; a mean over the frame's images, as the test metrics) and
    ``fixtures/<frame>/glass_median_error`` (the median over its glasses of each glass's median |error|, metres).
    A priors training is measured by the depth the global optimization completes from its priors (ClearGrasp-style,
    as the later stages use them).

    ``root``: the ClearGrasp-format folder; where it is missing the callback says so once and logs nothing, as
    for a frame without labelled glass. A model that corrects a cached refined depth (``model=regression
    model.base=refined``) is given the fixture frames' refined depth, computed once by the refiner that made
    ``data.refined_cache``: ``priors_checkpoint`` (``checkpoints.priors``) under the default global optimization,
    whose cache key must be the cache's; without them the callback says why once and logs nothing.
    """

    def __init__(self, root: str | None, priors_checkpoint: str | None = None):
        super().__init__()
        self.root = Path(root) if root else None
        self.priors_checkpoint = priors_checkpoint
        self.frames: dict[str, list[dict]] = {}
        self.cache: str | None = None

    def setup(self, trainer, pl_module, stage: str) -> None:
        if stage != "fit" or self.frames:
            return
        from transdiff.data.cleargrasp import ClearGrasp

        if self.root is None or not self.root.is_dir():
            log.info("fixture frames: none at %s, so no foreign-frame figures in this training", self.root)
            return
        # at the training frames' size (None: as they are)
        datamodule = getattr(trainer, "datamodule", None)
        size = getattr(datamodule, "image_size", None)
        self.cache = getattr(datamodule, "refined_cache", None)
        for name, subset in FRAMES.items():
            frames = ClearGrasp(self.root, "test", size, subsets=[subset])
            if len(frames):
                self.frames[name] = list(DataLoader(frames, batch_size=len(frames)))

    def _depth_model(self, pl_module):
        """What turns a batch into depth: the model itself, or priors under a global optimization; None for a
        model that needs a cached condition."""
        from transdiff.models.cleargrasp import ClearGraspBaseline
        from transdiff.models.priors import GeometryPriors

        model = getattr(pl_module, "model", pl_module)
        if getattr(model, "base", None) == "refined":
            return model if self._add_refined_depth(pl_module.device) else None
        if not isinstance(model, GeometryPriors):
            return model
        refiner = ClearGraspBaseline(uncertainty_modes=0).to(pl_module.device)
        refiner.use_priors(copy.deepcopy(model), checkpoint=None)  # a copy: use_priors freezes what it takes
        return refiner

    def _add_refined_depth(self, device: torch.device) -> bool:
        """Give every fixture batch the refined depth that the cache's refiner computes (once: the refiner is
        frozen through a denoiser's training); False, with a warning and no more fixture frames, where it
        cannot be known."""
        from transdiff.data.refined_cache import StaleCacheError, check_key
        from transdiff.models.cleargrasp import ClearGraspBaseline

        if all("refined_depth" in batch for batches in self.frames.values() for batch in batches):
            return True
        why = None
        if not self.cache or not self.priors_checkpoint:
            why = "set checkpoints.priors=<the priors data.refined_cache was made with>"
        else:
            refiner = ClearGraspBaseline(priors_checkpoint=self.priors_checkpoint)
            size = tuple(next(iter(self.frames.values()))[0]["rgb"].shape[-2:])
            try:
                check_key(Path(self.cache), refiner.cache_key(size))
            except StaleCacheError as error:
                why = f"not the refiner of checkpoints.priors: {error}"
        if why:
            log.warning(
                "fixture frames: the model corrects the refined depth of data.refined_cache, which these frames "
                "have not: not measured on them (%s)",
                why,
            )
            self.frames = {}
            return False
        refiner = refiner.to(device)
        for batches in self.frames.values():
            for batch in batches:
                on_device = {k: v.to(device) if torch.is_tensor(v) else v for k, v in batch.items()}
                batch["refined_depth"] = refiner.predict_depth(on_device).cpu()
        return True

    @torch.no_grad()
    def on_validation_epoch_end(self, trainer, pl_module) -> None:
        if not self.frames or trainer.sanity_checking:
            return
        model = self._depth_model(pl_module)
        if model is None:
            return
        device = pl_module.device
        for name, batches in self.frames.items():
            values, counted, glasses = [], [], []
            for batch in batches:
                batch = {k: v.to(device) if torch.is_tensor(v) else v for k, v in batch.items()}
                depth = model.predict_depth(batch).float().cpu()
                gt = batch["gt_depth"].cpu()
                frame_values, frame_counted = per_image_metrics(depth, gt, batch["mask"].cpu() > 0.5)
                values.append(frame_values)
                counted.append(frame_counted)
                glasses.append(per_glass_errors(depth, gt, batch["glass_ids"].cpu())[0])
            summary = summarize(torch.cat(values), torch.cat(counted))
            if not summary["num_images"]:  # no labelled glass: a 0 logged would read as perfect
                continue
            logged = {"rmse": summary["rmse"]}
            errors = torch.cat(glasses)
            if len(errors):  # the median of an even count is the mean of the middle two, as in every report
                glass_summary = summarize_glasses(errors[:, None], torch.ones(len(errors), dtype=torch.bool))
                logged["glass_median_error"] = glass_summary["median_error"]
            pl_module.log_dict({f"{LOG_GROUP}/{name}/{k}": v for k, v in logged.items()}, rank_zero_only=True)
