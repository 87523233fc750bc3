"""ClearGrasp (Sajjan et al. 2020) as a depth method: geometry priors, then depth2depth's global optimisation.

Per frame: the raw depth inside the predicted transparent mask (P(transparent) > ``delete_threshold``, dilated by
``mask_dilation_px``, so the wrong depths at the glass's silhouette go too) is deleted, and
:func:`~transdiff.geometry.depth2depth.complete_depth` fills it from the predicted normals, cut at predicted
occlusion boundaries by ``B = (1 - P(occlusion))^3``, floored at ``min_boundary_weight`` (default 0.01; ClearGrasp
stores B x 1000 in a PNG clamped to 1..999, so its B is never below 0.001, and its predicted probabilities rarely
near 1: (1 - 0.8)^3 = 0.008). The floor matters with hard labels: a glass fully ringed by
B = 0 has no data term inside and nothing ties it to the scene, so its depth collapses towards 0 (ground-truth
outlines of ClearGrasp's synthetic sample at 320x240: transparent RMSE 0.37 m with no floor, 0.30 m at 0.001,
0.03 m at 0.01, 0.08 m without any cut).

Even with the floor, a glass that touches the scene through no contact edge floats: the tangent term does not
fix its scale along the rays. With ``surface_hits`` (:mod:`transdiff.geometry.support`, on by default) the raw
depths on the predicted glass that stand in front of the dominant plane of the kept raw depth stay as weak data;
a second solve drops those far from the first.

With ``outline_band_px > 0`` the glass pixels nearest a predicted occluding outline take the round profile's
normals (:mod:`transdiff.geometry.silhouette`), and within that many pixels of it, inside the glass's own outline
ring, the occlusion cut is lifted: those normals turn perpendicular to the line of sight at the outline, so the
depth recedes there on its own, where the cut would leave it to the smoothness term; the ring keeps its cut, so
no pair across the outline ties the glass to what lies behind (lifting it there too pulled 11 of 174 glasses of
the grasp frames centimetres towards the background). On the first frames of grasp scenes 0-59 (174 glasses,
the shipped priors) the refined depth's median glass error goes from 0.75 to 0.53 cm, glasses worse than 5 cm
from 9 to 5. The oracle's true normals need no profile: it ignores the setting.

``model=cleargrasp`` takes the priors from a :class:`~transdiff.models.priors.GeometryPriors` checkpoint;
``model=cleargrasp_oracle`` from the ground truth of the batch, which bounds what better priors could give.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import asdict

import numpy as np
import torch
import torch.nn.functional as F
from scipy import ndimage

from transdiff.data.refined_cache import CACHE_FORMAT
from transdiff.data.sample import OCCLUSION, known_normals
from transdiff.geometry.depth2depth import (
    MODE_TOL,
    Depth2DepthConfig,
    Solver,
    complete_depth,
    complete_depth_with_std,
    posterior_std,
)
from transdiff.geometry.silhouette import round_profile_normals
from transdiff.geometry.support import SurfaceHitsConfig, support_plane, surface_hits
from transdiff.io import file_sha256
from transdiff.models.base import DepthCompletionModel
from transdiff.models.checkpoint import model_from_checkpoint
from transdiff.models.priors import HEADS, GeometryPriors
from transdiff.profiling import stage

log = logging.getLogger(__name__)
#: the sensor's hits on the glass are kept by default (``surface_hits=None`` is ClearGrasp's rule)
DEFAULT_SURFACE_HITS = SurfaceHitsConfig()


def oracle_priors(batch: Mapping) -> dict[str, torch.Tensor]:
    """The priors a perfect network would predict, from the batch's labels, in ``predict_priors``' format.

    Unlabelled boundaries (-1) count as background, so B = 1 there (the surface is never cut); unknown normals
    stay 0 (no tangent term there).
    """
    labels = batch["boundaries"][:, 0].clamp(min=0)
    return {
        "mask_prob": batch["mask"].to(torch.float32),
        "boundary_prob": F.one_hot(labels, HEADS["boundary"]).permute(0, 3, 1, 2).to(torch.float32),
        "normals": F.normalize(batch["normals"], dim=1) * known_normals(batch["normals"]),
    }


def dilated_mask(mask_prob: torch.Tensor, radius: int, threshold: float) -> torch.Tensor:
    """(B, 1, H, W) bool: P(transparent) > ``threshold`` grown by ``radius`` pixels (a square), where the raw
    depth is not trusted. The square is a row's window then a column's, each counted from a running sum: the
    cost does not grow with the radius (a 20 px margin at 320x240 is 80 px at a camera's 1280x720: 0.03 s,
    against 0.33 s as a max-pool)."""
    return _window_any(_window_any(mask_prob > threshold, radius, -1), radius, -2)


def _window_any(mask: torch.Tensor, radius: int, dim: int) -> torch.Tensor:
    """Whether any pixel within ``radius`` along ``dim`` (-1 or -2) is set, from the running count of set pixels."""
    n = mask.shape[dim]
    counts = F.pad(mask.to(torch.int32).cumsum(dim), (1, 0) if dim == -1 else (0, 0, 1, 0))
    index = torch.arange(n, device=mask.device)
    last, first = (index + radius + 1).clamp(max=n), (index - radius).clamp(min=0)
    return counts.index_select(dim, last) - counts.index_select(dim, first) > 0


def refined_uncertainty(
    depth: np.ndarray, spread: np.ndarray, raw: np.ndarray, mask_prob: np.ndarray
) -> np.ndarray:
    """(H, W) float32 metres: how far off the refined depth may be, from its two measured sources of error.

    - The energy's looseness (:func:`~transdiff.geometry.depth2depth.posterior_std`, capped at the depth itself:
      beyond that it says only that nothing holds the surface): a glass held by no contact edge floats.
    - The mask's doubt, ``1 - |2 P(transparent) - 1|``, times the depth gap a wrong mask costs there: the
      completed depth against the raw depth (holes filled from the nearest reading), which on glass is mostly
      the surface seen through it. Errors at the outline come from pixels given to the wrong layer.

    Added as variances. On the ``cpu`` set's val split the two ranked the refined depth's glass errors at an
    AUSE of 0.53 of a random ranking (0.64 and 0.67 alone; the mask's doubt alone 0.91).
    """
    filled = raw
    if (raw <= 0).any() and (raw > 0).any():
        nearest = ndimage.distance_transform_edt(raw <= 0, return_distances=False, return_indices=True)
        filled = raw[tuple(nearest)]
    doubt = (1.0 - np.abs(2.0 * mask_prob - 1.0)) * np.abs(depth - filled)
    return np.sqrt(np.minimum(spread, depth) ** 2 + doubt**2).astype(np.float32)


class ClearGraspBaseline(DepthCompletionModel):
    """Priors -> delete the raw depth on glass -> global optimisation; nothing of its own to train.

    The priors network of ``priors_checkpoint`` is loaded when a loop starts (or at the first prediction), so
    the config composes without one; ``oracle=True`` uses the batch's labels instead. The solve runs per frame on
    the CPU (scipy), wherever the batch lives.
    """

    stage = "cleargrasp"

    def __init__(
        self,
        priors_checkpoint: str | None = None,
        oracle: bool = False,
        mask_dilation_px: int = 2,
        delete_threshold: float = 0.5,
        min_boundary_weight: float = 0.01,
        inertia_weight: float = Depth2DepthConfig.inertia_weight,
        smoothness_weight: float = Depth2DepthConfig.smoothness_weight,
        tangent_weight: float = Depth2DepthConfig.tangent_weight,
        solver: Solver = Depth2DepthConfig.solver,
        surface_hits: SurfaceHitsConfig | None = DEFAULT_SURFACE_HITS,
        outline_band_px: int = 4,
        uncertainty_modes: int = 12,
        uncertainty_residual_std: float = 1000.0,
        uncertainty_band_px: int = 40,
    ):
        super().__init__()
        if oracle and priors_checkpoint:
            raise ValueError(
                "cleargrasp: oracle=true takes the priors from the ground truth; drop priors_checkpoint"
            )
        if mask_dilation_px < 0:
            raise ValueError(f"cleargrasp: mask_dilation_px must be >= 0, got {mask_dilation_px}")
        if not 0.0 < delete_threshold < 1.0:
            raise ValueError(
                f"cleargrasp: delete_threshold must be in (0, 1), a P(transparent), got {delete_threshold}"
            )
        if not 0.0 <= min_boundary_weight <= 1.0:
            raise ValueError(f"cleargrasp: min_boundary_weight must be in [0, 1], got {min_boundary_weight}")
        if uncertainty_modes < 0 or not uncertainty_residual_std > 0:
            raise ValueError(
                "cleargrasp: uncertainty_modes must be >= 0 (0: off) and uncertainty_residual_std > 0, got "
                f"{uncertainty_modes}, {uncertainty_residual_std}"
            )
        if outline_band_px < 0:
            raise ValueError(f"cleargrasp: outline_band_px must be >= 0 (0: off), got {outline_band_px}")
        if uncertainty_band_px < 0:
            raise ValueError(
                f"cleargrasp: uncertainty_band_px must be >= 0 (0: everywhere), got {uncertainty_band_px}"
            )
        self.priors_checkpoint = priors_checkpoint
        self.oracle = oracle
        self.mask_dilation_px = mask_dilation_px
        self.delete_threshold = delete_threshold
        self.min_boundary_weight = min_boundary_weight
        self.depth2depth = Depth2DepthConfig(
            inertia_weight=inertia_weight,
            smoothness_weight=smoothness_weight,
            tangent_weight=tangent_weight,
            solver=solver,
        )
        self.surface_hits = surface_hits
        # the true normals are the glass's own already: the oracle takes no round profile in their place
        self.outline_band_px = 0 if oracle else outline_band_px
        self.uncertainty_modes = uncertainty_modes
        self.uncertainty_residual_std = uncertainty_residual_std
        self.uncertainty_band_px = uncertainty_band_px
        self.priors: GeometryPriors | None = None

    def _priors_model(self) -> GeometryPriors:
        if self.priors is None:
            if not self.priors_checkpoint:
                raise ValueError(
                    "model=cleargrasp needs checkpoints.priors=<run>/checkpoints/<file>.ckpt of a "
                    "priors run (transdiff-train experiment=priors), or use model=cleargrasp_oracle"
                )
            priors = model_from_checkpoint(self.priors_checkpoint, expected_stage=GeometryPriors.stage)
            self.use_priors(priors, self.priors_checkpoint)
        return self.priors

    def use_priors(self, priors: GeometryPriors, checkpoint: str | None = None) -> None:
        """Take ``priors`` (frozen, in eval mode, on this model's device) as the network of the priors stage;
        ``checkpoint`` is where they come from (None: a weights folder's part, which its ``published`` record
        names). The one place a priors network enters a refiner."""
        self.priors = priors.eval().requires_grad_(False).to(self.device)
        self.priors_checkpoint = checkpoint

    def setup(self, stage: str) -> None:
        """Load the priors network before the loop starts, so a bad checkpoint fails at once."""
        if not self.oracle:
            self._priors_model()

    def cache_key(self, image_size: tuple[int, int] | None) -> dict:
        """What decides the refined depth it gives, for a refined-depth cache's ``key.json``: the priors (by
        content, not path) and the solver settings."""
        return {
            "format": CACHE_FORMAT,
            "priors": self._priors_identity(),
            "mask_dilation_px": self.mask_dilation_px,
            "delete_threshold": self.delete_threshold,
            "min_boundary_weight": self.min_boundary_weight,
            "depth2depth": asdict(self.depth2depth),
            "surface_hits": asdict(self.surface_hits) if self.surface_hits is not None else None,
            "outline_band_px": self.outline_band_px,
            "uncertainty": [self.uncertainty_modes, self.uncertainty_residual_std, MODE_TOL]
            + ([self.uncertainty_band_px] if self.uncertainty_band_px else []),
            "image_size": list(image_size) if image_size is not None else None,
        }

    def _priors_identity(self) -> str | dict:
        """The priors by content: their checkpoint's sha256, or that of the published file they came from."""
        if self.oracle:
            return "oracle"
        if self.priors_checkpoint:
            return {"sha256": file_sha256(self.priors_checkpoint)}
        published = getattr(self.priors, "published", None)
        if published is None:
            raise ValueError(
                "cleargrasp: its priors come from neither a checkpoint nor a weights folder, so nothing says "
                "which refined depth they give; set priors_checkpoint"
            )
        return {"sha256": published["sha256"]}

    def predict_priors(self, batch: Mapping) -> dict[str, torch.Tensor]:
        """Mask, boundary and normal priors of a batch, in :meth:`GeometryPriors.predict_priors`' format."""
        return oracle_priors(batch) if self.oracle else self._priors_model().predict_priors(batch)

    def refine(self, batch: dict, uncertainty: bool = True) -> dict[str, torch.Tensor]:
        """The priors of a batch and the depth the global optimization completes from them: ``depth``
        (B, 1, H, W) metres, ``mask_prob``, ``boundary_prob``, ``normals`` and, with ``uncertainty_modes`` and
        ``uncertainty`` (false where no one reads it: a training step, a depth alone), ``uncertainty`` (what
        the refined-depth cache stores)."""
        with stage("priors"):
            priors = self.predict_priors(batch)
        with stage("global optimization"):
            wanted = uncertainty and self.uncertainty_modes > 0
            return priors | self._optimize(batch, priors, with_uncertainty=wanted)

    def optimize(self, batch: dict, priors: Mapping[str, torch.Tensor]) -> torch.Tensor:
        """The depth (B, 1, H, W) the global optimization completes from given priors (``predict_priors``'
        format): the priors of the network, of the ground truth, or a mix of both (what a better prior buys)."""
        return self._optimize(batch, priors, with_uncertainty=False)["depth"]

    def _optimize(
        self, batch: dict, priors: Mapping[str, torch.Tensor], with_uncertainty: bool
    ) -> dict[str, torch.Tensor]:
        delete = dilated_mask(priors["mask_prob"], self.mask_dilation_px, self.delete_threshold)
        occlusion = priors["boundary_prob"][:, OCCLUSION : OCCLUSION + 1]
        weight = ((1.0 - occlusion) ** 3).clamp(min=self.min_boundary_weight)
        # a normal facing away from the camera is never seen, and depth2depth ignores it: zero it, so the
        # solver's frame check still guards against a wrong convention
        normals = priors["normals"] * (priors["normals"][:, 2:3] < 0)
        raw, normals, weight, occlusion, K = (
            t.detach().to("cpu", torch.float32).numpy()
            for t in (batch["raw_depth"], normals, weight, occlusion, batch["K"])
        )
        delete = delete.cpu().numpy()
        mask_prob = priors["mask_prob"].detach().to("cpu", torch.float32).numpy()
        mask = mask_prob > 0.5
        out: dict[str, list[np.ndarray]] = {"depth": [], "uncertainty": []}
        for i in range(len(raw)):
            normals_i, weight_i = normals[i], weight[i, 0]
            if self.outline_band_px:
                normals_i, weight_i = self._round_outline(
                    normals_i, weight_i, mask[i, 0], occlusion[i, 0], K[i]
                )
            depth, spread = self._complete(
                raw[i, 0], normals_i, weight_i, K[i], delete[i, 0], mask[i, 0], with_uncertainty
            )
            out["depth"].append(depth)
            if with_uncertainty:
                out["uncertainty"].append(refined_uncertainty(depth, spread, raw[i, 0], mask_prob[i, 0]))
        device = batch["raw_depth"].device
        return {k: torch.from_numpy(np.stack(v))[:, None].to(device) for k, v in out.items() if v}

    def _round_outline(
        self, normals: np.ndarray, weight: np.ndarray, mask: np.ndarray, occlusion: np.ndarray, K: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Round-profile normals at the glass's occluding outline (the pixels just outside the mask within 2 px
        of a predicted occlusion boundary), and no cut within ``outline_band_px`` of it on the glass's side."""
        occluding = (
            ndimage.binary_dilation(mask) & ~mask & ndimage.binary_dilation(occlusion > 0.5, iterations=2)
        )
        if not occluding.any():
            return normals, weight
        normals = round_profile_normals(normals, mask, occluding, K)
        # the pixels on the outline keep their cut, so that no pair across it ties the glass to what lies behind
        inner = ndimage.binary_erosion(mask, border_value=1)
        band = inner & (ndimage.distance_transform_edt(~occluding) <= self.outline_band_px)
        return normals, np.where(band, 1.0, weight).astype(weight.dtype)

    def predict_depth(self, batch: dict) -> torch.Tensor:
        return self.refine(batch, uncertainty=False)["depth"]

    def test_step(self, batch: dict, batch_idx: int) -> dict:
        out = self.refine(batch)
        return {k: out[k] for k in ("depth", "uncertainty") if k in out}

    def _complete(
        self,
        raw: np.ndarray,
        normals: np.ndarray,
        weight: np.ndarray,
        K: np.ndarray,
        delete: np.ndarray,
        mask: np.ndarray,
        with_uncertainty: bool,
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """The completed depth of one frame and, when asked, :func:`posterior_std` of its last solve."""
        if not (raw[~delete] > 0).any():
            # nothing left to anchor the surface to: the frame keeps its raw depth (and is scored as such)
            log.warning(
                "cleargrasp: the predicted mask covers all raw depth of a frame; keeping its raw depth"
            )
            return raw, np.zeros_like(raw) if with_uncertainty else None
        settings = asdict(self.depth2depth)
        spread = {
            "residual_std": self.uncertainty_residual_std,
            "modes": self.uncertainty_modes,
            "focus": None,
        }
        if self.uncertainty_band_px:
            spread["focus"] = ndimage.binary_dilation(
                mask, iterations=self.mask_dilation_px + self.uncertainty_band_px
            )
        hits = self._surface_hits(raw, K, delete, mask)
        data_weight, initial = None, None
        if hits is not None:
            config = self.surface_hits
            depth = complete_depth(
                raw, normals, weight, K, delete & ~hits, np.where(hits, config.weight, 1.0), **settings
            )
            initial = depth  # the second solve, without the outliers, starts from the first
            kept = hits & (np.abs(depth - raw) <= config.outlier_m)
            delete, data_weight = delete & ~kept, np.where(kept, config.weight, 1.0)
            if np.array_equal(kept, hits):  # no outlier dropped: a second solve would repeat this one
                if not with_uncertainty:
                    return depth, None
                return depth, posterior_std(
                    raw, normals, weight, K, delete, data_weight, **spread, **settings
                )
        if not with_uncertainty:
            return complete_depth(
                raw, normals, weight, K, delete, data_weight, initial=initial, **settings
            ), None
        # the last solve and its spread share their inputs' checks, the system and the block's factorisation
        return complete_depth_with_std(
            raw, normals, weight, K, delete, data_weight, **spread, initial=initial, **settings
        )

    def _surface_hits(self, raw: np.ndarray, K: np.ndarray, delete: np.ndarray, mask: np.ndarray):
        """The raw depths on the predicted glass kept as weak data, or None (off, no support plane, no hit)."""
        if self.surface_hits is None:
            return None
        kept = np.where(delete, 0.0, raw)
        plane = support_plane(kept, K, self.surface_hits)
        if plane is None:
            return None
        hits = surface_hits(raw, mask, K, plane, self.surface_hits)
        return hits if hits.any() else None
