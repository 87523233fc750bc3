"""Depth metrics of validation and test loops, logged under names that ``metrics.json`` is rebuilt from.

The logged values are the one channel that every Lightning strategy brings back to the launching process
(``ddp_spawn`` included), so ``metrics.json`` is built from them rather than from state kept in a callback.

Names: ``<stage>/<metric>`` on transparent pixels (the headline), ``<stage>/all/<metric>`` on every pixel with
ground truth, ``<stage>[/all]/subset/<subset>/<metric>`` per dataset subset, and ``<stage>[...]/num_images``.
Beside them, ``<stage>/glass[/subset/<subset>]/<name>``: the error per glass object
(:mod:`transdiff.metrics.glass`); and, for a step whose output also holds ``"uncertainty"``,
``<stage>/uncertainty[/subset/<subset>]/<name>`` (:mod:`transdiff.metrics.uncertainty`).
"""

from __future__ import annotations

from collections.abc import Mapping

import lightning as L
from lightning.pytorch.utilities import rank_zero_info

from transdiff.callbacks.panels import has_depth
from transdiff.metrics.depth import METRIC_NAMES, DepthMetrics
from transdiff.metrics.glass import GLASS_NAMES, GlassMetrics
from transdiff.metrics.glass import LOG_GROUP as GLASS_GROUP
from transdiff.metrics.uncertainty import LOG_GROUP as UNCERTAINTY_GROUP
from transdiff.metrics.uncertainty import UNCERTAINTY_NAMES, UncertaintyMetrics

GLOBAL_STEP_KEY = "trainer/global_step"
FIELDS = (*METRIC_NAMES, "num_images")
UNCERTAINTY_FIELDS = (*UNCERTAINTY_NAMES, "num_images")
GLASS_FIELDS = (*GLASS_NAMES, "num_glasses")


def _flatten_summary(
    prefix: str, summary: dict, fields: tuple[str, ...], subset_names: list[str], per_subset: bool
) -> dict[str, float]:
    """``<prefix>/<field>`` and ``<prefix>/subset/<subset>/<field>`` of one ``{"overall", "groups"}`` summary."""
    flat = {f"{prefix}/{field}": float(summary["overall"][field]) for field in fields}
    if per_subset:
        for group, values in summary["groups"].items():
            name = subset_names[group] if group < len(subset_names) else str(group)
            flat |= {f"{prefix}/subset/{name}/{field}": float(values[field]) for field in fields}
    return flat


def _nest_value(entry: dict, rest: list[str], field: str, value: float) -> None:
    """File one logged value, by the name parts between its prefix and its field, into ``entry``
    (``{"overall": {...}, "per_subset": {...}}``); parts that are not ``[]`` or ``["subset", name...]`` belong to
    another group of names and are left out."""
    number = int(float(value)) if field.startswith("num_") else float(value)
    if not rest:
        entry["overall"][field] = number
    elif rest[0] == "subset" and len(rest) > 1:
        entry["per_subset"].setdefault("/".join(rest[1:]), {})[field] = number


def _new_entry() -> dict:
    return {"overall": {}, "per_subset": {}}


def flatten_results(
    stage: str, computed: dict, subset_names: list[str], per_subset: bool = True
) -> dict[str, float]:
    """Logged names of a :meth:`DepthMetrics.compute` result (group indices named by ``subset_names``)."""
    flat = {}
    for region, summary in computed.items():
        prefix = stage if region == "transparent" else f"{stage}/{region}"
        flat |= _flatten_summary(prefix, summary, FIELDS, subset_names, per_subset)
    return flat


def nest_results(stage: str, logged: Mapping[str, float]) -> dict:
    """The inverse of :func:`flatten_results`: ``{region: {"overall": {...}, "per_subset": {name: {...}}}}``."""
    nested: dict = {}
    for key, value in logged.items():
        parts = key.split("/")
        if parts[0] != stage or parts[-1] not in FIELDS or parts[1] in GROUP_FIELDS:
            continue
        rest = parts[1:-1]
        region = "transparent"
        if rest and rest[0] == "all":
            region, rest = "all", rest[1:]
        _nest_value(nested.setdefault(region, _new_entry()), rest, parts[-1], value)
    return nested


#: The groups of names logged beside the depth metrics: ``<stage>/<group>[/subset/<subset>]/<field>``.
GROUP_FIELDS = {UNCERTAINTY_GROUP: UNCERTAINTY_FIELDS, GLASS_GROUP: GLASS_FIELDS}


def flatten_group(
    stage: str, group: str, computed: dict, subset_names: list[str], per_subset: bool = True
) -> dict[str, float]:
    """Logged names of a ``{"overall", "groups"}`` result of one of ``GROUP_FIELDS``' metrics."""
    return _flatten_summary(f"{stage}/{group}", computed, GROUP_FIELDS[group], subset_names, per_subset)


def nest_group(stage: str, group: str, logged: Mapping[str, float]) -> dict:
    """The inverse of :func:`flatten_group`: ``{"overall": {...}, "per_subset": {...}}``, or ``{}`` when the loop
    logged nothing of that group."""
    prefix = f"{stage}/{group}/"
    entry = _new_entry()
    for key, value in logged.items():
        if key.startswith(prefix):
            *rest, field = key.removeprefix(prefix).split("/")
            if field in GROUP_FIELDS[group]:
                _nest_value(entry, rest, field, value)
    return entry if entry["overall"] else {}


def _subset_names(dataloaders) -> list[str]:
    loader = dataloaders[0] if isinstance(dataloaders, list | tuple) else dataloaders
    return list(getattr(loader.dataset, "subsets", []))


class DepthMetricsLogger(L.Callback):
    """Updates a :class:`DepthMetrics` and a :class:`GlassMetrics` from each evaluation step's ``{"depth": ...}``
    output (and an :class:`UncertaintyMetrics` when it also holds ``"uncertainty"``) and logs the results at the
    end of each validation and test epoch (synchronised across processes)."""

    def __init__(self, per_subset: bool = True):
        super().__init__()
        self.per_subset = per_subset
        self.metrics = {"val": DepthMetrics(), "test": DepthMetrics()}
        self.groups = {
            stage: {GLASS_GROUP: GlassMetrics(), UNCERTAINTY_GROUP: UncertaintyMetrics()}
            for stage in ("val", "test")
        }

    def _update(self, stage: str, pl_module: L.LightningModule, outputs: dict | None, batch: dict) -> None:
        if not has_depth(outputs):
            return  # a stage that predicts no depth (the geometry priors) has no depth metrics
        depth = outputs["depth"].detach()
        where = (batch["index"], batch["subset_index"])
        self.metrics[stage].to(pl_module.device).update(depth, batch["gt_depth"], batch["mask"], *where)
        groups = self.groups[stage]
        groups[GLASS_GROUP].to(pl_module.device).update(depth, batch["gt_depth"], batch["glass_ids"], *where)
        if outputs.get("uncertainty") is not None:
            groups[UNCERTAINTY_GROUP].to(pl_module.device).update(
                depth, outputs["uncertainty"].detach(), batch["gt_depth"], batch["mask"], *where
            )

    def _finish(self, stage: str, pl_module: L.LightningModule, dataloaders) -> None:
        metric = self.metrics[stage]
        if metric.update_count == 0:
            return
        computed = metric.compute()
        metric.reset()
        subset_names = _subset_names(dataloaders)
        pl_module.log_dict(flatten_results(stage, computed, subset_names, self.per_subset), sync_dist=False)
        headline = computed["transparent"]["overall"]
        rank_zero_info(
            f"{stage}: "
            + ", ".join(f"{m} {headline[m]:.4f}" for m in METRIC_NAMES)
            + f" ({headline['num_images']} images)"
        )
        for group, metric in self.groups[stage].items():
            if metric.update_count == 0:
                continue
            computed = metric.compute()
            metric.reset()
            pl_module.log_dict(
                flatten_group(stage, group, computed, subset_names, self.per_subset), sync_dist=False
            )
            headline, (*names, count) = computed["overall"], GROUP_FIELDS[group]
            rank_zero_info(
                f"{stage} {group}: "
                + ", ".join(f"{name} {headline[name]:.4f}" for name in names)
                + f" ({headline[count]} {count.removeprefix('num_')})"
            )

    def on_train_epoch_end(self, trainer, pl_module):
        pl_module.log(GLOBAL_STEP_KEY, float(trainer.global_step))

    def on_validation_batch_end(self, trainer, pl_module, outputs, batch, batch_idx, dataloader_idx=0):
        if not trainer.sanity_checking:
            self._update("val", pl_module, outputs, batch)

    def on_validation_epoch_end(self, trainer, pl_module):
        if not trainer.sanity_checking:
            self._finish("val", pl_module, trainer.val_dataloaders)

    def on_test_batch_end(self, trainer, pl_module, outputs, batch, batch_idx, dataloader_idx=0):
        self._update("test", pl_module, outputs, batch)

    def on_test_epoch_end(self, trainer, pl_module):
        self._finish("test", pl_module, trainer.test_dataloaders)
