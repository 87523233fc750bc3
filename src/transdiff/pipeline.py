"""The trained method as one object: priors, global optimization, diffusion, from checkpoints.

``transdiff-eval`` (through :meth:`TransDiff.predict`), the grasp benchmark and the inference CLI all run the
same code: :class:`TransDiffPipeline` adds loading, device placement and raw camera frames on top of it.

    pipeline = TransDiffPipeline.from_pretrained()            # the shipped weights (weights/cpu)
    pipeline = TransDiffPipeline.from_checkpoint("outputs/transdiff/.../best.ckpt")
    out = pipeline.run_frame(rgb, depth_metres, K)   # numpy in, numpy out
    out["depth"], out["uncertainty"], out["refined_depth"], out["normals"], ...
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import ClassVar

import numpy as np
import torch

from transdiff.data.sample import build_sample, resize_sample
from transdiff.geometry.filters import masked_median
from transdiff.models.checkpoint import model_from_checkpoint
from transdiff.models.cleargrasp import dilated_mask
from transdiff.models.priors import GeometryPriors
from transdiff.models.transdiff import TransDiff
from transdiff.weights import DEFAULT_WEIGHTS, load_part

#: the working resolution (H, W) of a checkpoint that does not record the one it was trained at
DEFAULT_IMAGE_SIZE = (240, 320)


def keep_sensor_depth(out: dict, raw_depth: torch.Tensor, dilation_px: int) -> dict:
    """``out`` with ``depth`` = the sensor's wherever it is valid outside the dilated predicted glass mask (and
    ``uncertainty`` 0 there: that depth is not sampled); tensors (B, 1, H, W) of one size."""
    keep = ~dilated_mask(out["mask_prob"].float(), dilation_px) & (raw_depth > 0)
    out = out | {"depth": torch.where(keep, raw_depth, out["depth"])}
    if "uncertainty" in out:
        out["uncertainty"] = out["uncertainty"].masked_fill(keep, 0.0)
    return out


def smooth_glass_correction(out: dict, size: int) -> dict:
    """``out`` with ``depth`` = ``refined_depth`` + the masked median (``size`` px) of the correction between them
    over the predicted glass: the correction's speckle goes, the refined depth's shape at the outline stays."""
    glass = out["mask_prob"] > 0.5
    correction = masked_median(out["depth"] - out["refined_depth"], glass, size)
    return out | {"depth": out["refined_depth"] + correction}


@dataclass(frozen=True)
class PipelineSettings:
    """How :class:`TransDiffPipeline` runs its model; ``None`` is the model's own value (the one owner of those
    defaults is :class:`~transdiff.models.transdiff.TransDiff` and the checkpoint it was trained into).

    ``keep_raw_outside_mask`` puts the sensor's depth back wherever it is valid outside the predicted transparent
    mask (dilated as for the global optimization), as ClearGrasp does: the diffusion's depth is smoother than the
    sensor on opaque surfaces, which a grasp planner sees as clutter.

    ``precision="bf16"`` runs the networks under bfloat16 autocast, as ``trainer.precision=bf16-mixed`` trains
    and tests them (the codec's depth layers stay float32): faster on CPUs with AMX/AVX512-BF16 and on GPUs,
    slower on CPUs without.

    ``glass_median_px`` filters TransDiff's correction of the refined depth inside the predicted glass mask with a
    median over the glass's own pixels (:func:`smooth_glass_correction`): the decoder's full-resolution RGB
    guidance carries the render's pixel noise into the glass depth as speckle, which a grasp planner reads as
    surface normals. The correction, not the depth: a median of the depth flattens the glass where it turns away
    at its outline (its window there holds only pixels nearer the middle), one of the correction keeps the
    refined depth's shape."""

    #: DDIM steps per chain
    num_inference_steps: int | None = None
    #: DDIM chains per frame: their median is the depth, their spread the uncertainty (more than one)
    num_samples: int | None = None
    keep_raw_outside_mask: bool = False
    #: the window (px, odd; 0: off) of the median over the predicted glass
    glass_median_px: int = 0
    precision: str = "32"

    PRECISIONS: ClassVar[tuple[str, ...]] = ("32", "bf16")

    def __post_init__(self):
        if self.precision not in self.PRECISIONS:
            raise ValueError(f"precision must be one of {self.PRECISIONS}, got {self.precision!r}")
        if self.glass_median_px < 0 or (self.glass_median_px and self.glass_median_px % 2 == 0):
            raise ValueError(
                f"glass_median_px must be 0 (off) or an odd window size, got {self.glass_median_px}"
            )
        for name in ("num_inference_steps", "num_samples"):
            value = getattr(self, name)
            if value is not None and value < 1:
                raise ValueError(f"{name} must be >= 1 (or None: the model's), got {value}")


class TransDiffPipeline:
    """Wraps a :class:`TransDiff` model (and its refiner) for inference, run as its :class:`PipelineSettings`
    say (given as that object or as its fields' keywords)."""

    def __init__(
        self,
        model: TransDiff,
        device: str | torch.device = "cpu",
        settings: PipelineSettings | None = None,
        **options,
    ):
        settings = replace(settings or PipelineSettings(), **options)
        self.device = torch.device(device)
        self.model = model.eval().to(self.device)
        if model.refiner is not None:
            model.refiner.to(self.device)
            model.refiner.setup("predict")  # load the priors network now: a bad checkpoint fails here
        for name in ("keep_raw_outside_mask", "glass_median_px"):
            if getattr(settings, name) and model.refiner is None:
                raise ValueError(
                    f"{name} needs the predicted glass mask, and this model has no refiner (priors) to predict it"
                )
        #: the settings with the model's values in place of ``None``
        self.settings = replace(
            settings,
            num_inference_steps=settings.num_inference_steps or model.num_inference_steps,
            num_samples=settings.num_samples or model.num_samples,
        )

    @classmethod
    def from_checkpoint(
        cls,
        checkpoint: str | Path,
        priors_checkpoint: str | Path | None = None,
        device: str | torch.device = "cpu",
        settings: PipelineSettings | None = None,
        **options,
    ) -> TransDiffPipeline:
        """Load a ``transdiff`` checkpoint; ``priors_checkpoint`` replaces the priors checkpoint path stored in
        it (for a checkpoint moved to another machine)."""
        overrides = {"refiner": {"priors_checkpoint": str(priors_checkpoint)}} if priors_checkpoint else None
        model = model_from_checkpoint(checkpoint, expected_stage=TransDiff.stage, overrides=overrides)
        return cls(model, device, settings, **options)

    @classmethod
    def from_pretrained(
        cls,
        folder: str | Path = DEFAULT_WEIGHTS,
        device: str | torch.device = "cpu",
        settings: PipelineSettings | None = None,
        priors_checkpoint: str | Path | None = None,
        model_overrides: Mapping | None = None,
        **options,
    ) -> TransDiffPipeline:
        """Load a weights folder (:mod:`transdiff.weights`; default the shipped ``weights/cpu``): its
        ``transdiff`` part (``model_overrides`` merged into its config), with the priors of its ``priors`` part,
        or of ``priors_checkpoint`` (a priors run tried with the published diffusion)."""
        model = load_part(folder, "transdiff", TransDiff.stage, model_overrides)
        if model.refiner is not None and not model.refiner.oracle:
            priors = (
                model_from_checkpoint(priors_checkpoint, expected_stage=GeometryPriors.stage)
                if priors_checkpoint
                else load_part(folder, "priors", GeometryPriors.stage)
            )
            model.refiner.priors = priors.eval().requires_grad_(False)
            model.refiner.priors_checkpoint = str(priors_checkpoint) if priors_checkpoint else None
        return cls(model, device, settings, **options)

    def with_settings(self, **options) -> TransDiffPipeline:
        """The same loaded model run with other settings (e.g. another step count)."""
        return type(self)(self.model, self.device, replace(self.settings, **options))

    @property
    def image_size(self) -> tuple[int, int]:
        """The resolution the model was trained at (checkpoints record it), else :data:`DEFAULT_IMAGE_SIZE`."""
        return tuple(self.model.image_size or DEFAULT_IMAGE_SIZE)

    @torch.no_grad()
    def __call__(self, batch: dict, generator: torch.Generator | None = None) -> dict[str, torch.Tensor]:
        """A batch of :class:`~transdiff.data.sample.DepthSample` -> depth, uncertainty, refined depth, priors."""
        batch = {k: v.to(self.device) if isinstance(v, torch.Tensor) else v for k, v in batch.items()}
        settings = self.settings
        with torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=settings.precision == "bf16"):
            out = self.model.predict(
                batch, settings.num_inference_steps, settings.num_samples, generator=generator
            )
        out = {k: v.float() for k, v in out.items()}
        if (settings.keep_raw_outside_mask or settings.glass_median_px) and "mask_prob" not in out:
            raise ValueError(
                "keep_raw_outside_mask and glass_median_px need the predicted mask, but this batch carried its "
                "refined depth (a refined-depth cache): pass batches without refined_depth"
            )
        if settings.glass_median_px:
            out = smooth_glass_correction(out, settings.glass_median_px)
        if settings.keep_raw_outside_mask:
            out = keep_sensor_depth(out, batch["raw_depth"], self.model.refiner.mask_dilation_px)
        return out

    def run_frame(
        self,
        rgb: np.ndarray,
        depth: np.ndarray,
        K: np.ndarray,
        image_size: tuple[int, int] | None = None,
    ) -> dict[str, np.ndarray]:
        """One camera frame: ``rgb`` (H, W, 3) uint8 or float in [0, 1], ``depth`` (H, W) metres (0 = missing),
        ``K`` (3, 3). Runs at ``image_size`` (H, W; default :attr:`image_size`); returns (h, w[, c]) arrays at
        that size and its ``K``."""
        rgb = np.asarray(rgb)
        if rgb.ndim != 3 or rgb.shape[2] != 3:
            raise ValueError(f"rgb must be (H, W, 3), got shape {rgb.shape}")
        if rgb.dtype == np.uint8:
            rgb = rgb.astype(np.float32) / 255.0
        elif not (np.isfinite(rgb).all() and rgb.min() >= 0.0 and rgb.max() <= 1.0):
            raise ValueError("a float rgb image must hold finite values in [0, 1] (or pass uint8)")
        depth = np.asarray(depth, dtype=np.float32)
        if depth.ndim != 2:
            raise ValueError(f"depth must be (H, W) metres, got shape {depth.shape}")
        K = np.asarray(K, dtype=np.float32)
        if K.shape != (3, 3):
            raise ValueError(f"K must be a 3x3 intrinsic matrix, got shape {K.shape}")
        sample = build_sample(
            rgb=rgb,
            raw_depth=depth,
            gt_depth=None,
            mask=np.zeros(depth.shape, bool),
            K=K,
            sample_id="frame",
            subset="frame",
        )
        sample = resize_sample(sample, tuple(image_size or self.image_size))
        batch = {k: v[None] if isinstance(v, torch.Tensor) else [v] for k, v in sample.items()}
        out = self(batch)
        arrays = {k: v[0].float().cpu().numpy() for k, v in out.items()}
        arrays = {k: v[0] if v.shape[0] == 1 else np.moveaxis(v, 0, -1) for k, v in arrays.items()}
        return arrays | {"K": sample["K"].numpy()}
