"""Complete one frame at the model's working resolution and bring the results back to the frame's own size.

    pipeline = TransDiffPipeline.from_checkpoint(ckpt, priors_checkpoint=priors, num_inference_steps=10, num_samples=4)
    result = infer_frame(pipeline, rgb, depth_metres, K, grasps=True)
    result.depth, result.uncertainty, result.grasps   # (H, W) at the input size, grasps in the camera frame

The model runs at ``image_size``: the resolution it was trained at, which checkpoints record (older ones do not:
then the platform's (240, 320)). Its outputs are resized back by nearest neighbour, as the datasets resize depth:
interpolating would invent depths between a glass and the table behind it. The returned K is the input K, which
the resized outputs match (the half-pixel convention of :func:`~transdiff.geometry.camera.scale_intrinsics`).
Grasps are planned at the working resolution (the planner's cost grows with the pixels, its grasps are metric).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import torch
import torch.nn.functional as F

from transdiff.inference.grasping import plan_frame_grasps
from transdiff.io import DataFormatError
from transdiff.pipeline import TransDiffPipeline, keep_sensor_depth

if TYPE_CHECKING:  # the planner (and PyBullet's hand model behind it) loads only when grasps are asked for
    from transdiff.grasp.planner import PlannerConfig

log = logging.getLogger(__name__)


@dataclass
class FrameResult:
    """TransDiff on one frame, at the input's size: ``depth`` (H, W) metres, ``uncertainty`` (H, W) metres (the
    samples' spread and the refined depth's own; None when neither is computed), ``priors`` (``refined_depth``, ``mask_prob``,
    ``boundary_prob`` (H, W, C), ``normals`` (H, W, 3), as the pipeline returns them), ``K`` the input K;
    with grasps, ``grasps`` (N, 17) in the camera frame and the ``world_from_camera`` the planner assumed."""

    depth: np.ndarray
    uncertainty: np.ndarray | None
    K: np.ndarray
    priors: dict[str, np.ndarray] = field(default_factory=dict)
    grasps: np.ndarray | None = None
    world_from_camera: np.ndarray | None = None


def resize_nearest(image: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """(h, w[, C]) -> (H, W[, C]) by nearest neighbour, pixel centres aligned ('nearest-exact')."""
    tensor = torch.from_numpy(np.ascontiguousarray(image, dtype=np.float32))
    channels_last = tensor.ndim == 3
    tensor = tensor.permute(2, 0, 1) if channels_last else tensor[None]
    resized = F.interpolate(tensor[None], size=tuple(size), mode="nearest-exact")[0]
    return (resized.permute(1, 2, 0) if channels_last else resized[0]).numpy()


def infer_frame(
    pipeline: TransDiffPipeline,
    rgb: np.ndarray,
    depth: np.ndarray,
    K: np.ndarray,
    image_size: tuple[int, int] | None = None,
    grasps: bool = False,
    table_plane: np.ndarray | None = None,
    planner_config: PlannerConfig | None = None,
) -> FrameResult:
    """Run ``pipeline`` on one frame (``rgb`` (H, W, 3), ``depth`` (H, W) metres, 0 = missing, ``K`` (3, 3)) at
    ``image_size`` (default: the model's training resolution); with ``grasps``, plan grasps on the completed
    depth (table: ``table_plane`` or the dominant plane, see :mod:`transdiff.inference.grasping`)."""
    size = np.asarray(depth).shape
    out = pipeline(rgb, depth, K, image_size=image_size)
    working_K = out.pop("K")
    back = {key: resize_nearest(value, size) for key, value in out.items()}
    if (
        pipeline.settings.keep_raw_outside_mask
    ):  # again at the input size: the sensor's own pixels, not resized ones
        full = {
            k: torch.from_numpy(back[k])[None, None]
            for k in ("depth", "uncertainty", "mask_prob")
            if k in back
        }
        raw = torch.from_numpy(np.asarray(depth, dtype=np.float32))[None, None]
        # the margin is in working-resolution px: as many of the input's
        margin = round(pipeline.settings.keep_raw_margin_px * size[1] / out["depth"].shape[-1])
        kept = keep_sensor_depth(full, raw, margin, pipeline.glass_threshold)
        back |= {k: v[0, 0].numpy() for k, v in kept.items()}
    result = FrameResult(
        depth=back.pop("depth"),
        uncertainty=back.pop("uncertainty", None),
        K=np.asarray(K, dtype=np.float64),
        priors=back,
    )
    if grasps:
        try:
            plan, result.world_from_camera = plan_frame_grasps(
                out["depth"],
                working_K.astype(np.float64),
                out.get("uncertainty"),
                table_plane,
                planner_config,
            )
            result.grasps = plan.grasps
        except DataFormatError as error:  # no table to plan on: the depth is still worth having
            log.warning("no grasps planned: %s", error)
    return result
