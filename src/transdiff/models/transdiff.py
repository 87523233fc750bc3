"""TransDiff (paper section III): depth as the result of a conditioned denoising chain in a depth latent space.

Training (DDPM, T = 1000): the ground-truth depth is encoded by the frozen codec (latents cached per sample),
noised to a random t, and the RVCDB, conditioned on RGB and the initially refined depth, predicts the
configured target. The loss is ``ddim_weight * L_ddim + pixel_weight * L_pixel + latent_weight * L_latent``:

- ``L_ddim``: MSE between the network's output and its target (noise, clean latent or v) at the random t;
- ``L_latent``: MSE between the final latent estimate and the ground-truth latent;
- ``L_pixel``: the scale-invariant loss (:class:`~transdiff.models.losses.ScaleInvariantLoss`) of the depth decoded
  from the final estimate, plus (light decoder) that of the depth decoded from the ground-truth latent, which
  teaches the decoder the latent space itself.

``latent_target`` says what the chain denoises. ``depth``: the latent of the ground-truth depth, decoded by the
decoder (the paper's). ``correction``: the latent correction of the refined depth on the glass,
``correction_scale * (E(gt) - E(refined))`` inside the glass's latent cells and zero elsewhere, whose depth is
``refined + D(E(refined) + c / correction_scale) - D(E(refined))`` with the frozen codec ``E``, ``D``: a chain that
outputs zero returns the refined depth exactly (the denoiser's last layer starts at zero), so the network learns
only what is wrong with its condition, not the whole frame again.

``glass_weight * L_glass`` adds the mean absolute error (metres) on the transparent pixels of those same decoded
depths: the scale-invariant ``L_pixel`` spreads over the whole frame and forgives part of a global offset, while a
grasp needs the glass's absolute depth. ``glass_offset_weight * L_offset`` adds each glass's mean signed error,
counted once per glass (:func:`~transdiff.models.losses.glass_offset_error`): per-pixel terms let the network trade
one glass's offset against another's pixels and settle on one shift for all; this term asks where each glass is.

The final estimate is the one-step x_0 of the random-t prediction (``training_mode=standard``), or the result of
the K-step DDIM chain from pure noise run inside the training step with gradients through every step
(``training_mode=target_steps``, DiffusionDepth's "training with the target inference steps").

Inference: DDIM (deterministic unless ``eta`` > 0) in ``num_inference_steps`` steps; with ``num_samples`` > 1,
the per-pixel median of that many chains from different noise is the depth; their median absolute deviation and
the refined depth's own uncertainty (:func:`~transdiff.models.cleargrasp.refined_uncertainty`), added as
variances, are its uncertainty.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from pathlib import Path
from typing import Literal

import torch
import torch.nn.functional as F
from diffusers import SchedulerMixin

from transdiff.data.refined_cache import check_key
from transdiff.models.autoencoder import DepthAutoencoderModel, DepthCodec, SmallDepthAutoencoder
from transdiff.models.base import DepthCompletionModel, PlatformModel
from transdiff.models.checkpoint import model_from_checkpoint
from transdiff.models.cleargrasp import ClearGraspBaseline
from transdiff.models.diffusion import (
    DiffusionConfig,
    build_schedulers,
    ddim_sample,
    predicted_clean,
    training_target,
)
from transdiff.models.losses import ScaleInvariantLoss, glass_offset_error
from transdiff.models.rvcdb import RVCDB, GuidedDepthDecoder, LightDepthDecoder, VisualCondition
from transdiff.profiling import stage, timed

log = logging.getLogger(__name__)

Conditioning = Literal["refined", "only_rgb"]
LatentTarget = Literal["depth", "correction"]
TrainingMode = Literal["standard", "target_steps"]


def combined_uncertainty(*spreads: torch.Tensor | None) -> torch.Tensor | None:
    """The given spreads (metres: the chains', the refined depth's) added as variances, as independent sources of
    error; None where none is given."""
    given = [u for u in spreads if u is not None]
    return torch.sqrt(sum(u.square() for u in given)) if given else None


class TransDiff(DepthCompletionModel):
    """The diffusion stage. ``condition``, ``denoiser`` and ``decoder`` are partials completed with the codec's
    latent shape; ``refiner`` (a ClearGrasp baseline: priors + global optimization) gives the refined depth when
    a batch does not carry it from a refined-depth cache. The refiner is not part of this module's weights: its
    priors network is loaded from its own checkpoint."""

    stage = "transdiff"

    def __init__(
        self,
        codec: DepthCodec,
        condition: Callable[..., VisualCondition],
        denoiser: Callable[..., RVCDB],
        optimizer: Callable[..., torch.optim.Optimizer],
        num_inference_steps: int,
        scheduler: Callable[..., torch.optim.lr_scheduler.LRScheduler] | None = None,
        decoder: Callable[..., GuidedDepthDecoder | LightDepthDecoder] | None = None,
        refiner: ClearGraspBaseline | None = None,
        conditioning: Conditioning = "refined",
        autoencoder_checkpoint: str | None = None,
        diffusion: DiffusionConfig | None = None,
        training_mode: TrainingMode = "standard",
        target_steps: int | None = None,
        num_samples: int = 1,
        ddim_weight: float = 1.0,
        pixel_weight: float = 1.0,
        latent_weight: float = 1.0,
        glass_weight: float = 0.0,
        glass_offset_weight: float = 0.0,
        pixel_loss: ScaleInvariantLoss | None = None,
        sampling_seed: int = 0,
        uncertainty_input: bool = False,
        latent_target: LatentTarget = "depth",
        correction_scale: float = 8.0,
        raw_depth_input: bool = False,
    ):
        super().__init__(optimizer, scheduler)
        if conditioning not in ("refined", "only_rgb"):
            raise ValueError(f"transdiff: conditioning must be 'refined' or 'only_rgb', got {conditioning!r}")
        if training_mode not in ("standard", "target_steps"):
            raise ValueError(
                f"transdiff: training_mode must be 'standard' or 'target_steps', got {training_mode!r}"
            )
        if training_mode == "target_steps" and not (target_steps and target_steps >= 1):
            raise ValueError("transdiff: training_mode=target_steps needs model.target_steps >= 1")
        if latent_target not in ("depth", "correction"):
            raise ValueError(
                f"transdiff: latent_target must be 'depth' or 'correction', got {latent_target!r}"
            )
        if latent_target == "correction" and (conditioning != "refined" or decoder is not None):
            raise ValueError(
                "transdiff: latent_target=correction corrects the refined depth through the frozen codec: it needs "
                "conditioning=refined and model.decoder=null"
            )
        if correction_scale <= 0:
            raise ValueError(f"transdiff: correction_scale must be > 0, got {correction_scale}")
        diffusion = diffusion or DiffusionConfig()
        if latent_target == "correction" and diffusion.prediction_type != "sample":
            # the zero last layer means "no correction" only when the network outputs the clean latent: under
            # epsilon or v a zero output rescales the chain's starting noise into the depth (2.3 m and 0.4 m)
            raise ValueError(
                "transdiff: latent_target=correction needs diffusion.prediction_type=sample (an untrained chain "
                f"then returns the refined depth), got {diffusion.prediction_type!r}"
            )
        if raw_depth_input and conditioning != "refined":
            raise ValueError(
                "transdiff: model.raw_depth_input joins the refined depth's branch: it needs conditioning=refined"
            )
        if num_inference_steps < 1 or num_samples < 1:
            raise ValueError(
                "transdiff: num_inference_steps and num_samples must be >= 1, got "
                f"{num_inference_steps}, {num_samples}"
            )
        if training_mode == "target_steps" and target_steps != num_inference_steps:
            log.warning(
                "transdiff: trained for %d DDIM steps but set to infer with %d",
                target_steps,
                num_inference_steps,
            )
        self.codec = codec.requires_grad_(False)
        self.conditioning = conditioning
        self.uncertainty_input = uncertainty_input and conditioning == "refined"
        self.visual_condition = condition(
            use_refined_depth=conditioning == "refined",
            max_depth=codec.max_depth,
            uses_uncertainty=self.uncertainty_input,
            uses_raw_depth=raw_depth_input,
        )
        self.denoiser = denoiser(
            latent_channels=codec.latent_channels, condition_channels=self.visual_condition.channels
        )
        self.latent_target = latent_target
        self.correction_scale = correction_scale
        if latent_target == "correction":
            last = self.denoiser.out[-1].module
            torch.nn.init.zeros_(last.weight)
            torch.nn.init.zeros_(last.bias)
        self.decoder = (
            decoder(
                latent_channels=codec.latent_channels,
                downsample=codec.downsample,
                max_depth=codec.max_depth,
                **({"uses_uncertainty": True} if self.uncertainty_input else {}),
            )
            if decoder is not None
            else None
        )
        # not a submodule: its priors network has a checkpoint of its own and must not enter this one's
        object.__setattr__(self, "refiner", refiner)
        self.autoencoder_checkpoint = autoencoder_checkpoint
        self.diffusion_config = diffusion
        self.train_scheduler, self.chain_scheduler = build_schedulers(self.diffusion_config)
        _, self.sampling_scheduler = build_schedulers(self.diffusion_config)
        self.training_mode = training_mode
        self.target_steps = target_steps
        self.num_inference_steps = num_inference_steps
        self.num_samples = num_samples
        self.weights = {
            "ddim": ddim_weight,
            "pixel": pixel_weight,
            "latent": latent_weight,
            "glass": glass_weight,
            "glass_offset": glass_offset_weight,
        }
        self.pixel_loss = pixel_loss or ScaleInvariantLoss()
        self.sampling_seed = sampling_seed
        self._latents: dict[tuple[str, bool], torch.Tensor] = {}
        self._warned_no_cache = False
        self._codec_published = False

    # -- set-up ------------------------------------------------------------------------------------------------

    def setup(self, stage: str) -> None:
        if stage == "fit":
            self._load_autoencoder()
        datamodule = getattr(self.trainer, "datamodule", None)
        directory = getattr(datamodule, "refined_cache", None)
        if self.conditioning == "refined" and directory:
            if self.refiner is None:
                raise ValueError(
                    "transdiff: refined conditioning reads a refined-depth cache but has no model.refiner to "
                    "check it against; set model.refiner to the settings that built the cache"
                )
            check_key(Path(directory), self.refiner.cache_key(datamodule.image_size))

    def load_published(self, source: PlatformModel) -> None:
        super().load_published(source)
        self._codec_published = True  # the published codec is the one its denoiser was trained with

    def _load_autoencoder(self) -> None:
        if not isinstance(self.codec, SmallDepthAutoencoder) or self._codec_published:
            return  # a pretrained codec (DiffusersVAE) or a published model brought its weights
        if not self.autoencoder_checkpoint:
            raise ValueError(
                "transdiff needs a trained depth autoencoder: checkpoints.autoencoder=<run>/checkpoints/"
                "<file>.ckpt of `transdiff-train experiment=autoencoder` (or model/codec=diffusers_vae)"
            )
        autoencoder = model_from_checkpoint(
            self.autoencoder_checkpoint, expected_stage=DepthAutoencoderModel.stage
        )
        try:
            self.codec.load_state_dict(autoencoder.codec.state_dict())
        except RuntimeError as error:
            raise ValueError(
                f"{self.autoencoder_checkpoint}: its autoencoder has another architecture than model.codec "
                f"({error}); set model.codec to the autoencoder run's model.codec"
            ) from error
        log.info("transdiff: codec weights from %s", self.autoencoder_checkpoint)

    def _refiner_to_device(self) -> None:
        if self.refiner is not None:
            self.refiner.to(self.device)

    def on_fit_start(self) -> None:
        self._refiner_to_device()

    def on_test_start(self) -> None:
        self._refiner_to_device()

    def on_predict_start(self) -> None:
        self._refiner_to_device()

    # -- the pieces --------------------------------------------------------------------------------------------

    def latent_size(self, image_size: tuple[int, int]) -> tuple[int, int]:
        f = self.codec.downsample
        if image_size[0] % f or image_size[1] % f:
            raise ValueError(
                f"image size {tuple(image_size)} is not divisible by the codec's downsampling {f}; "
                "choose data.image_size as multiples of it (e.g. [240, 320])"
            )
        return image_size[0] // f, image_size[1] // f

    def refine(self, batch: dict, uncertainty: bool = True) -> dict[str, torch.Tensor]:
        """The initially refined depth (and priors, when computed here); ``{}`` for only-RGB conditioning.
        ``uncertainty``: whether anything after the networks reads the refined depth's uncertainty (the networks
        themselves take it with ``uncertainty_input``)."""
        if self.conditioning == "only_rgb":
            return {}
        if "refined_depth" in batch:
            cached = {"depth": batch["refined_depth"], "uncertainty": batch.get("refined_uncertainty")}
            return {k: v for k, v in cached.items() if v is not None}
        if self.refiner is None:
            raise ValueError(
                "transdiff: refined conditioning needs model.refiner (priors + global optimization) or batches "
                "with refined_depth (data.refined_cache=<folder of transdiff-refine>)"
            )
        if self.training and not self._warned_no_cache:
            log.warning(
                "transdiff: no refined-depth cache, the global optimization runs at every training step; "
                "build one with transdiff-refine and set data.refined_cache"
            )
            self._warned_no_cache = True
        # a training step reads only the depth, unless the networks take its uncertainty
        return self.refiner.refine(
            batch, uncertainty=self.uncertainty_input or (uncertainty and not self.training)
        )

    def gt_latents(self, batch: dict) -> torch.Tensor:
        """Latents of the ground truth; in training, cached per (sample, mirrored) since the codec is frozen
        (not for crops: a window is seldom drawn twice)."""
        gt = batch["gt_depth"]
        if not self.training or "crop_origin" in batch:
            with torch.no_grad():
                return self.codec.encode(gt).float()
        flipped = batch.get("flipped")
        keys = [
            (sample_id, bool(flipped[i]) if flipped is not None else False)
            for i, sample_id in enumerate(batch["sample_id"])
        ]
        missing = [i for i, key in enumerate(keys) if key not in self._latents]
        if missing:
            with torch.no_grad():
                encoded = self.codec.encode(gt[missing]).float()
            self._latents.update({keys[i]: z for i, z in zip(missing, encoded, strict=True)})
        return torch.stack([self._latents[key] for key in keys]).to(gt.device)

    def decode(
        self,
        latent: torch.Tensor,
        rgb: torch.Tensor,
        refined_depth: torch.Tensor | None,
        refined_uncertainty: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Depth (B, 1, H, W) metres from latents: the corrected refined depth (``latent_target=correction``),
        the decoder (guided by the frame) if there is one, else the codec's."""
        if self.latent_target == "correction":
            return self.corrected_depth(latent, refined_depth)
        if self.decoder is None:
            return self.codec.decode(latent).float()
        return self.decoder(latent, rgb, refined_depth, refined_uncertainty)

    def decode_chains(
        self,
        latent: torch.Tensor,
        rgb: torch.Tensor,
        refined_depth: torch.Tensor | None,
        n: int,
        refined_uncertainty: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """:meth:`decode` of ``n`` chains' latents per frame (B * n, in frame order), the guided decoder's
        features of each frame computed once for its chains."""
        if self.latent_target == "correction":
            return self.corrected_depth(latent, refined_depth, n)
        if isinstance(self.decoder, GuidedDepthDecoder):
            frame = self.decoder.frame_features(rgb, refined_depth, refined_uncertainty)
            return self.decoder.decode(latent, frame)
        guide = refined_depth.repeat_interleave(n, dim=0) if refined_depth is not None else None
        return self.decode(latent, rgb.repeat_interleave(n, dim=0), guide)

    def corrected_depth(
        self, correction: torch.Tensor, refined_depth: torch.Tensor, n: int = 1
    ) -> torch.Tensor:
        """``refined + D(E(refined) + c / correction_scale) - D(E(refined))`` for ``n`` chains' corrections per
        frame (consecutive): the codec's own error on the refined depth cancels, so a zero correction is the
        refined depth to the bit."""
        with torch.no_grad():
            base = self.codec.encode(refined_depth).float().repeat_interleave(n, dim=0)
            unchanged = self.codec.decode(base).float()
        moved = self.codec.decode(base + correction / self.correction_scale).float()
        return (refined_depth.repeat_interleave(n, dim=0) + (moved - unchanged)).clamp(min=0.0)

    def glass_correction(self, batch: dict, clean: torch.Tensor, refined_depth: torch.Tensor) -> torch.Tensor:
        """The training target of ``latent_target=correction``: the scaled latent difference between the ground
        truth and the refined depth in the latent cells that hold glass, zero elsewhere (where the pipeline keeps
        the sensor's depth)."""
        with torch.no_grad():
            cells = F.max_pool2d(batch["mask"].float(), self.codec.downsample)
            return self.correction_scale * (clean - self.codec.encode(refined_depth).float()) * cells

    def condition(
        self,
        batch: dict,
        refined_depth: torch.Tensor | None,
        refined_uncertainty: torch.Tensor | None = None,
    ) -> torch.Tensor:
        size = self.latent_size(batch["rgb"].shape[-2:])
        raw = batch.get("raw_depth") if self.visual_condition.uses_raw_depth else None
        return self.visual_condition(batch["rgb"], refined_depth, size, refined_uncertainty, raw)

    # -- training ----------------------------------------------------------------------------------------------

    def training_step(self, batch: dict, batch_idx: int) -> torch.Tensor:
        clean = self.gt_latents(batch)
        refined = self.refine(batch)
        guide = refined.get("depth"), refined.get("uncertainty")
        condition = self.condition(batch, *guide)
        target = clean if self.latent_target == "depth" else self.glass_correction(batch, clean, guide[0])
        noise = torch.randn_like(target)
        timesteps = torch.randint(
            0, self.train_scheduler.config.num_train_timesteps, (target.shape[0],), device=target.device
        )
        noisy = self.train_scheduler.add_noise(target, noise, timesteps)
        output = self.denoiser(noisy, timesteps, condition).float()
        ddim = F.mse_loss(output, training_target(self.train_scheduler, target, noise, timesteps))
        if self.training_mode == "standard":
            estimate = predicted_clean(self.train_scheduler, output, noisy, timesteps)
        else:
            estimate = ddim_sample(
                lambda x, t: self.denoiser(x, t, condition).float(),
                self.chain_scheduler,
                torch.randn_like(target),
                self.target_steps,
            )
        latent = F.mse_loss(estimate, target)
        gt = batch["gt_depth"]
        decoded = [self.decode(estimate, batch["rgb"], *guide)]
        if self.decoder is not None:
            decoded.append(self.decode(clean, batch["rgb"], *guide))
        pixel = sum(self.pixel_loss(depth, gt) for depth in decoded)
        on_glass = (batch["mask"] & (gt > 0)).float()
        glass = sum(
            ((depth - gt).abs() * on_glass).sum() / on_glass.sum().clamp(min=1.0) for depth in decoded
        )
        losses = {"ddim": ddim, "pixel": pixel, "latent": latent, "glass": glass}
        if self.weights["glass_offset"]:
            losses["glass_offset"] = sum(
                glass_offset_error(depth, gt, batch.get("glass_ids")) for depth in decoded
            )
        loss = sum(self.weights[name] * value for name, value in losses.items())
        self.log_dict(
            {"train/loss": loss} | {f"train/{name}": value for name, value in losses.items()},
            prog_bar=True,
            batch_size=clean.shape[0],
        )
        return loss

    # -- inference ---------------------------------------------------------------------------------------------

    @torch.no_grad()
    def sample(
        self,
        batch: dict,
        refined_depth: torch.Tensor | None,
        num_inference_steps: int | None = None,
        num_samples: int | None = None,
        generator: torch.Generator | None = None,
        scheduler: SchedulerMixin | None = None,
        refined_uncertainty: torch.Tensor | None = None,
        eta: float = 0.0,
    ) -> dict[str, torch.Tensor]:
        """``depth`` (B, 1, H, W) metres: the median of ``num_samples`` chains of ``scheduler`` (default: the
        model's DDIM, with DDIM's ``eta``), and with more than one chain ``uncertainty``, their per-pixel median
        absolute deviation (torch's median: the lower middle value)."""
        steps = num_inference_steps or self.num_inference_steps
        n = num_samples or self.num_samples
        with stage("condition"):
            condition = self.condition(batch, refined_depth, refined_uncertainty)
            # the condition's part of the denoiser's input, once for every step of every chain
            features = self.denoiser.condition_features(condition)
        b, _, h, w = condition.shape
        if generator is None:
            generator = torch.Generator(device=condition.device).manual_seed(self.sampling_seed)
        noise = torch.randn(
            (b * n, self.codec.latent_channels, h, w), generator=generator, device=condition.device
        )
        denoise = timed("denoiser step", lambda x, t: self.denoiser.denoise(x, t, features).float())
        with stage("diffusion"):
            latent = ddim_sample(denoise, scheduler or self.sampling_scheduler, noise, steps, eta, generator)
        with stage("decode"):
            depths = self.decode_chains(latent, batch["rgb"], refined_depth, n, refined_uncertainty)
            depths = depths.unflatten(0, (b, n))
            median = depths.median(dim=1).values
            out = {"depth": median}
            if n > 1:
                out["uncertainty"] = (depths - median[:, None]).abs().median(dim=1).values
        return out

    def predict(
        self,
        batch: dict,
        num_inference_steps: int | None = None,
        num_samples: int | None = None,
        generator: torch.Generator | None = None,
        scheduler: SchedulerMixin | None = None,
        uncertainty: bool = True,
        eta: float = 0.0,
    ) -> dict[str, torch.Tensor]:
        """The whole method on a batch: refined depth (priors + global optimization, or the cache), then
        ``num_inference_steps`` DDIM steps (of DDIM's ``eta``) in ``num_samples`` chains (defaults: the model's).
        Returns ``depth``, ``uncertainty`` (unless ``uncertainty`` is false: then the refined depth's eigenmodes
        are not computed either, unless the networks take them), ``refined_depth`` and, when computed here, the
        priors ``mask_prob``, ``boundary_prob``, ``normals``. The uncertainty adds, as variances, the chains'
        spread (several samples) and the refined depth's own
        (:func:`~transdiff.models.cleargrasp.refined_uncertainty`): the chains correct the refined depth by a
        millimetre or so, and where it is wrong they do not know it."""
        with stage("total"):
            intermediate = self.refine(batch, uncertainty)
            refined = intermediate.pop("depth", None)
            out = self.sample(
                batch,
                refined,
                num_inference_steps,
                num_samples,
                generator,
                scheduler,
                refined_uncertainty=intermediate.get("uncertainty"),
                eta=eta,
            )
        combined = combined_uncertainty(out.get("uncertainty"), intermediate.pop("uncertainty", None))
        if combined is not None and uncertainty:
            out["uncertainty"] = combined
        else:
            out.pop("uncertainty", None)
        if refined is not None:
            out["refined_depth"] = refined
        return out | intermediate

    def predict_depth(self, batch: dict) -> torch.Tensor:
        return self.predict(batch, num_samples=1, uncertainty=False)["depth"]

    def test_step(self, batch: dict, batch_idx: int) -> dict:
        out = self.predict(batch)
        return {k: out[k] for k in ("depth", "uncertainty") if k in out}

    def predict_step(self, batch: dict, batch_idx: int) -> dict:
        return self.predict(batch) | {"sample_id": batch["sample_id"]}
