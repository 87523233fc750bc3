"""An image panel (rgb, raw, prediction, ground truth, error, uncertainty) of the first evaluation batch, every N
epochs."""

from __future__ import annotations

from pathlib import Path

import lightning as L
from lightning.pytorch.loggers import TensorBoardLogger, WandbLogger
from lightning.pytorch.utilities import rank_zero_only

from transdiff.models.base import DepthCompletionModel
from transdiff.visualize import depth_panel, save_figure


def has_depth(outputs) -> bool:
    """Whether an evaluation step returned a depth prediction (the geometry-priors stage returns none)."""
    return isinstance(outputs, dict) and "depth" in outputs


class DepthPanelLogger(L.Callback):
    """Writes ``<run>/panels/<stage>_epoch<NNN>.png`` and sends it to wandb / TensorBoard when they log."""

    def __init__(self, every_n_epochs: int = 1, max_rows: int = 4):
        super().__init__()
        self.every_n_epochs = every_n_epochs
        self.max_rows = max_rows

    def setup(self, trainer: L.Trainer, pl_module: L.LightningModule, stage: str) -> None:
        """Fail before the first epoch, not after it, beside a module that predicts no depth (the priors)."""
        model = getattr(pl_module, "model", pl_module)  # a LightningTask's model
        if not isinstance(model, DepthCompletionModel):
            raise ValueError(
                f"DepthPanelLogger draws predicted depth, but {type(model).__name__} predicts none: train the "
                "geometry priors with experiment=priors, evaluate them with callbacks=priors"
            )

    @rank_zero_only
    def _panel(self, stage: str, trainer: L.Trainer, outputs: dict, batch: dict) -> None:
        epoch = trainer.current_epoch
        figure = depth_panel(
            batch, outputs["depth"], self.max_rows, f"{stage}, epoch {epoch}", outputs.get("uncertainty")
        )
        path = save_figure(
            figure, Path(trainer.default_root_dir) / "panels" / f"{stage}_epoch{epoch:03d}.png"
        )
        for logger in trainer.loggers:
            if isinstance(logger, WandbLogger):
                logger.log_image(key=f"{stage}/panel", images=[str(path)], step=trainer.global_step)
            elif isinstance(logger, TensorBoardLogger):
                import matplotlib.image

                image = matplotlib.image.imread(path)[..., :3]
                logger.experiment.add_image(f"{stage}/panel", image, trainer.global_step, dataformats="HWC")

    def on_validation_batch_end(self, trainer, pl_module, outputs, batch, batch_idx, dataloader_idx=0):
        if (
            batch_idx == 0
            and not trainer.sanity_checking
            and trainer.current_epoch % self.every_n_epochs == 0
        ):
            self._panel("val", trainer, outputs, batch)

    def on_test_batch_end(self, trainer, pl_module, outputs, batch, batch_idx, dataloader_idx=0):
        if batch_idx == 0:
            self._panel("test", trainer, outputs, batch)
