"""Depth metrics of validation and test loops, logged to every logger and kept for ``metrics.json``."""

from __future__ import annotations

import lightning as L
from lightning.pytorch.utilities import rank_zero_info

from transdiff.metrics.depth import METRIC_NAMES, DepthMetrics


def _subset_names(dataloaders) -> list[str]:
    loader = dataloaders[0] if isinstance(dataloaders, list | tuple) else dataloaders
    return list(getattr(loader.dataset, "subsets", []))


class DepthMetricsLogger(L.Callback):
    """Updates a :class:`DepthMetrics` from each evaluation step's ``{"depth": ...}`` output.

    Logged keys: ``<stage>/<metric>`` on transparent pixels (the headline), ``<stage>/all/<metric>`` on every
    pixel with ground truth, and ``<stage>/<subset>/<metric>`` per dataset subset. ``results[stage]`` holds the
    same as a nested dict for ``metrics.json``.
    """

    def __init__(self, per_subset: bool = True):
        super().__init__()
        self.per_subset = per_subset
        self.metrics = {"val": DepthMetrics(), "test": DepthMetrics()}
        self.results: dict[str, dict] = {}

    def _update(self, stage: str, pl_module: L.LightningModule, outputs: dict, batch: dict) -> None:
        metric = self.metrics[stage].to(pl_module.device)
        metric.update(
            outputs["depth"].detach(), batch["gt_depth"], batch["mask"], batch["index"], batch["subset_index"]
        )

    def _finish(self, stage: str, trainer: L.Trainer, pl_module: L.LightningModule, dataloaders) -> None:
        metric = self.metrics[stage]
        if not metric.values:
            return
        computed = metric.compute()
        metric.reset()
        names = _subset_names(dataloaders)
        results = {}
        for region, summary in computed.items():
            results[region] = {
                "overall": summary["overall"],
                "per_subset": {(names[g] if g < len(names) else str(g)): v for g, v in summary["groups"].items()},
            }
        self.results[stage] = results
        logged = {}
        for region, summary in results.items():
            prefix = stage if region == "transparent" else f"{stage}/{region}"
            logged |= {f"{prefix}/{m}": summary["overall"][m] for m in METRIC_NAMES}
            if self.per_subset and len(summary["per_subset"]) > 1 and region == "transparent":
                for subset, values in summary["per_subset"].items():
                    logged |= {f"{stage}/{subset}/{m}": values[m] for m in METRIC_NAMES}
        pl_module.log_dict(logged, sync_dist=False, rank_zero_only=False)
        overall = results["transparent"]["overall"]
        rank_zero_info(
            f"{stage}: " + ", ".join(f"{m} {overall[m]:.4f}" for m in METRIC_NAMES) + f" ({overall['num_images']} images)"
        )

    def on_validation_batch_end(self, trainer, pl_module, outputs, batch, batch_idx, dataloader_idx=0):
        if not trainer.sanity_checking:
            self._update("val", pl_module, outputs, batch)

    def on_validation_epoch_end(self, trainer, pl_module):
        if not trainer.sanity_checking:
            self._finish("val", trainer, pl_module, trainer.val_dataloaders)

    def on_test_batch_end(self, trainer, pl_module, outputs, batch, batch_idx, dataloader_idx=0):
        self._update("test", pl_module, outputs, batch)

    def on_test_epoch_end(self, trainer, pl_module):
        self._finish("test", trainer, pl_module, trainer.test_dataloaders)
