"""The diffusion stage piece by piece: schedulers, codecs, RVCDB, losses, training modes, sampling, pipeline."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from transdiff.models.autoencoder import (
    DepthAutoencoderModel,
    DiffusersVAE,
    SmallDepthAutoencoder,
    depth_to_image,
    image_to_depth,
)
from transdiff.models.diffusion import (
    DiffusionConfig,
    build_schedulers,
    ddim_sample,
    predicted_clean,
    training_target,
)
from transdiff.models.losses import MaskedL1GradientLoss, ScaleInvariantLoss, glass_offset_error
from transdiff.models.rvcdb import (
    RVCDB,
    GuidedDepthDecoder,
    LightDepthDecoder,
    SelfAttention,
    VisualCondition,
    resize_to,
)
from transdiff.models.transdiff import TransDiff


def random_codec() -> SmallDepthAutoencoder:
    """An untrained codec whose latents carry more than the patch means (its last layer starts at zero)."""
    codec = SmallDepthAutoencoder(widths=(8, 8, 8), latent_channels=4)
    torch.nn.init.normal_(codec.encoder[-1].module.weight, std=0.3)
    return codec


def tiny_transdiff(**settings) -> TransDiff:
    from functools import partial

    defaults = dict(
        codec=random_codec(),
        condition=partial(VisualCondition, channels=16, widths=(8, 16)),
        denoiser=partial(RVCDB, channels=32, num_blocks=2, attention_heads=2),
        decoder=partial(GuidedDepthDecoder, channels=8),
        optimizer=partial(torch.optim.AdamW, lr=3e-3),
        num_inference_steps=4,
        glass_weight=1.0,
    )
    return TransDiff(**(defaults | settings))


def scene_batch(n: int = 2, size: tuple[int, int] = (32, 32), seed: int = 0) -> dict:
    """A tilted plane with a raised box (the "glass"); the refined depth is the truth plus a smooth error."""
    g = torch.Generator().manual_seed(seed)
    h, w = size
    y, x = torch.meshgrid(torch.linspace(0, 1, h), torch.linspace(0, 1, w), indexing="ij")
    gt = (0.9 + 0.2 * y)[None, None].repeat(n, 1, 1, 1)
    mask = torch.zeros(n, 1, h, w, dtype=torch.bool)
    mask[:, :, h // 4 : h // 2, w // 4 : 3 * w // 4] = True
    gt = torch.where(mask, gt - 0.15, gt)
    return {
        "rgb": torch.rand(n, 3, h, w, generator=g) * 0.2 + mask * 0.6,
        "gt_depth": gt,
        "refined_depth": gt + 0.03 * torch.sin(6 * x),
        "raw_depth": torch.where(mask, torch.zeros_like(gt), gt),
        "mask": mask,
        "sample_id": [f"s{i}" for i in range(n)],
    }


def fit(model: TransDiff, batch: dict, steps: int) -> None:
    """``steps`` optimizer steps of the model's own training step on one batch; leaves it in eval mode."""
    optimizer = model.configure_optimizers()
    model.train()
    for _ in range(steps):
        loss = model.training_step(batch, 0)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    model.eval()


# -- schedulers --------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("prediction_type", ["epsilon", "sample", "v_prediction"])
def test_ddpm_and_ddim_share_betas_and_prediction_type(prediction_type):
    ddpm, ddim = build_schedulers(DiffusionConfig(prediction_type=prediction_type))
    assert torch.equal(ddpm.alphas_cumprod, ddim.alphas_cumprod)
    assert ddpm.config.prediction_type == ddim.config.prediction_type == prediction_type
    assert ddim.config.timestep_spacing == "trailing"
    ddim.set_timesteps(2)
    assert ddim.timesteps.tolist() == [999, 499]  # trailing: the chain starts from pure noise


@pytest.mark.parametrize("zero_snr", [False, True])
def test_ddim_is_the_one_diffusers_derives_from_the_ddpm_config(zero_snr):
    """Built from the settings directly (no ``from_config``, which imports every compatible scheduler): the same
    config as the derived one, key for key."""
    from diffusers import DDIMScheduler

    config = DiffusionConfig(prediction_type="v_prediction", rescale_betas_zero_snr=zero_snr)
    ddpm, ddim = build_schedulers(config)
    derived = DDIMScheduler.from_config(
        ddpm.config, timestep_spacing="trailing", clip_sample=False, set_alpha_to_one=True
    )
    assert dict(ddim.config) == dict(derived.config)
    assert torch.equal(ddim.alphas_cumprod, derived.alphas_cumprod)


@pytest.mark.parametrize("prediction_type", ["epsilon", "sample", "v_prediction"])
def test_the_target_implies_the_clean_latent_back(prediction_type):
    ddpm, _ = build_schedulers(DiffusionConfig(prediction_type=prediction_type))
    clean, noise = torch.randn(5, 4, 3, 3, dtype=torch.float64), torch.randn(5, 4, 3, 3, dtype=torch.float64)
    t = torch.tensor([0, 10, 400, 800, 999])
    noisy = ddpm.add_noise(clean, noise, t)
    recovered = predicted_clean(ddpm, training_target(ddpm, clean, noise, t), noisy, t)
    assert torch.allclose(recovered, clean, atol=1e-6)


@pytest.mark.parametrize("eta", [0.0, 1.0])
@pytest.mark.parametrize("prediction_type", ["epsilon", "sample", "v_prediction"])
@pytest.mark.parametrize("steps", [1, 2, 5, 20])
def test_ddim_with_an_oracle_denoiser_lands_on_the_clean_latent(prediction_type, steps, eta):
    """Whatever the steps and eta: a network that always predicts the truth for the current x_t makes DDIM exact
    (the last step, to alpha_bar = 1, adds no noise)."""
    ddpm, ddim = build_schedulers(DiffusionConfig(prediction_type=prediction_type))
    clean = torch.randn(2, 4, 3, 3, dtype=torch.float64)

    def oracle(noisy, t):
        a = ddpm.alphas_cumprod[t].to(torch.float64).view(-1, 1, 1, 1)
        noise = (noisy - a.sqrt() * clean) / (1 - a).sqrt()
        return training_target(ddpm, clean, noise, t)

    generator = torch.Generator().manual_seed(0)
    out = ddim_sample(oracle, ddim, torch.randn(2, 4, 3, 3, dtype=torch.float64), steps, eta, generator)
    assert torch.allclose(out, clean, atol=1e-5)


def test_ddim_eta_adds_seeded_noise_to_each_step():
    """A network that halves its input: at eta 0 the chain is a function of its starting noise; at eta 1 each
    step adds fresh noise, the same for the same generator seed."""
    _, ddim = build_schedulers(DiffusionConfig())
    start = torch.randn(1, 4, 6, 6, generator=torch.Generator().manual_seed(1))

    def run(eta, seed):
        return ddim_sample(lambda x, t: 0.5 * x, ddim, start, 5, eta, torch.Generator().manual_seed(seed))

    torch.testing.assert_close(run(0.0, 0), run(0.0, 1), rtol=0, atol=0)
    torch.testing.assert_close(run(1.0, 3), run(1.0, 3), rtol=0, atol=0)
    assert (run(1.0, 3) - run(1.0, 4)).abs().max() > 0.01
    assert (run(1.0, 3) - run(0.0, 3)).abs().max() > 0.01


def test_target_steps_chain_backpropagates_through_every_step():
    _, ddim = build_schedulers(DiffusionConfig())
    net = torch.nn.Conv2d(4, 4, 3, padding=1)
    inputs = []

    def denoise(x, t):
        x.retain_grad()
        inputs.append(x)
        return net(x)

    out = ddim_sample(denoise, ddim, torch.randn(1, 4, 6, 6, requires_grad=True), num_inference_steps=3)
    out.square().mean().backward()
    assert len(inputs) == 3
    assert all(x.grad is not None and x.grad.abs().sum() > 0 for x in inputs)


def test_bad_scheduler_settings_are_refused():
    with pytest.raises(ValueError, match="prediction_type"):
        build_schedulers(DiffusionConfig(prediction_type="x0"))
    with pytest.raises(ValueError, match="steps"):
        ddim_sample(lambda x, t: x, build_schedulers(DiffusionConfig())[1], torch.zeros(1, 1, 2, 2), 0)
    with pytest.raises(ValueError, match="eta must be >= 0"):
        ddim_sample(lambda x, t: x, build_schedulers(DiffusionConfig())[1], torch.zeros(1, 1, 2, 2), 2, -0.5)
    with pytest.raises(ValueError, match="eta is DDIM's"):
        ddim_sample(lambda x, t: x, build_schedulers(DiffusionConfig())[0], torch.zeros(1, 1, 2, 2), 2, 1.0)


# -- codecs and loss ---------------------------------------------------------------------------------------------


def test_depth_image_encoding_round_trips_and_clamps():
    depth = torch.tensor([[[[0.0, 0.75, 1.5, 3.0, 4.0]]]])
    image = depth_to_image(depth, max_depth=3.0)
    assert image.shape == (1, 3, 1, 5)
    assert image[0, :, 0].tolist() == [[-1.0, -0.5, 0.0, 1.0, 1.0]] * 3
    assert torch.allclose(image_to_depth(image, 3.0), depth.clamp(max=3.0))


def test_small_autoencoder_shapes_scale_and_size_check():
    codec = SmallDepthAutoencoder(widths=(8, 8, 8), latent_channels=4)
    assert codec.downsample == 4
    latent = codec.encode(torch.rand(2, 1, 16, 24) + 0.5)
    assert latent.shape == (2, 4, 4, 6)
    codec.latent_scale.fill_(2.0)
    assert torch.allclose(
        codec.encode(torch.ones(1, 1, 8, 8)), 2 * codec.encode_unscaled(torch.ones(1, 1, 8, 8))
    )
    assert codec.decode(latent).shape == (2, 1, 16, 24)
    with pytest.raises(ValueError, match="divisible"):
        codec.encode(torch.rand(1, 1, 10, 16))


def test_autoencoder_stage_learns_to_reconstruct_depth():
    from functools import partial

    torch.manual_seed(0)
    model = DepthAutoencoderModel(
        SmallDepthAutoencoder(widths=(8, 16, 16), latent_channels=4), partial(torch.optim.Adam, lr=3e-3)
    )
    batch = scene_batch(4)
    optimizer = model.configure_optimizers()
    errors = []
    for _ in range(100):
        loss = model.training_step(batch, 0)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        with torch.no_grad():
            errors.append(float((model.predict_depth(batch) - batch["gt_depth"]).square().mean().sqrt()))
    assert errors[-1] < 0.25 * errors[0] and errors[-1] < 0.08, errors[::20]
    # the latent scale tracks 1 / std of the latents
    std = model.codec.encode_unscaled(batch["gt_depth"]).std().detach()
    assert float(model.codec.latent_scale * std) == pytest.approx(1.0, rel=0.3)


def tiny_vae_folder(path) -> str:
    """A small randomly initialised AutoencoderKL saved like a Stable Diffusion ``vae`` folder."""
    from diffusers import AutoencoderKL

    AutoencoderKL(
        block_out_channels=(8, 16),
        down_block_types=("DownEncoderBlock2D",) * 2,
        up_block_types=("UpDecoderBlock2D",) * 2,
        latent_channels=4,
        norm_num_groups=4,
        layers_per_block=1,
        scaling_factor=0.5,
    ).save_pretrained(path)
    return str(path)


def test_diffusers_autoencoder_kl_loads_from_a_local_folder(tmp_path):
    from diffusers import AutoencoderKL

    codec = DiffusersVAE(tiny_vae_folder(tmp_path / "vae"))
    vae = AutoencoderKL.from_pretrained(str(tmp_path / "vae"))
    assert (codec.latent_channels, codec.downsample, codec.scaling_factor) == (4, 2, 0.5)
    depth = torch.rand(1, 1, 16, 16) + 0.5
    latent = codec.encode(depth)
    assert latent.shape == (1, 4, 8, 8)
    expected = vae.encode(depth_to_image(depth, 3.0)).latent_dist.mean * 0.5
    assert torch.allclose(latent, expected, atol=1e-5)
    assert codec.decode(latent).shape == (1, 1, 16, 16)
    assert not any(p.requires_grad for p in codec.parameters())
    with pytest.raises(FileNotFoundError, match="AutoencoderKL"):
        DiffusersVAE(str(tmp_path / "missing"))


def test_scale_invariant_loss_against_hand_computed_values():
    gt = torch.tensor([1.0, 2.0, 0.0, 4.0]).view(1, 1, 2, 2)
    pred = torch.tensor([1.5, 1.0, 9.0, 4.0]).view(1, 1, 2, 2)  # d = 0.5, -1, (gt missing), 0
    linear = dict(log_depth=False)
    mean_sq, mean = (0.25 + 1 + 0) / 3, (0.5 - 1 + 0) / 3
    assert float(ScaleInvariantLoss(0.0, **linear)(pred, gt)) == pytest.approx(math.sqrt(mean_sq))
    assert float(ScaleInvariantLoss(0.85, -1.0, **linear)(pred, gt)) == pytest.approx(
        math.sqrt(mean_sq - 0.85 * mean**2)
    )
    assert float(ScaleInvariantLoss(0.85, 1.0, **linear)(pred, gt)) == pytest.approx(
        math.sqrt(mean_sq + 0.85 * mean**2)
    )
    # on log depth with lambda = 1 a global scale error costs nothing (down to the sqrt's floor, sqrt(eps))
    assert float(ScaleInvariantLoss(1.0, -1.0)(2 * gt, gt)) == pytest.approx(1e-3, abs=1e-6)
    assert float(ScaleInvariantLoss(0.0, -1.0)(2 * gt, gt)) == pytest.approx(math.log(2))
    with pytest.raises(ValueError, match="sign"):
        ScaleInvariantLoss(sign=0.5)


def test_the_glass_offset_term_counts_each_glass_once_by_its_mean_signed_error():
    """Two frames by hand: frame 0 has glass 1 (two pixels, +2 and 0 cm: +1 on the mean) and glass 2 (one pixel,
    -3 cm; a third pixel without ground truth left out), frame 1 a glass 1 of its own (+4 and -4: 0 on the mean):
    (1 + 3 + 0) / 3 cm. The term joins the L1 loss at its weight, and refuses a batch without instances."""
    gt = torch.tensor([[1.0, 1.0, 1.0, 0.0], [2.0, 2.0, 2.0, 2.0]]).view(2, 1, 1, 4)
    pred = gt + torch.tensor([[0.02, 0.0, -0.03, 0.5], [0.04, -0.04, 0.0, 0.0]]).view(2, 1, 1, 4)
    ids = torch.tensor([[1, 1, 2, 2], [1, 1, 0, 0]]).view(2, 1, 1, 4)
    assert float(glass_offset_error(pred, gt, ids)) == pytest.approx(0.04 / 3)
    assert float(glass_offset_error(pred, gt, torch.zeros_like(ids))) == 0.0
    mask = ids > 0
    plain = MaskedL1GradientLoss(gradient_weight=0.0)(pred, gt, mask)
    weighted = MaskedL1GradientLoss(gradient_weight=0.0, glass_offset_weight=2.0)(pred, gt, mask, ids)
    assert float(weighted["glass_offset"]) == pytest.approx(0.04 / 3)
    assert float(weighted["loss"]) == pytest.approx(float(plain["loss"]) + 2.0 * 0.04 / 3)
    with pytest.raises(ValueError, match="glass_ids"):
        MaskedL1GradientLoss(glass_offset_weight=1.0)(pred, gt, mask)


# -- the RVCDB and the model -------------------------------------------------------------------------------------


@pytest.mark.parametrize("use_refined_depth", [True, False])
def test_components_forward_and_backward(use_refined_depth):
    condition = VisualCondition(channels=16, widths=(8, 16, 16), use_refined_depth=use_refined_depth)
    denoiser = RVCDB(latent_channels=4, condition_channels=16, channels=32, num_blocks=2, attention_heads=2)
    decoders = [
        cls(latent_channels=4, channels=8, downsample=4) for cls in (LightDepthDecoder, GuidedDepthDecoder)
    ]
    batch = scene_batch(2, (32, 48))
    refined = batch["refined_depth"] if use_refined_depth else None
    c = condition(batch["rgb"], refined, (8, 12))
    assert c.shape == (2, 16, 8, 12)
    out = denoiser(torch.randn(2, 4, 8, 12), torch.tensor([3, 900]), c)
    assert out.shape == (2, 4, 8, 12)
    depths = [decoder(out, batch["rgb"], refined) for decoder in decoders]
    for depth in depths:
        assert depth.shape == (2, 1, 32, 48) and float(depth.min()) >= 0 and float(depth.max()) <= 3.0
    # the guided decoder starts as the identity on the refined depth (a constant depth without one)
    assert torch.equal(depths[1], refined if use_refined_depth else torch.full_like(depths[1], 1.5))
    sum(depth.mean() for depth in depths).backward()
    for module in (condition, denoiser, *decoders):
        grads = [p.grad for p in module.parameters() if p.requires_grad]
        assert grads and all(g is not None for g in grads), type(module).__name__
    if not use_refined_depth:
        assert condition.depth is None


def test_self_attention_gives_what_its_multihead_module_gives():
    """The fused kernel around nn.MultiheadAttention's own projections: its forward's result, from the same
    parameters (published weights load unchanged), pooled and unpooled, odd sizes."""
    torch.manual_seed(0)
    for downsample, size in ((2, (7, 9)), (1, (6, 8))):
        attention = SelfAttention(32, heads=4, downsample=downsample).eval()
        x = torch.randn(3, 32, *size)
        h = attention.norm(x)
        if downsample > 1:
            h = torch.nn.functional.avg_pool2d(h, downsample, ceil_mode=True)
        tokens = h.flatten(2).transpose(1, 2)
        expected, _ = attention.attention(tokens, tokens, tokens, need_weights=False)
        expected = x + resize_to(expected.transpose(1, 2).reshape(h.shape), size)
        with torch.no_grad():
            torch.testing.assert_close(attention(x), expected, atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("mode", ["standard", "target_steps"])
def test_training_step_of_each_mode_updates_the_denoiser_and_never_the_codec(mode):
    torch.manual_seed(0)
    model = tiny_transdiff(
        training_mode=mode, target_steps=3 if mode == "target_steps" else None, num_inference_steps=3
    )
    calls = []
    model.denoiser.register_forward_hook(lambda *_: calls.append(1))
    model.train()
    loss = model.training_step(scene_batch(2), 0)
    loss.backward()
    assert len(calls) == (1 if mode == "standard" else 4)  # the random-t step, plus K chain steps
    assert all(p.grad is None for p in model.codec.parameters())
    assert all(p.grad is not None for p in model.denoiser.parameters())
    assert all(p.grad is not None for p in model.decoder.parameters())


def test_the_glass_offset_term_joins_the_training_loss_at_its_weight_and_needs_glass_ids():
    """The same weights and noise with glass_offset_weight 0, 1 and 3: the loss grows by 1x and 3x one positive
    term (the decoded depths' per-glass offsets, the refined depth being 3 cm off in a sine); without instances
    the term is refused with the setting's name."""
    batch = scene_batch(2) | {"glass_ids": scene_batch(2)["mask"].long()}
    torch.manual_seed(0)
    base = tiny_transdiff()
    losses = []
    for weight in (0.0, 1.0, 3.0):
        model = tiny_transdiff(glass_offset_weight=weight)
        model.load_state_dict(base.state_dict())
        torch.manual_seed(1)
        losses.append(model.train().training_step(batch, 0).item())
    term = losses[1] - losses[0]
    assert term > 1e-4
    assert losses[2] - losses[0] == pytest.approx(3 * term, rel=1e-4)
    batch.pop("glass_ids")
    with pytest.raises(ValueError, match="glass_offset_weight"):
        model.training_step(batch, 0)


def test_a_stable_diffusion_style_vae_serves_as_the_codec(tmp_path):
    """Latents at H/2 here (H/8 for SD's VAE): the condition and the light decoder follow the codec's shape."""
    model = tiny_transdiff(codec=DiffusersVAE(tiny_vae_folder(tmp_path / "vae"))).train()
    loss = model.training_step(scene_batch(1), 0)
    loss.backward()
    assert all(p.grad is not None for p in model.denoiser.parameters())
    assert model.eval().predict_depth(scene_batch(1)).shape == (1, 1, 32, 32)


def test_ground_truth_latents_are_cached_per_sample_and_orientation():
    model = tiny_transdiff().train()
    encoded = []
    model.codec.register_forward_hook(lambda *_: encoded.append(1))
    original = model.codec.encode
    model.codec.encode = lambda depth: (encoded.append(len(depth)), original(depth))[1]
    batch = scene_batch(2)
    first = model.gt_latents(batch)
    again = model.gt_latents(batch)
    assert torch.equal(first, again) and encoded == [2]
    model.gt_latents(batch | {"flipped": torch.tensor([True, False])})
    assert encoded == [2, 1]  # only the mirrored sample is new
    # a crop's window (data.augment.crop_size) is seldom drawn twice: encoded each time, never kept
    cropped = batch | {"crop_origin": torch.zeros(2, 2, dtype=torch.long)}
    model.gt_latents(cropped), model.gt_latents(cropped)
    assert encoded == [2, 1, 2, 2] and len(model._latents) == 3


def test_overfitting_one_scene_drives_the_depth_error_near_zero():
    torch.manual_seed(0)
    model = tiny_transdiff(num_inference_steps=4, glass_weight=0.0)  # the paper's loss alone
    batch = scene_batch(1)
    before = float((model.predict_depth(batch) - batch["gt_depth"]).square().mean().sqrt())
    fit(model, batch, steps=300)
    after = float((model.predict_depth(batch) - batch["gt_depth"]).square().mean().sqrt())
    # what the (untrained, frozen) latent space itself allows: the decoder on the ground truth's latent
    decoded = model.decode(model.gt_latents(batch), batch["rgb"], batch["refined_depth"])
    floor = float((decoded - batch["gt_depth"]).square().mean().sqrt())
    assert after < 0.2 * before, (before, after)  # before: the refined depth, which the decoder starts from
    assert after < 1.2 * floor + 0.002, (after, floor)


def test_sampling_is_reproducible_and_gives_uncertainty_with_several_chains():
    model = tiny_transdiff(num_samples=3).eval()
    batch = scene_batch(2)
    first, second = model.predict(batch), model.predict(batch)
    assert torch.equal(first["depth"], second["depth"])
    assert first["uncertainty"].shape == (2, 1, 32, 32) and float(first["uncertainty"].min()) >= 0
    assert torch.equal(first["refined_depth"], batch["refined_depth"])
    assert "uncertainty" not in model.predict(batch, num_samples=1)
    # a refined depth that comes with its uncertainty (the cache's): added to the chains' spread as a variance
    refined_uncertainty = torch.full_like(batch["refined_depth"], 0.02)
    with_refined = model.predict(batch | {"refined_uncertainty": refined_uncertainty})
    torch.testing.assert_close(
        with_refined["uncertainty"], torch.sqrt(first["uncertainty"] ** 2 + refined_uncertainty**2)
    )
    one_chain = model.predict(batch | {"refined_uncertainty": refined_uncertainty}, num_samples=1)
    assert torch.equal(one_chain["uncertainty"], refined_uncertainty)
    # the depth is the per-pixel median of the 3 decoded chains, the uncertainty their median absolute deviation:
    # of the distances {0, |a - m|, |c - m|} to the median m, the smaller nonzero one
    torch.manual_seed(0)
    for (
        parameter
    ) in model.decoder.parameters():  # its zero-initialised last layer: every chain the refined depth
        if not parameter.any():
            parameter.data.normal_(0.0, 0.05)
    decoded = []
    decode = model.decode_chains
    model.decode_chains = lambda *args: decoded.append(decode(*args)) or decoded[-1]
    out = model.sample(batch, batch["refined_depth"], num_samples=3)
    chains = decoded[0].unflatten(0, (2, 3))
    low, middle, high = chains.sort(dim=1).values.unbind(1)
    assert torch.equal(out["depth"], middle)
    assert torch.equal(out["uncertainty"], torch.minimum(middle - low, high - middle))
    assert float((high - low).max()) > 0  # the chains differ: the check above is not 0 == 0


def test_the_chains_share_the_frames_features_and_give_the_per_chain_depth():
    """The sampler computes the condition's share of the denoiser and the guided decoder's frame features once
    per frame: the same depth as the network run whole on every chain's input."""
    torch.manual_seed(0)
    model = tiny_transdiff(num_samples=3).eval()
    for parameter in model.decoder.parameters():  # the zero-initialised last layer: a correction that shows
        if not parameter.any():
            parameter.data.normal_(0.0, 0.05)
    batch = scene_batch(2)
    condition = model.condition(batch, batch["refined_depth"])
    noisy, t = torch.randn(6, 4, *condition.shape[-2:]), torch.full((6,), 500)
    repeated = condition.repeat_interleave(3, dim=0)
    shared = model.denoiser.condition_features(condition).repeat_interleave(3, dim=0)
    torch.testing.assert_close(
        model.denoiser.denoise(noisy, t, shared), model.denoiser(noisy, t, repeated), rtol=0, atol=1e-5
    )
    latent = torch.randn(6, 4, *condition.shape[-2:])
    whole = model.decoder(
        latent, batch["rgb"].repeat_interleave(3, dim=0), batch["refined_depth"].repeat_interleave(3, dim=0)
    )
    chains = model.decode_chains(latent, batch["rgb"], batch["refined_depth"], 3)
    torch.testing.assert_close(chains, whole, rtol=0, atol=1e-5)
    assert float((whole - batch["refined_depth"].repeat_interleave(3, dim=0)).abs().max()) > 1e-3


def test_refined_conditioning_without_refined_depth_or_refiner_says_what_to_do():
    model = tiny_transdiff().eval()
    batch = scene_batch(1)
    del batch["refined_depth"]
    with pytest.raises(ValueError, match="refined_cache"):
        model.predict(batch)
    only_rgb = tiny_transdiff(conditioning="only_rgb").eval()
    assert "refined_depth" not in only_rgb.predict(batch)
    with pytest.raises(ValueError, match="conditioning"):
        tiny_transdiff(conditioning="rgbd")
    with pytest.raises(ValueError, match="target_steps"):
        tiny_transdiff(training_mode="target_steps")


def test_pipeline_runs_a_camera_frame_through_the_oracle_refiner(tmp_path):
    """numpy frame in, numpy depth, uncertainty, refined depth and priors out (refiner: ground-truth priors on
    an all-background frame, so the global optimization only fills the sensor's holes)."""
    from transdiff.models.cleargrasp import ClearGraspBaseline
    from transdiff.pipeline import TransDiffPipeline

    model = tiny_transdiff(refiner=ClearGraspBaseline(oracle=True), num_samples=2)
    pipeline = TransDiffPipeline(model)
    rng = np.random.default_rng(0)
    depth = np.full((48, 64), 0.8, np.float32)
    depth[10:20, 10:20] = 0
    K = np.array([[60.0, 0, 31.5], [0, 60.0, 23.5], [0, 0, 1]])
    out = pipeline(rng.integers(0, 255, (48, 64, 3), dtype=np.uint8), depth, K, image_size=(32, 48))
    assert out["depth"].shape == out["uncertainty"].shape == out["refined_depth"].shape == (32, 48)
    assert out["normals"].shape == (32, 48, 3) and out["boundary_prob"].shape == (32, 48, 3)
    assert np.allclose(out["refined_depth"], 0.8, atol=1e-3)  # the hole is filled from the flat surround
    assert np.allclose(out["K"][0, 0], 60.0 * 48 / 64)
    with pytest.raises(ValueError, match="metres"):
        pipeline(np.zeros((48, 64, 3), np.uint8), depth * 1000, K)
    with pytest.raises(ValueError, match="3x3"):
        pipeline(np.zeros((48, 64, 3), np.uint8), depth, K[:2])


def _train_on_a_flat_table(decoder, steps: int = 40) -> torch.Tensor:
    """Prediction minus truth on a tilted, featureless plane after a short training (refined depth 2 cm off)."""
    from functools import partial

    torch.manual_seed(0)
    model = tiny_transdiff(decoder=partial(decoder, channels=8))
    batch = scene_batch(2, (32, 48))
    plane = (0.9 + 0.2 * torch.linspace(0, 1, 32)[None, None, :, None]).expand_as(batch["gt_depth"])
    batch |= {"gt_depth": plane, "refined_depth": plane + 0.02, "mask": torch.zeros_like(batch["mask"])}
    batch["rgb"] = torch.full_like(batch["rgb"], 0.5)
    fit(model, batch, steps)
    return (model.predict_depth(batch) - plane).detach()


def test_the_guided_decoder_draws_no_grid_on_a_plane():
    """The light decoder's transposed convolutions leave a periodic pattern; the guided decoder's
    resize-convolutions over the refined depth do not (spread of the error on the plane under 1 mm)."""
    guided = _train_on_a_flat_table(GuidedDepthDecoder)
    light = _train_on_a_flat_table(LightDepthDecoder)
    assert float(guided.std()) < 0.001, float(guided.std())
    assert float(light.std()) > float(guided.std())


def biased_scenes(n: int, seed: int, offset: float = 0.05, size: tuple[int, int] = (32, 32)) -> dict:
    """Planes with a bright raised box at a random place; the refined depth is the truth everywhere but on the
    box, where it is ``offset`` too far (the way the priors' refined depth errs on real glass)."""
    g = torch.Generator().manual_seed(seed)
    h, w = size
    y = torch.linspace(0, 1, h)[:, None].expand(h, w)
    gt = (0.8 + 0.3 * torch.rand(n, 1, 1, 1, generator=g) + 0.2 * y).clone()
    mask = torch.zeros(n, 1, h, w, dtype=torch.bool)
    for i in range(n):
        top, left = torch.randint(0, h - 12, (2,), generator=g).tolist()
        mask[i, :, top : top + 10, left : left + 12] = True
    gt = torch.where(mask, gt - 0.15, gt)
    return {
        "rgb": torch.rand(n, 3, h, w, generator=g) * 0.2 + mask * 0.6,
        "gt_depth": gt,
        "refined_depth": gt + offset * mask,
        "mask": mask,
        "sample_id": [f"{seed}-{i}" for i in range(n)],
    }


def two_way_scenes(n: int, seed: int) -> dict:
    """:func:`biased_scenes` whose refined glass is 4 cm too far in half the frames and 4 cm too near in the
    other half, the glass's brightness telling which: no single shift helps (its best is none)."""
    scenes = biased_scenes(n, seed, offset=0.04)
    sign = torch.tensor([1.0, -1.0]).repeat(n // 2)[:, None, None, None]
    mask = scenes["mask"]
    error = scenes["refined_depth"] - scenes["gt_depth"]
    rgb = torch.where(mask, 0.5 + 0.4 * (sign > 0), scenes["rgb"])
    return scenes | {"refined_depth": scenes["gt_depth"] + sign * error, "rgb": rgb}


def glass_error(depth: torch.Tensor, frames: dict) -> float:
    """Mean absolute error (m) of ``depth`` on the frames' glass."""
    return float((depth - frames["gt_depth"])[frames["mask"]].abs().mean())


def test_training_corrects_a_condition_biased_on_the_glass_in_frames_it_never_saw():
    """The diffusion earns its place where the refined depth errs the same way on every glass: trained on
    frames whose condition is 5 cm too far on the glass, it brings an unseen frame's glass most of the way back."""
    torch.manual_seed(0)
    model = tiny_transdiff(num_inference_steps=2)
    train, unseen = biased_scenes(8, seed=1), biased_scenes(4, seed=2)
    fit(model, train, steps=150)
    before, after = (
        glass_error(unseen["refined_depth"], unseen),
        glass_error(model.predict_depth(unseen), unseen),
    )
    assert before == pytest.approx(0.05)
    assert after < 0.3 * before, after


def test_the_refined_uncertainty_reaches_the_condition_and_the_decoder_when_asked():
    torch.manual_seed(0)
    model = tiny_transdiff(uncertainty_input=True).eval()
    for parameter in model.decoder.parameters():  # the zero-initialised last layer: a correction that shows
        if not parameter.any():
            parameter.data.normal_(0.0, 0.05)
    batch = scene_batch(2)
    low, high = torch.full_like(batch["gt_depth"], 0.002), torch.full_like(batch["gt_depth"], 0.3)
    sure = model.predict(batch | {"refined_uncertainty": low}, num_samples=1)["depth"]
    unsure = model.predict(batch | {"refined_uncertainty": high}, num_samples=1)["depth"]
    assert float((sure - unsure).abs().max()) > 1e-4
    with pytest.raises(ValueError, match="uncertainty_input needs the refined depth's uncertainty"):
        model.predict(batch)
    # a training step takes it from the batch (the cache) too, and back-propagates through both inputs
    model.train()
    model.training_step(batch | {"refined_uncertainty": low}, 0).backward()
    assert float(model.visual_condition.depth.input_projection.module.weight.grad[:, 2].abs().sum()) > 0
    assert float(model.decoder.guide[0].weight.grad[:, 5].abs().sum()) > 0
    # without it, the networks are the published ones: five decoder inputs, two of depth
    plain = tiny_transdiff()
    assert (
        plain.decoder.guide[0].in_channels == 5
        and plain.visual_condition.depth.input_projection.module.in_channels == 2
    )


def tiny_correction_model(**settings) -> TransDiff:
    return tiny_transdiff(latent_target="correction", correction_scale=8.0, decoder=None, **settings)


def test_an_untrained_correction_chain_returns_the_refined_depth_to_the_bit():
    """The denoiser's last layer starts at zero: a chain that outputs no correction leaves the condition as it
    is, whatever the codec's own error on it (here an untrained codec's, centimetres)."""
    torch.manual_seed(0)
    model = tiny_correction_model(num_inference_steps=3).eval()
    batch = scene_batch(2)
    assert torch.equal(model.predict(batch, num_samples=3)["depth"], batch["refined_depth"])
    codec_error = model.codec.decode(model.codec.encode(batch["refined_depth"])) - batch["refined_depth"]
    assert float(codec_error.abs().max()) > 0.01


def test_the_correction_target_lives_on_the_glass_and_decodes_to_the_codecs_own_depths():
    model = tiny_correction_model()
    batch = scene_batch(1, (32, 48))
    clean = model.codec.encode(batch["gt_depth"])
    target = model.glass_correction(batch, clean, batch["refined_depth"])
    cells = torch.nn.functional.max_pool2d(batch["mask"].float(), model.codec.downsample).bool()
    assert target.shape == clean.shape
    assert not target[~cells.expand_as(target)].any() and target[cells.expand_as(target)].abs().sum() > 0
    # the whole correction, everywhere: refined + D(E(gt)) - D(E(refined))
    whole = model.correction_scale * (clean - model.codec.encode(batch["refined_depth"]))
    expected = (
        batch["refined_depth"]
        + model.codec.decode(clean)
        - model.codec.decode(model.codec.encode(batch["refined_depth"]))
    ).clamp(min=0.0)
    torch.testing.assert_close(model.corrected_depth(whole, batch["refined_depth"]), expected)


def test_the_correction_target_learns_which_way_each_glass_is_off():
    """Half the frames' refined glass is 4 cm too far, half 4 cm too near, the RGB tells which
    (:func:`two_way_scenes`), so only a denoiser that reads its inputs brings unseen frames' glass most of the
    way back. The correction goes through the codec, so the codec is trained
    first (an untrained one's latent space has no usable directions)."""
    from functools import partial

    torch.manual_seed(0)
    train, unseen = two_way_scenes(16, seed=1), two_way_scenes(4, seed=2)
    autoencoder = DepthAutoencoderModel(
        SmallDepthAutoencoder(widths=(8, 16, 16), latent_channels=4), partial(torch.optim.Adam, lr=3e-3)
    )
    depths = {
        "gt_depth": torch.cat([train["gt_depth"], train["refined_depth"]]),
        "mask": train["mask"].repeat(2, 1, 1, 1),
    }
    optimizer = autoencoder.configure_optimizers()
    for _ in range(60):
        loss = autoencoder.training_step(depths, 0)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    model = tiny_correction_model(
        codec=autoencoder.codec, num_inference_steps=2, training_mode="target_steps", target_steps=2
    )
    fit(model, train, steps=75)
    before, after = (
        glass_error(unseen["refined_depth"], unseen),
        glass_error(model.predict_depth(unseen), unseen),
    )
    assert before == pytest.approx(0.04)
    assert after < 0.4 * before, after


def test_the_correction_target_is_refused_where_it_cannot_work():
    with pytest.raises(ValueError, match="needs conditioning=refined and model.decoder=null"):
        tiny_transdiff(latent_target="correction")
    with pytest.raises(ValueError, match="needs conditioning=refined"):
        tiny_transdiff(latent_target="correction", decoder=None, conditioning="only_rgb")
    with pytest.raises(ValueError, match="latent_target must be"):
        tiny_transdiff(latent_target="residual")
    with pytest.raises(ValueError, match="correction_scale must be > 0"):
        tiny_transdiff(latent_target="correction", decoder=None, correction_scale=0.0)
    for kind in ("epsilon", "v_prediction"):  # a zero output is no correction only for the clean latent
        with pytest.raises(ValueError, match="needs diffusion.prediction_type=sample"):
            tiny_transdiff(
                latent_target="correction", decoder=None, diffusion=DiffusionConfig(prediction_type=kind)
            )
    with pytest.raises(ValueError, match="raw_depth_input joins the refined depth's branch"):
        tiny_transdiff(raw_depth_input=True, conditioning="only_rgb")
    assert tiny_correction_model().decoder is None


def test_the_raw_depth_reaches_the_condition_when_asked():
    torch.manual_seed(0)
    model = tiny_transdiff(raw_depth_input=True).eval()
    batch = scene_batch(2)
    holes = batch | {"raw_depth": torch.zeros_like(batch["raw_depth"])}
    condition = model.condition(batch, batch["refined_depth"])
    assert float((condition - model.condition(holes, batch["refined_depth"])).abs().max()) > 1e-4
    with pytest.raises(ValueError, match="raw_depth_input needs the frame's raw_depth"):
        model.condition({k: v for k, v in batch.items() if k != "raw_depth"}, batch["refined_depth"])
    # a training step back-propagates into the raw depth's input weights (channels 2, 3 of the depth branch)
    model.train()
    model.training_step(batch, 0).backward()
    weight = model.visual_condition.depth.input_projection.module.weight
    assert weight.shape[1] == 4 and float(weight.grad[:, 2:].abs().sum()) > 0
    assert tiny_transdiff().visual_condition.depth.input_projection.module.in_channels == 2


def test_an_averaged_task_loads_what_it_saves_so_an_ema_run_resumes():
    """What Lightning's EMAWeightAveraging does with a checkpoint: the averaged model's state under the model's
    own keys in ``state_dict`` (what every checkpoint of the platform holds), loaded back into a fresh average at
    resume. It failed on every key before the task's load hook (a resumed EMA training stopped at once)."""
    from torch.optim.swa_utils import AveragedModel

    from transdiff.models.task import as_lightning

    torch.manual_seed(0)
    saved = AveragedModel(as_lightning(tiny_transdiff()))
    state = saved.state_dict()
    platform = {k.removeprefix("module."): v for k, v in state.items() if k.startswith("module.")}
    assert set(platform) == set(tiny_transdiff().state_dict())
    torch.manual_seed(1)
    resumed = AveragedModel(as_lightning(tiny_transdiff()))
    resumed.load_state_dict(
        {"module." + k: v for k, v in platform.items()} | {"n_averaged": state["n_averaged"]}
    )
    for (name, a), b in zip(
        saved.module.model.state_dict().items(), resumed.module.model.state_dict().values(), strict=True
    ):
        assert torch.equal(a, b), name


def test_a_regression_of_the_refined_depth_learns_which_way_each_glass_is_off():
    """``model=regression model.base=refined``: the plain network on TransDiff's inputs. Untrained it returns the
    refined depth; trained on :func:`two_way_scenes` it reads the RGB as the diffusion must. It refuses a net of
    the wrong width and a batch without the refined depth."""
    from functools import partial

    from transdiff.models.regression import DepthRegression
    from transdiff.models.unet import UNet

    torch.manual_seed(0)
    train, unseen = (
        scenes | {"raw_depth": scenes["gt_depth"] * ~scenes["mask"]}
        for scenes in (two_way_scenes(16, seed=1), two_way_scenes(4, seed=2))
    )
    model = DepthRegression(UNet(6, 1, widths=(8, 16)), partial(torch.optim.Adam, lr=3e-3), base="refined")
    with torch.no_grad():
        torch.testing.assert_close(model.predict_depth(unseen), unseen["refined_depth"])
    fit(model, train, steps=150)
    with torch.no_grad():
        before, after = (
            glass_error(unseen["refined_depth"], unseen),
            glass_error(model.predict_depth(unseen), unseen),
        )
    assert before == pytest.approx(0.04)
    assert after < 0.4 * before, after
    with pytest.raises(ValueError, match="model.net.in_channels=6"):
        DepthRegression(UNet(5, 1, widths=(8, 16)), partial(torch.optim.Adam), base="refined")
    with pytest.raises(ValueError, match="data.refined_cache"):
        model.predict_depth({k: v for k, v in unseen.items() if k != "refined_depth"})
