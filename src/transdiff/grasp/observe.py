"""What the wrist camera sees of a grasp scene: the generator's rendering and depth-sensor model, at the
simulator's object poses.

The RGB is Mitsuba's physically based render (:func:`transdiff.synth.render.render`), and the raw depth comes from
:func:`transdiff.synth.sensor.simulate_depth` on the exact geometry, with the generator's sensor settings: holes,
see-through depth and noisy hits on the glass, so every depth method faces the failure it was trained on. The
ground truth is the exact first-hit depth (the glass included), as in the dataset.

Only learned methods look at the RGB. For the others ``render_rgb=False`` skips the path tracing (the costly
part) and casts the geometry alone (:func:`transdiff.synth.render.render_geometry`); the sensor model then sees a
black image, so it has no specular highlights to favour for surface hits (a small change of where on a glass the
surviving hits fall; the shares of holes and see-through are the same). Pass ``render_rgb=True`` to every method
of a comparison that must see identical raw depth.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from transdiff.data.sample import build_sample
from transdiff.synth.labels import boundary_labels
from transdiff.synth.render import render, render_geometry
from transdiff.synth.scene import Scene
from transdiff.synth.sensor import SensorConfig, simulate_depth


@dataclass
class Observation:
    """One frame of the wrist camera. Arrays are (H, W[, 3]); depth in metres, 0 = missing."""

    rgb: np.ndarray  # float32 in [0, 1] (black when not rendered)
    raw_depth: np.ndarray
    gt_depth: np.ndarray
    instance: np.ndarray  # int32: instance id of the first hit, 0 table, -1 nothing
    mask: np.ndarray  # bool: glass pixels
    normals: np.ndarray  # exact normals, camera frame
    boundaries: np.ndarray  # ClearGrasp's outline classes
    K: np.ndarray
    world_from_camera: np.ndarray
    rendered: bool
    sample_id: str = "grasp"

    def batch(self) -> dict:
        """The frame as a batch of one :class:`~transdiff.data.sample.DepthSample` (what depth models take)."""
        sample = build_sample(
            rgb=self.rgb,
            raw_depth=self.raw_depth,
            gt_depth=self.gt_depth,
            mask=self.mask,
            K=self.K,
            sample_id=self.sample_id,
            subset="grasp",
            boundaries=self.boundaries,
            normals=self.normals,
            source=f"grasp observation {self.sample_id}",
        )
        return {k: v[None] if isinstance(v, torch.Tensor) else [v] for k, v in sample.items()}


def observe(
    scene: Scene,
    rng: np.random.Generator,
    sensor: SensorConfig | None = None,
    render_rgb: bool = False,
    spp: int = 32,
    variant: str = "auto",
    threads: int | None = None,
    boundary_jump: float = 0.01,
    sample_id: str = "grasp",
) -> Observation:
    """Render (or cast) ``scene`` from its camera and simulate the depth sensor with ``rng``."""
    if render_rgb:
        frame = render(scene, spp=spp, variant=variant, threads=threads)
    else:
        frame = render_geometry(scene, variant=variant, threads=threads)
    glass_ids = [o.instance_id for o in scene.glass]
    raw, _, _ = simulate_depth(
        frame.depth,
        frame.depth_behind,
        frame.instance,
        glass_ids,
        frame.rgb,
        rng,
        sensor or SensorConfig(),
        fx=float(scene.camera.K[0, 0]),
    )
    return Observation(
        rgb=frame.rgb,
        raw_depth=raw,
        gt_depth=frame.depth,
        instance=frame.instance,
        mask=np.isin(frame.instance, glass_ids),
        normals=frame.normals,
        boundaries=boundary_labels(frame.depth, frame.instance, glass_ids, boundary_jump),
        K=scene.camera.K.copy(),
        world_from_camera=scene.camera.world_from_camera.copy(),
        rendered=render_rgb,
        sample_id=sample_id,
    )
