"""The trained method as one object: priors, global optimization, diffusion, and how they are run.

``transdiff-eval``, the grasp benchmark and its training callback, and ``transdiff-infer`` all run TransDiff through
:meth:`TransDiffPipeline.run_batch`, with the :class:`PipelineSettings` of the weights they load: a published
folder records its recommended settings in ``weights.json`` (``pipeline``), so the figures of its tables are what
a user gets with no flags. As in diffusers, the pipeline owns the sampling scheduler (swappable) and is called on
a frame:

    pipeline = TransDiffPipeline.from_pretrained()            # the shipped weights (or $TRANSDIFF_WEIGHTS)
    pipeline = TransDiffPipeline.from_checkpoint("outputs/transdiff/.../best.ckpt")
    pipeline.scheduler = DPMSolverMultistepScheduler.from_config(pipeline.scheduler.config)   # optional
    out = pipeline(rgb, depth_metres, K, num_inference_steps=2, num_samples=5)   # numpy in, numpy out
    out["depth"], out["uncertainty"], out["refined_depth"], out["normals"], ...
    pipeline.save_pretrained("my-weights")                    # the model, its priors and its settings
"""

from __future__ import annotations

import copy
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import ClassVar

import numpy as np
import torch

from transdiff.data.sample import DEFAULT_IMAGE_SIZE, build_sample, resize_sample
from transdiff.geometry.filters import masked_median
from transdiff.models.checkpoint import model_from_checkpoint
from transdiff.models.cleargrasp import dilated_mask
from transdiff.models.priors import GeometryPriors
from transdiff.models.transdiff import TransDiff
from transdiff.weights import export_weights, load_part, read_index


def keep_sensor_depth(out: dict, raw_depth: torch.Tensor, dilation_px: int, threshold: float) -> dict:
    """``out`` with ``depth`` = the sensor's wherever it is valid outside the dilated predicted glass mask
    (P(transparent) > ``threshold``; and ``uncertainty`` 0 there: that depth is not sampled); tensors (B, 1, H,
    W) of one size."""
    keep = ~dilated_mask(out["mask_prob"].float(), dilation_px, threshold) & (raw_depth > 0)
    out = out | {"depth": torch.where(keep, raw_depth, out["depth"])}
    if "uncertainty" in out:
        out["uncertainty"] = out["uncertainty"].masked_fill(keep, 0.0)
    return out


def smooth_glass_correction(out: dict, size: int, threshold: float) -> dict:
    """``out`` with ``depth`` = ``refined_depth`` + the masked median (``size`` px) of the correction between them
    over the predicted glass (P(transparent) > ``threshold``): the correction's speckle goes, the refined depth's
    shape at the outline stays."""
    glass = out["mask_prob"] > threshold
    correction = masked_median(out["depth"] - out["refined_depth"], glass, size)
    return out | {"depth": out["refined_depth"] + correction}


@dataclass(frozen=True)
class PipelineSettings:
    """How :class:`TransDiffPipeline` runs its model. These defaults are the method as it is trained (what a
    checkpoint gets); a weights folder carries the settings its figures were measured with (``weights.json``
    ``pipeline``), which :meth:`TransDiffPipeline.from_pretrained` starts from. ``None`` steps or chains are the
    model's own (:class:`~transdiff.models.transdiff.TransDiff` and the config it was trained with).

    ``keep_raw_outside_mask`` puts the sensor's depth back wherever it is valid outside the predicted transparent
    mask, grown by ``keep_raw_margin_px`` (default: as for the global optimization), as ClearGrasp does: the
    diffusion's depth is smoother than the sensor on opaque surfaces, which a grasp planner sees as clutter. On a
    real camera's frame the predicted mask misses part of the glass, where the sensor's depth is the surface
    behind it: a wide margin leaves those pixels to TransDiff.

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
    #: DDIM's eta: 0 deterministic chains (each differs by its starting noise only), 1 DDPM's noise at every step
    eta: float = 0.0
    keep_raw_outside_mask: bool = False
    #: px (at the working resolution) the predicted glass mask grows by before the sensor's depth is kept beyond
    #: it; None: the refiner's ``mask_dilation_px``
    keep_raw_margin_px: int | None = None
    #: the window (px, odd; 0: off) of the median over the predicted glass
    glass_median_px: int = 0
    precision: str = "32"
    #: compute the uncertainty (the refined depth's eigenmodes and the chains' spread); off where nothing reads
    #: it: 0.05-0.3 s less a frame at 320x240, the same depth
    uncertainty: bool = True

    PRECISIONS: ClassVar[tuple[str, ...]] = ("32", "bf16")

    def __post_init__(self):
        if self.precision not in self.PRECISIONS:
            raise ValueError(f"precision must be one of {self.PRECISIONS}, got {self.precision!r}")
        if self.glass_median_px < 0 or (self.glass_median_px and self.glass_median_px % 2 == 0):
            raise ValueError(
                f"glass_median_px must be 0 (off) or an odd window size, got {self.glass_median_px}"
            )
        if not self.eta >= 0:
            raise ValueError(f"eta must be >= 0 (0: deterministic DDIM, 1: DDPM's noise), got {self.eta}")
        if self.keep_raw_margin_px is not None and self.keep_raw_margin_px < 0:
            raise ValueError(f"keep_raw_margin_px must be >= 0 (or None), got {self.keep_raw_margin_px}")
        for name in ("num_inference_steps", "num_samples"):
            value = getattr(self, name)
            if value is not None and value < 1:
                raise ValueError(f"{name} must be >= 1 (or None: the model's), got {value}")

    @classmethod
    def from_mapping(cls, values: Mapping | None, where: str) -> PipelineSettings:
        """Settings from a config or ``weights.json`` mapping, an unknown key refused by name."""
        values = dict(values or {})
        unknown = sorted(set(values) - {f.name for f in fields(cls)})
        if unknown:
            raise ValueError(
                f"{where}: unknown pipeline setting(s) {unknown}; the settings are "
                f"{', '.join(f.name for f in fields(cls))}"
            )
        return cls(**values)

    def updated(self, **options) -> PipelineSettings:
        """These settings with the given options in place; an option given as ``None`` is left as it is (an
        unset command-line flag)."""
        return replace(self, **{k: v for k, v in options.items() if v is not None})


class TransDiffPipeline:
    """A :class:`TransDiff` model (and its refiner) run as its :class:`PipelineSettings` say (given as that
    object and/or as its fields' keywords), with :attr:`scheduler` driving the denoising chains. A model being
    trained can be wrapped too: the pipeline leaves it on its device and restores its mode after each call."""

    def __init__(
        self,
        model: TransDiff,
        device: str | torch.device | None = None,
        settings: PipelineSettings | None = None,
        **options,
    ):
        #: the settings as asked for (``None`` steps or chains: the model's); what :meth:`save_pretrained` records
        self.requested = (settings or PipelineSettings()).updated(**options)
        self.model = model if device is None else model.to(device)
        if model.refiner is not None:
            model.refiner.to(self.device)
            model.refiner.setup("predict")  # load the priors network now: a bad checkpoint fails here
        for name in ("keep_raw_outside_mask", "glass_median_px"):
            if getattr(self.requested, name) and model.refiner is None:
                raise ValueError(
                    f"{name} needs the predicted glass mask, and this model has no refiner (priors) to predict it"
                )
        #: the settings with the model's values in place of ``None``
        self.settings = replace(
            self.requested,
            num_inference_steps=self.requested.num_inference_steps or model.num_inference_steps,
            num_samples=self.requested.num_samples or model.num_samples,
            keep_raw_margin_px=(
                self.requested.keep_raw_margin_px
                if self.requested.keep_raw_margin_px is not None or model.refiner is None
                else model.refiner.mask_dilation_px
            ),
        )
        #: the sampling scheduler (the model's DDIM by default); any diffusers scheduler of the same config works
        self.scheduler = copy.deepcopy(model.sampling_scheduler)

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
        return cls(model.eval(), device, settings, **options)

    @classmethod
    def from_pretrained(
        cls,
        folder: str | Path | None = None,
        device: str | torch.device = "cpu",
        settings: PipelineSettings | None = None,
        priors_checkpoint: str | Path | None = None,
        model_overrides: Mapping | None = None,
        **options,
    ) -> TransDiffPipeline:
        """Load a weights folder (:mod:`transdiff.weights`; default :func:`~transdiff.weights.default_weights`,
        the shipped one): its ``transdiff`` part (``model_overrides`` merged into its config), with the priors
        of its ``priors`` part, or of ``priors_checkpoint`` (a priors run tried with the published diffusion),
        run with the folder's recorded settings unless ``settings`` replaces them (``options`` update either)."""
        index = read_index(folder)
        model = load_part(folder, "transdiff", TransDiff.stage, model_overrides)
        if model.refiner is not None and not model.refiner.oracle:
            priors = (
                model_from_checkpoint(priors_checkpoint, expected_stage=GeometryPriors.stage)
                if priors_checkpoint
                else load_part(folder, "priors", GeometryPriors.stage)
            )
            model.refiner.use_priors(priors, str(priors_checkpoint) if priors_checkpoint else None)
        if settings is None:
            settings = PipelineSettings.from_mapping(
                index.get("pipeline"), f"{folder or 'weights'}: pipeline"
            )
        return cls(model.eval(), device, settings, **options)

    def save_pretrained(self, folder: str | Path, dtype: str = "float16", card: str = "") -> Path:
        """Write a weights folder that :meth:`from_pretrained` loads back: the diffusion, its priors (when
        learned) and :attr:`requested` as the folder's recommended settings."""
        parts = {"transdiff": self.model}
        refiner = self.model.refiner
        if refiner is not None and not refiner.oracle:
            parts["priors"] = refiner.priors
        return export_weights(parts, folder, dtype, card, extra={"pipeline": asdict(self.requested)})

    def with_settings(self, **options) -> TransDiffPipeline:
        """The same loaded model run with other settings (e.g. another step count)."""
        pipeline = type(self)(self.model, None, self.requested.updated(**options))
        pipeline.scheduler = copy.deepcopy(self.scheduler)
        return pipeline

    @property
    def device(self) -> torch.device:
        return next(self.model.parameters()).device

    @property
    def glass_threshold(self) -> float:
        """P(transparent) above which a pixel is the predicted glass: the refiner's ``delete_threshold``, so that
        the sensor's depth comes back, and the correction is smoothed, over the glass the refiner completed."""
        return self.model.refiner.delete_threshold

    @property
    def image_size(self) -> tuple[int, int]:
        """The resolution the model was trained at (checkpoints record it), else :data:`DEFAULT_IMAGE_SIZE`."""
        return tuple(self.model.image_size or DEFAULT_IMAGE_SIZE)

    @contextmanager
    def _inference_mode(self) -> Iterator[None]:
        """Eval mode, no gradients, the settings' precision; the model's mode is put back afterwards."""
        training = self.model.training
        self.model.eval()
        bf16 = self.settings.precision == "bf16"
        try:
            with torch.no_grad(), torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=bf16):
                yield
        finally:
            self.model.train(training)

    def run_batch(
        self,
        batch: dict,
        num_inference_steps: int | None = None,
        num_samples: int | None = None,
        generator: torch.Generator | None = None,
        uncertainty: bool | None = None,
    ) -> dict[str, torch.Tensor]:
        """A batch of :class:`~transdiff.data.sample.DepthSample` -> depth, uncertainty, refined depth, priors
        (B, C, H, W); steps, chains and whether the uncertainty is computed default to :attr:`settings`."""
        device = self.device
        batch = {k: v.to(device) if isinstance(v, torch.Tensor) else v for k, v in batch.items()}
        settings = self.settings
        with self._inference_mode():
            out = self.model.predict(
                batch,
                num_inference_steps or settings.num_inference_steps,
                num_samples or settings.num_samples,
                generator=generator,
                scheduler=self.scheduler,
                uncertainty=settings.uncertainty if uncertainty is None else uncertainty,
                eta=settings.eta,
            )
        out = {k: v.float() for k, v in out.items()}
        if (settings.keep_raw_outside_mask or settings.glass_median_px) and "mask_prob" not in out:
            raise ValueError(
                "keep_raw_outside_mask and glass_median_px need the predicted mask, but this batch carried its "
                "refined depth (a refined-depth cache): pass batches without refined_depth"
            )
        if settings.glass_median_px:
            out = smooth_glass_correction(out, settings.glass_median_px, self.glass_threshold)
        if settings.keep_raw_outside_mask:
            out = keep_sensor_depth(
                out, batch["raw_depth"], settings.keep_raw_margin_px, self.glass_threshold
            )
        return out

    def __call__(
        self,
        rgb: np.ndarray,
        depth: np.ndarray,
        K: np.ndarray,
        num_inference_steps: int | None = None,
        num_samples: int | None = None,
        generator: torch.Generator | None = None,
        image_size: tuple[int, int] | None = None,
    ) -> dict[str, np.ndarray]:
        """One camera frame: ``rgb`` (H, W, 3) uint8 or float in [0, 1], ``depth`` (H, W) finite metres (0 =
        missing), ``K`` (3, 3). Runs at ``image_size`` (H, W; default :attr:`image_size`); returns (h, w[, c])
        arrays at that size and its ``K``."""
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
        if not np.isfinite(depth).all() or (depth < 0).any():
            raise ValueError(
                f"depth holds {int((~np.isfinite(depth)).sum())} NaN/inf and {int((depth < 0).sum())} negative "
                "values: mark missing depth with 0 (e.g. np.nan_to_num(depth, nan=0.0, posinf=0.0))"
            )
        if depth.shape != rgb.shape[:2]:
            raise ValueError(f"depth {depth.shape} and rgb {rgb.shape[:2]} must have the same (H, W)")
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
        out = self.run_batch(batch, num_inference_steps, num_samples, generator)
        arrays = {k: v[0].float().cpu().numpy() for k, v in out.items()}
        arrays = {k: v[0] if v.shape[0] == 1 else np.moveaxis(v, 0, -1) for k, v in arrays.items()}
        return arrays | {"K": sample["K"].numpy()}
