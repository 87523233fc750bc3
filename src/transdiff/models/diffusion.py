"""All of the platform's use of diffusers' schedulers: DDPM for training, DDIM for sampling, one config.

The two schedulers are built from the same config, so they share betas and prediction type (checked, since a
DDIM that reads the network's output as another quantity than it was trained on samples garbage). Training and
sampling keep separate scheduler instances: ``set_timesteps`` mutates a scheduler. Few-step sampling uses
``timestep_spacing="trailing"``, which starts the chain at t = T - 1 (pure noise) whatever the number of steps.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Literal

import torch
from diffusers import DDIMScheduler, DDPMScheduler, SchedulerMixin

PredictionType = Literal["epsilon", "sample", "v_prediction"]


@dataclass
class DiffusionConfig:
    """The noise schedule. ``prediction_type``: what the network predicts (the noise, the clean latent, or v)."""

    num_train_timesteps: int = 1000
    beta_schedule: str = "scaled_linear"
    beta_start: float = 0.00085
    beta_end: float = 0.012
    prediction_type: PredictionType = "sample"
    timestep_spacing: str = "trailing"
    #: rescale betas so that the last step is pure noise (Lin et al. 2024); pairs with v_prediction
    rescale_betas_zero_snr: bool = False


def build_schedulers(config: DiffusionConfig) -> tuple[DDPMScheduler, DDIMScheduler]:
    """DDPM (training: noising and targets) and the DDIM (sampling) of the same settings."""
    if config.prediction_type not in ("epsilon", "sample", "v_prediction"):
        raise ValueError(
            f"diffusion.prediction_type must be epsilon, sample or v_prediction, got {config.prediction_type!r}"
        )
    settings = asdict(config)
    spacing = settings.pop("timestep_spacing")
    ddpm = DDPMScheduler(**settings, clip_sample=False)
    # built from the same settings rather than ``from_config``, which imports every compatible scheduler (1 s
    # of a command's start-up: DPM-Solver's import of scipy.stats)
    ddim = DDIMScheduler(**settings, timestep_spacing=spacing, clip_sample=False, set_alpha_to_one=True)
    if ddim.config.prediction_type != ddpm.config.prediction_type:
        raise AssertionError("DDIM and DDPM disagree on the prediction type")
    return ddpm, ddim


def _alphas(
    scheduler: DDPMScheduler, timesteps: torch.Tensor, like: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """sqrt(alpha_bar_t) and sqrt(1 - alpha_bar_t) per batch element, shaped to broadcast over ``like``."""
    alpha_bar = scheduler.alphas_cumprod.to(like.device)[timesteps.to(like.device)].to(like.dtype)
    shape = (-1,) + (1,) * (like.dim() - 1)
    return alpha_bar.sqrt().view(shape), (1 - alpha_bar).sqrt().view(shape)


def training_target(
    scheduler: DDPMScheduler, clean: torch.Tensor, noise: torch.Tensor, timesteps: torch.Tensor
) -> torch.Tensor:
    """What the network must output for ``x_t = add_noise(clean, noise, t)`` under the prediction type."""
    kind = scheduler.config.prediction_type
    if kind == "epsilon":
        return noise
    if kind == "sample":
        return clean
    return scheduler.get_velocity(clean, noise, timesteps)


def predicted_clean(
    scheduler: DDPMScheduler, output: torch.Tensor, noisy: torch.Tensor, timesteps: torch.Tensor
) -> torch.Tensor:
    """The clean latent x_0 implied by the network's ``output`` at (per-sample) ``timesteps``."""
    kind = scheduler.config.prediction_type
    if kind == "sample":
        return output
    a, s = _alphas(scheduler, timesteps, noisy)
    if kind == "epsilon":
        return (noisy - s * output) / a
    return a * noisy - s * output


def ddim_sample(
    denoise: Callable[[torch.Tensor, torch.Tensor], torch.Tensor],
    scheduler: SchedulerMixin,
    noise: torch.Tensor,
    num_inference_steps: int,
    eta: float = 0.0,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """Run the chain from ``noise`` in ``num_inference_steps`` steps of ``scheduler``; ``denoise(x_t, t)`` is the
    network. DDIM is deterministic at ``eta`` = 0 (the default); ``eta`` = 1 adds DDPM's posterior noise at each
    step, drawn from ``generator``. Any other diffusers scheduler built from the same config
    (``DPMSolverMultistepScheduler.from_config(ddim.config)``) steps as it does by itself (``eta`` must then be 0).

    Differentiable: called under autograd it back-propagates through every step (``target_steps`` training).
    ``scheduler`` is mutated (``set_timesteps``): pass one that no other code uses concurrently.
    """
    if num_inference_steps < 1:
        raise ValueError(f"num_inference_steps must be >= 1, got {num_inference_steps}")
    if eta < 0:
        raise ValueError(f"eta must be >= 0 (0: deterministic DDIM, 1: DDPM's noise), got {eta}")
    ddim = isinstance(scheduler, DDIMScheduler)
    if eta and not ddim:
        raise ValueError(f"eta is DDIM's; {type(scheduler).__name__} takes none: leave eta at 0")
    stochastic = {"eta": eta, "generator": generator} if ddim else {}
    scheduler.set_timesteps(num_inference_steps, device=noise.device)
    sample = noise * scheduler.init_noise_sigma
    for t in scheduler.timesteps:
        timesteps = t.expand(sample.shape[0])
        output = denoise(scheduler.scale_model_input(sample, t), timesteps)
        sample = scheduler.step(output, t, sample, **stochastic).prev_sample
    return sample
