"""Ground-truth labels derived from rendered geometry: transparent mask and ClearGrasp-style boundary classes."""

from __future__ import annotations

import cv2
import numpy as np

from transdiff.data.sample import CONTACT, OCCLUSION


def boundary_labels(
    depth: np.ndarray,
    instance: np.ndarray,
    transparent_ids: list[int],
    jump: float = 0.01,
    thickness_px: int = 1,
    self_jump: float = 0.02,
) -> np.ndarray:
    """ClearGrasp's outline classes (H, W) uint8 for the glass objects.

    1 (occlusion boundary): a glass pixel next to a pixel of something else whose depth differs by more than
    ``jump`` metres, on both sides of the jump: the silhouette against what lies behind the glass, and the outline of
    a glass where something nearer hides part of it (the global optimization cuts the surface only at pixels that
    carry the label, so a glass seen behind another would otherwise be joined to the one in front); and a glass
    pixel next to a pixel of the same glass more than ``self_jump`` metres apart: where a rim hides the glass's
    own inside, a depth discontinuity that normals alone would integrate across (ground-truth priors without it put
    the inside of bowls seen from above 4-12 cm too close). ``self_jump`` is larger than ``jump`` because a steep
    wall seen at a grazing angle changes depth by about a centimetre per pixel without a break. 2 (contact edge): a
    glass pixel next to something else at the same depth (within ``jump``): where the glass touches the table or
    another object. Lines are widened by ``thickness_px`` pixels on each side, as ClearGrasp's outlines are drawn a
    few pixels wide.
    """
    height, width = depth.shape
    occlusion = np.zeros((height, width), bool)
    contact = np.zeros((height, width), bool)
    glass = np.isin(instance, transparent_ids)
    padded_depth = np.pad(depth, 1, mode="edge")
    padded_instance = np.pad(instance, 1, mode="edge")
    for dy, dx in ((-1, 0), (1, 0), (0, -1), (0, 1)):
        neighbour_depth = padded_depth[1 + dy : 1 + dy + height, 1 + dx : 1 + dx + width]
        neighbour_instance = padded_instance[1 + dy : 1 + dy + height, 1 + dx : 1 + dx + width]
        other = glass & (neighbour_instance != instance)
        gap = np.where(neighbour_depth > 0, np.abs(neighbour_depth - depth), np.inf)  # nothing there: a jump
        occlusion |= other & (gap > jump)
        occlusion |= glass & (neighbour_instance == instance) & (gap > self_jump)
        contact |= other & (gap <= jump)
    labels = np.zeros((height, width), np.uint8)
    if thickness_px > 0:
        kernel = np.ones((2 * thickness_px + 1, 2 * thickness_px + 1), np.uint8)
        occlusion = cv2.dilate(occlusion.astype(np.uint8), kernel).astype(bool)
        contact = cv2.dilate(contact.astype(np.uint8), kernel).astype(bool)
    labels[contact] = CONTACT
    labels[occlusion] = (
        OCCLUSION  # a pixel that is both is an occlusion boundary: the depth jump matters more
    )
    return labels
