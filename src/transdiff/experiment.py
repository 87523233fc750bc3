"""Train and evaluate runs: compose the pieces a config names, run them, leave ``metrics.json`` in the run dir.

The Hydra entry points in :mod:`transdiff.cli` are thin wrappers around :func:`train` and :func:`evaluate`.
"""

from __future__ import annotations

import json
import logging
import uuid
from collections.abc import Mapping
from dataclasses import asdict
from pathlib import Path

import lightning as L
import torch
from hydra.utils import instantiate
from lightning.pytorch.callbacks import ModelCheckpoint
from lightning.pytorch.loggers import Logger, WandbLogger
from lightning.pytorch.utilities import rank_zero_only
from omegaconf import DictConfig

from transdiff.callbacks.metrics import (
    GLOBAL_STEP_KEY,
    GROUP_FIELDS,
    DepthMetricsLogger,
    nest_group,
    nest_results,
)
from transdiff.callbacks.predictions import SavePredictions
from transdiff.io import write_atomic
from transdiff.metrics.priors import priors_results
from transdiff.models.base import DepthCompletionModel, PlatformModel
from transdiff.models.checkpoint import CheckpointError, build_model, load_checkpoint, model_from_checkpoint
from transdiff.models.task import as_lightning
from transdiff.models.transdiff import TransDiff
from transdiff.pipeline import TransDiffPipeline
from transdiff.weights import WeightsError, load_part

log = logging.getLogger(__name__)


def _print_lightning_through_root_logger() -> None:
    """Lightning gives its logger a console handler of its own at import; under Hydra the root logger already
    prints and writes the run's log file, so each Lightning line would appear twice."""
    if logging.getLogger().handlers:
        logging.getLogger("lightning").handlers.clear()


_print_lightning_through_root_logger()

RUN_ID_FILE = "run_id"
LAST_CHECKPOINT = Path("checkpoints") / "last.ckpt"


def run_id(run_dir: Path) -> str:
    """The run's dashboard id, created on first start and read back on resume (same wandb entry)."""
    path = run_dir / RUN_ID_FILE
    if path.is_file():
        return path.read_text().strip()
    identifier = uuid.uuid4().hex[:12]
    write_atomic(path, lambda tmp: tmp.write_text(identifier + "\n"))
    return identifier


def build_loggers(cfg: DictConfig, run_dir: Path) -> list[Logger]:
    """Loggers named by ``cfg.logger``; a logger whose config has an ``id`` key gets the run's id."""
    loggers = []
    for name, node in (cfg.get("logger") or {}).items():
        if node is None or "_target_" not in node:
            continue
        extra = {"id": run_id(run_dir)} if "id" in node and node.id is None else {}
        loggers.append(instantiate(node, **extra))
        log.info("logger %s: %s", name, node._target_)
    return loggers


def build_callbacks(cfg: DictConfig) -> list[L.Callback]:
    return [
        instantiate(node) for node in (cfg.get("callbacks") or {}).values() if node and "_target_" in node
    ]


def finish_loggers(loggers: list[Logger]) -> None:
    """Close every logger; wandb above all, whose background process otherwise outlives a crashed run."""
    for logger in loggers:
        try:
            logger.finalize("success")
        except Exception:  # noqa: BLE001 - closing must not hide the error that ended the run
            log.exception("could not finalize logger %s", type(logger).__name__)
    if any(isinstance(logger, WandbLogger) for logger in loggers):
        import wandb

        wandb.finish()


def resume_checkpoint(cfg: DictConfig, run_dir: Path) -> str | None:
    """The checkpoint to continue from: ``ckpt_path`` if given, ``<run>/checkpoints/last.ckpt`` with ``resume``."""
    if cfg.get("ckpt_path"):
        path = Path(cfg.ckpt_path)
    elif cfg.get("resume"):
        path = run_dir / LAST_CHECKPOINT
        if not path.is_file():
            log.warning("resume: %s does not exist yet; starting from scratch", path)
            return None
    else:
        return None
    load_checkpoint(path)  # fail here, with a clear message, rather than inside Lightning
    log.info("resuming from %s", path)
    return str(path)


def start_weights(model: PlatformModel, init_weights: str | Path | None) -> None:
    """Where a training's parameters start: the published part ``init_weights`` names, else the model's own
    pretrained ones (an ImageNet encoder); a resumed run's checkpoint replaces either when the fit starts."""
    if init_weights:
        warm_start(model, init_weights)
    else:
        model.load_pretrained()


def warm_start(model: PlatformModel, folder: str | Path) -> None:
    """``model`` with the parameters of the part of the weights folder that has its stage (fine-tuning a
    published model on other data or another refined depth); a resumed run then continues from its own
    checkpoint."""
    source = load_part(folder, model.stage, model.stage)
    try:
        model.load_published(source)
    except RuntimeError as error:
        raise WeightsError(
            f"{folder}: its '{model.stage}' part has another architecture than model ({error}); set the model "
            "config to the one the part was trained with (its weights.json model_config)"
        ) from error
    log.info("init_weights: the parameters of %s's %s part", folder, model.stage)


class PipelineEvaluation(DepthCompletionModel):
    """A :class:`TransDiffPipeline` tested by Lightning, so that ``transdiff-eval`` (and a training run's test)
    measures exactly what ``transdiff-infer`` and the grasp benchmark run."""

    stage = TransDiff.stage

    def __init__(self, pipeline: TransDiffPipeline):
        super().__init__()
        self.pipeline = pipeline
        self.model = pipeline.model  # a submodule: Lightning places it on the test device
        self.model_config = pipeline.model.model_config

    def predict_depth(self, batch: dict) -> torch.Tensor:
        return self.pipeline.run_batch(batch, uncertainty=False)["depth"]

    def setup(self, stage: str) -> None:
        """The model's own checks (a refined-depth cache against its refiner) see the trainer and its data."""
        object.__setattr__(self.model, "task", self.task)
        self.model.setup(stage)

    def test_step(self, batch: dict, batch_idx: int) -> dict:
        out = self.pipeline.run_batch(batch)
        return {k: out[k] for k in ("depth", "uncertainty") if k in out}


def tested_module(model: PlatformModel, settings: Mapping | None = None) -> PlatformModel:
    """What a test runs: a TransDiff model through its pipeline (``settings``: PipelineSettings fields that
    depart from the defaults), any other model as it is."""
    if isinstance(model, TransDiff):
        return PipelineEvaluation(TransDiffPipeline(model, **dict(settings or {})))
    if settings:
        raise ValueError(
            f"pipeline settings {sorted(settings)} apply to a TransDiff model, not to {model.stage}"
        )
    return model


def _pipeline_section(module: PlatformModel) -> dict:
    return {"pipeline": asdict(module.pipeline.settings)} if isinstance(module, PipelineEvaluation) else {}


def _require_metrics_callback(callbacks: list[L.Callback]) -> None:
    if not any(isinstance(callback, DepthMetricsLogger) for callback in callbacks):
        raise ValueError("the callbacks config must include transdiff.callbacks.metrics.DepthMetricsLogger")


def priors_sections(logged: dict[str, Mapping[str, float]]) -> dict[str, dict[str, float]]:
    """``{"<loop>_priors": {...}}`` for each loop (val, test) that logged geometry-priors metrics."""
    return {
        f"{loop}_priors": results
        for loop, values in logged.items()
        if (results := priors_results(loop, values))
    }


def group_sections(logged: dict[str, Mapping[str, float]]) -> dict[str, dict]:
    """``{"<loop>_<group>": {"overall": ..., "per_subset": ...}}`` for each loop (val, test) and each group of
    metrics it logged beside the depth metrics: ``glass`` (error per glass object) and ``uncertainty`` (a model
    whose evaluation steps return ``"uncertainty"``)."""
    return {
        f"{loop}_{group}": results
        for loop, values in logged.items()
        for group in GROUP_FIELDS
        if (results := nest_group(loop, group, values))
    }


@rank_zero_only
def write_metrics(run_dir: Path, payload: dict) -> Path:
    path = run_dir / "metrics.json"
    write_atomic(path, lambda tmp: tmp.write_text(json.dumps(payload, indent=2, sort_keys=True) + "\n"))
    log.info("wrote %s", path)
    return path


def train(cfg: DictConfig) -> float | None:
    """Fit (if the model learns), test the best checkpoint, write metrics.json; return ``cfg.optimized_metric``."""
    L.seed_everything(cfg.seed, workers=True)
    run_dir = Path(cfg.paths.output_dir)
    datamodule = instantiate(cfg.data)
    model = build_model(cfg.model)
    start_weights(model, cfg.get("init_weights"))
    callbacks = build_callbacks(cfg)
    _require_metrics_callback(callbacks)
    loggers = build_loggers(cfg, run_dir)
    try:
        trainer: L.Trainer = instantiate(cfg.trainer, callbacks=callbacks, logger=loggers or False)
        best_checkpoint = None
        if model.is_trainable:
            task = as_lightning(model)
            trainer.fit(task, datamodule=datamodule, ckpt_path=resume_checkpoint(cfg, run_dir))
            if not trainer.fast_dev_run:
                # a fit stopped by max_time mid-epoch saved no last.ckpt since its last 50-step save: the model
                # that is tested (and published) must be the one on disk
                trainer.save_checkpoint(run_dir / LAST_CHECKPOINT)
            best = trainer.checkpoint_callback
            if isinstance(best, ModelCheckpoint) and best.monitor and best.best_model_path:
                best_checkpoint = best.best_model_path
        else:
            log.info(
                "model %s has no trainable parameters: validating and testing only", type(model).__name__
            )
            trainer.validate(as_lightning(model), datamodule=datamodule)
        fitted = {k: float(v) for k, v in trainer.callback_metrics.items()}
        tested, tested_as = {}, model
        if cfg.get("test", True):
            if best_checkpoint and not trainer.fast_dev_run:
                model.load_state_dict(load_checkpoint(best_checkpoint)["state_dict"])
            tested_as = tested_module(model)
            tested = trainer.test(as_lightning(tested_as), datamodule=datamodule)[0]
        payload = (
            {
                "model": cfg.model._target_,
                "model_config": model.model_config,
                "data_root": str(cfg.data.root),
                "best_checkpoint": best_checkpoint,
                "global_step": int(fitted.get(GLOBAL_STEP_KEY, 0)),
                "run_id": run_id(run_dir) if loggers else None,
                "val": nest_results("val", fitted),
                "test": nest_results("test", tested),
            }
            | _pipeline_section(tested_as)
            | priors_sections({"val": fitted, "test": tested})
            | group_sections({"val": fitted, "test": tested})
        )
        write_metrics(run_dir, payload)
    finally:
        finish_loggers(loggers)
    value = fitted.get(cfg.get("optimized_metric") or "")
    return value


def evaluate(cfg: DictConfig) -> dict:
    """Test a checkpoint (or a model that needs none) on the test split; write metrics.json and, if asked,
    every prediction."""
    L.seed_everything(cfg.seed, workers=True)
    run_dir = Path(cfg.paths.output_dir)
    if cfg.get("ckpt_path") and cfg.get("weights"):
        raise ValueError("give ckpt_path (a run's checkpoint) or weights (a weights folder), not both")
    settings = dict(cfg.get("pipeline") or {})
    if cfg.get("ckpt_path"):
        module = tested_module(
            model_from_checkpoint(cfg.ckpt_path, overrides=cfg.get("model_overrides")), settings
        )
    elif cfg.get("weights"):
        module = PipelineEvaluation(
            TransDiffPipeline.from_pretrained(
                cfg.weights,
                priors_checkpoint=cfg.checkpoints.get("priors"),
                model_overrides=cfg.get("model_overrides"),
                **settings,
            )
        )
    elif cfg.get("model_overrides"):
        raise ValueError(
            "model_overrides edit a checkpoint's or weights folder's stored model config and need ckpt_path or "
            "weights; without one, override model.<key> directly"
        )
    else:
        model = build_model(cfg.model)
        if model.is_trainable:
            raise CheckpointError(
                f"model {cfg.model._target_} learns and has no weights here: pass ckpt_path=<run>/checkpoints/"
                "<file>.ckpt, or weights=<folder> (e.g. weights/cpu, the shipped TransDiff)"
            )
        module = tested_module(model, settings)
    datamodule = instantiate(cfg.data)
    callbacks = build_callbacks(cfg)
    _require_metrics_callback(callbacks)
    if cfg.get("save_predictions"):
        callbacks.append(SavePredictions(run_dir / "predictions"))
    loggers = build_loggers(cfg, run_dir)
    try:
        trainer: L.Trainer = instantiate(cfg.trainer, callbacks=callbacks, logger=loggers or False)
        tested = trainer.test(as_lightning(module), datamodule=datamodule)[0]
        payload = (
            {
                "model": (module.model_config or {}).get("_target_"),
                "model_config": module.model_config,
                "checkpoint": cfg.get("ckpt_path") or cfg.get("weights"),
                "data_root": str(cfg.data.root),
                "test": nest_results("test", tested),
            }
            | _pipeline_section(module)
            | priors_sections({"test": tested})
            | group_sections({"test": tested})
        )
        write_metrics(run_dir, payload)
    finally:
        finish_loggers(loggers)
    return payload
