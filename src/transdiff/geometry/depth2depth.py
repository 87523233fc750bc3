"""Global depth completion ("depth2depth") of Zhang & Funkhouser (2018), the optimisation stage of ClearGrasp.

Written from the published energy (see the project's design brief, section 4); no code of the original program is
used. Conventions are the project's: depth in metres (0 = missing), unit normals in the OpenCV camera frame (x right,
y down, z forward), pixel (u, v) at integer coordinates, so its ray is ``((u - cx) / fx, (v - cy) / fy, 1)``.

The unknown is the depth ``d`` at every pixel; with ``P(p) = d_p * ray(p)`` every residual is linear in ``d``:

* data:       ``w_D * (d_p - d0_p)``                            at pixels with observed depth ``d0_p > 0``;
* smoothness: ``w_S * (d_p - d_q)``                             for every ordered 4-neighbour pair (p, q);
* tangent:    ``w_N * fx * B_p * <n_p, P(q) - P(p)>``           for every ordered pair whose ``n_p`` faces the camera
  (``n_z < 0``) and whose ``B_p > 0``; ``B = (1 - P(occlusion boundary))^3`` cuts the surface at predicted edges.

The normal equations form a symmetric positive-definite 5-point system. Away from the holes the data term dominates
(``w_D^2 = 1e6`` against at most a few ``1e5`` of tangent coupling), so the system there is strictly diagonally dominant
and its influence decays by a constant factor per pixel. :func:`complete_depth` exploits that: it factorises only the
holes plus a ring of observed pixels and treats the rest with Jacobi sweeps, alternating the two (block Gauss-Seidel,
which converges for any SPD matrix) until nothing moves by more than ``tol``. The result is the solution of the full
system to that tolerance, not an approximation; where the data term is too weak for that to pay, it solves the full
system directly.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Literal

import numpy as np
import scipy.sparse as sp
from scipy import ndimage
from scipy.sparse.linalg import splu

Solver = Literal["auto", "ring", "full"]

_CROSS = ndimage.generate_binary_structure(2, 1)


@dataclass(frozen=True)
class Depth2DepthConfig:
    """Weights and solver settings of :func:`complete_depth` (ClearGrasp's values by default).

    ``complete_depth(raw, normals, weight, K, **dataclasses.asdict(cfg))`` runs it; the field names are the keyword
    arguments, and the weights are the C++ program's ``-inertia_weight -smoothness_weight -tangent_weight``.
    """

    inertia_weight: float = 1000.0
    smoothness_weight: float = 0.001
    tangent_weight: float = 1.0
    solver: Solver = "auto"
    ring_width: int = 3
    tol: float = 1e-8


@dataclass(frozen=True)
class SolveInfo:
    """What :func:`complete_depth_with_info` did: which solver, how many pixels it factorised, how long it took."""

    solver: Literal["ring", "full"]
    n_pixels: int
    n_unknown: int
    n_factorised: int
    outer_iterations: int
    seconds: float


@dataclass(frozen=True)
class _System:
    """The normal equations ``M d = rhs`` as a 5-point stencil on the (H, W) grid."""

    diag: np.ndarray  # (H, W)   M[p, p]
    east: np.ndarray  # (H, W-1) M[p, p + (0, 1)]
    south: np.ndarray  # (H-1, W) M[p, p + (1, 0)]
    rhs: np.ndarray  # (H, W)

    def off_product(self, x: np.ndarray) -> np.ndarray:
        """``(M - diag(M)) @ x`` on the grid."""
        y = np.zeros_like(x)
        y[:, :-1] += self.east * x[:, 1:]
        y[:, 1:] += self.east * x[:, :-1]
        y[:-1, :] += self.south * x[1:, :]
        y[1:, :] += self.south * x[:-1, :]
        return y

    def matrix(self, block: np.ndarray | None = None) -> sp.csc_matrix:
        """Sparse ``M`` restricted to the pixels in ``block`` (all pixels when None), in row-major pixel order."""
        h, w = self.diag.shape
        if block is None:
            block = np.ones((h, w), dtype=bool)
        index = np.full((h, w), -1, dtype=np.int64)
        n = int(np.count_nonzero(block))
        index[block] = np.arange(n)
        both_e = block[:, :-1] & block[:, 1:]
        both_s = block[:-1, :] & block[1:, :]
        a_e, b_e, v_e = index[:, :-1][both_e], index[:, 1:][both_e], self.east[both_e]
        a_s, b_s, v_s = index[:-1, :][both_s], index[1:, :][both_s], self.south[both_s]
        d = np.arange(n)
        rows = np.concatenate([d, a_e, b_e, a_s, b_s])
        cols = np.concatenate([d, b_e, a_e, b_s, a_s])
        vals = np.concatenate([self.diag[block], v_e, v_e, v_s, v_s])
        return sp.csc_matrix((vals, (rows, cols)), shape=(n, n))


def _factorise(matrix: sp.csc_matrix):
    """Sparse LDL-like factorisation of an SPD matrix: symmetric fill-reducing order, no pivoting (stable for SPD)."""
    try:
        return splu(
            matrix, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options={"SymmetricMode": True}
        )
    except RuntimeError as exc:  # "Factor is exactly singular"
        raise ValueError(
            "the depth2depth system is singular: some pixels are constrained by no term; pass smoothness_weight > 0 "
            "(ClearGrasp uses 0.001) so every pixel is tied to its neighbours"
        ) from exc


def assemble_system(
    observed_depth: np.ndarray,
    normals: np.ndarray,
    boundary_weight: np.ndarray,
    K: np.ndarray,
    inertia_weight: float,
    smoothness_weight: float,
    tangent_weight: float,
) -> _System:
    """Normal equations of the depth2depth energy, assembled per edge with array arithmetic (no pixel loops).

    A residual ``a x_p + b x_q - c`` adds ``a^2, b^2`` to the diagonal, ``a b`` to the coupling of p and q and
    ``a c, b c`` to the right-hand side; summing those over the three terms gives the stencil directly, which is
    several times faster than forming the residual matrix ``A`` and ``A^T A``.
    """
    h, w = observed_depth.shape
    fx, fy, cx, cy = float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])
    nx, ny, nz = (np.asarray(c, dtype=np.float64) for c in normals)
    ray_x = (np.arange(w, dtype=np.float64) - cx) / fx
    ray_y = (np.arange(h, dtype=np.float64) - cy) / fy
    n_dot_ray = nx * ray_x[None, :] + ny * ray_y[:, None] + nz  # <n_p, ray(p)>
    # Residual scale of the pairs that start at p; 0 where the normal faces away (or is missing) or B_p = 0.
    scale = np.where(nz < 0.0, tangent_weight * fx * np.asarray(boundary_weight, dtype=np.float64), 0.0)
    step_x, step_y = nx / fx, ny / fy  # <n_p, ray(p + (0, 1)) - ray(p)>, <n_p, ray(p + (1, 0)) - ray(p)>
    self_coef = scale * n_dot_ray  # minus the coefficient of d_p in every pair that starts at p

    observed = observed_depth > 0
    wd2 = inertia_weight**2
    ws2 = 2.0 * smoothness_weight**2  # both ordered pairs of an edge
    diag = np.where(observed, wd2, 0.0)
    rhs = np.where(observed, wd2 * observed_depth, 0.0)

    def edges(first: slice, second: slice, step: np.ndarray, axis: int) -> np.ndarray:
        i = (slice(None), first) if axis == 1 else (first, slice(None))
        j = (slice(None), second) if axis == 1 else (second, slice(None))
        # pair first -> second uses the first pixel's normal, pair second -> first the second's
        a_f, b_f = self_coef[i], scale[i] * (n_dot_ray[i] + step[i])
        a_s, b_s = self_coef[j], scale[j] * (n_dot_ray[j] - step[j])
        diag[i] += a_f**2 + b_s**2 + ws2
        diag[j] += b_f**2 + a_s**2 + ws2
        return -(a_f * b_f) - (a_s * b_s) - ws2

    east = edges(slice(None, -1), slice(1, None), step_x, axis=1)
    south = edges(slice(None, -1), slice(1, None), step_y, axis=0)
    return _System(diag=diag, east=east, south=south, rhs=rhs)


def _solve_full(system: _System) -> np.ndarray:
    factor = _factorise(system.matrix())
    return factor.solve(system.rhs.ravel()).reshape(system.diag.shape)


def _solve_ring(
    system: _System, block: np.ndarray, initial: np.ndarray, tol: float, max_outer: int = 50, max_sweeps: int = 200
) -> tuple[np.ndarray, int]:
    """Block Gauss-Seidel: exact solve on ``block`` (holes + ring), Jacobi on the diagonally dominant rest.

    Each outer iteration solves the block with the rest held, then relaxes the rest with the block held; both
    steps lower the (convex) energy, so it converges to the full system's solution. Because the ring separates
    the holes from the rest by ``ring_width`` strongly anchored pixels, an outer iteration shrinks the error by
    about ``rho ** ring_width`` (rho = the Jacobi rate, ~0.2), so two or three iterations reach ``tol``.
    """
    x = initial.copy()
    rest = ~block
    inv_diag = 1.0 / system.diag
    factor = _factorise(system.matrix(block)) if block.any() else None
    for outer in range(1, max_outer + 1):
        block_change = 0.0
        if factor is not None:
            held = np.where(block, 0.0, x)
            new_block = factor.solve(system.rhs[block] - system.off_product(held)[block])
            block_change = float(np.max(np.abs(new_block - x[block])))
            x[block] = new_block
        rest_change = 0.0
        for sweep in range(max_sweeps):
            new = (system.rhs - system.off_product(x)) * inv_diag
            change = float(np.max(np.abs(new[rest] - x[rest]), initial=0.0))
            x[rest] = new[rest]
            if sweep == 0:
                rest_change = change
            if change <= tol:
                break
        else:
            raise RuntimeError("depth2depth: Jacobi sweeps did not converge; use solver='full'")
        if outer > 1 and block_change <= tol and rest_change <= tol:
            return x, outer
    raise RuntimeError("depth2depth: block iteration did not converge; use solver='full'")


def _validate(
    raw_depth: np.ndarray,
    normals: np.ndarray,
    boundary_weight: np.ndarray,
    K: np.ndarray,
    delete_mask: np.ndarray | None,
    inertia_weight: float,
    smoothness_weight: float,
    tangent_weight: float,
    solver: str,
    ring_width: int,
    tol: float,
) -> None:
    if raw_depth.ndim != 2 or min(raw_depth.shape) < 2:
        raise ValueError(f"raw_depth must be an (H, W) array with H, W >= 2, got shape {raw_depth.shape}")
    h, w = raw_depth.shape
    if not np.issubdtype(raw_depth.dtype, np.number):
        raise ValueError(f"raw_depth must be numeric (float metres), got dtype {raw_depth.dtype}")
    if np.isnan(raw_depth).any():
        raise ValueError("raw_depth contains NaN; mark missing depth with 0 (e.g. np.nan_to_num(depth, nan=0.0))")
    if not np.isfinite(raw_depth).all() or (raw_depth < 0).any():
        raise ValueError("raw_depth must be finite and >= 0 (metres, 0 = missing); it has inf or negative values")
    if normals.shape != (3, h, w):
        hint = " (channels last? pass normals.transpose(2, 0, 1))" if normals.shape == (h, w, 3) else ""
        raise ValueError(f"normals must have shape (3, H, W) = (3, {h}, {w}), got {normals.shape}{hint}")
    if not np.isfinite(normals).all():
        raise ValueError("normals contain NaN or inf; pass unit normals, or zero vectors where there is no normal")
    norm = np.sqrt(np.sum(np.asarray(normals, dtype=np.float64) ** 2, axis=0))
    given = norm > 0
    if given.any() and np.max(np.abs(norm[given] - 1.0)) > 2e-2:
        raise ValueError(
            "normals must be unit vectors (or zero where missing): lengths range "
            f"{norm[given].min():.3g}..{norm[given].max():.3g}; normalise with n / np.linalg.norm(n, axis=0), and "
            "decode colour-encoded normals (2 * rgb - 1) first"
        )
    if given.any() and np.mean(normals[2][given] > 0) > 0.5:
        raise ValueError(
            "most normals point away from the camera (n_z > 0); normals must be in the OpenCV camera frame (x right, "
            "y down, z forward), where visible surfaces have n_z < 0. For normals with y up and z toward the camera "
            "(OpenGL / ClearGrasp), negate the y and z components"
        )
    if boundary_weight.shape != (h, w):
        raise ValueError(f"boundary_weight must have shape (H, W) = ({h}, {w}), got {boundary_weight.shape}")
    if not np.isfinite(boundary_weight).all() or boundary_weight.min() < 0 or boundary_weight.max() > 1:
        hint = " (ClearGrasp's PNG stores B x 1000: divide it by 1000)" if boundary_weight.max() > 1 else ""
        raise ValueError(f"boundary_weight must be finite and in [0, 1]{hint}")
    K = np.asarray(K)
    if K.shape != (3, 3) or not np.isfinite(K).all():
        raise ValueError(f"K must be a finite 3x3 intrinsics matrix, got shape {K.shape}")
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise ValueError(f"K must have positive focal lengths, got fx={K[0, 0]}, fy={K[1, 1]}")
    if delete_mask is not None and delete_mask.shape != (h, w):
        raise ValueError(f"delete_mask must have shape (H, W) = ({h}, {w}), got {delete_mask.shape}")
    if delete_mask is not None and delete_mask.dtype != bool:
        raise ValueError(f"delete_mask must be a boolean array, got dtype {delete_mask.dtype} (use mask > 0)")
    for name, value, strict in (
        ("inertia_weight", inertia_weight, True),
        ("smoothness_weight", smoothness_weight, False),
        ("tangent_weight", tangent_weight, False),
    ):
        if not np.isfinite(value) or value < 0 or (strict and value == 0):
            raise ValueError(f"{name} must be finite and {'> 0' if strict else '>= 0'}, got {value}")
    if solver not in ("auto", "ring", "full"):
        raise ValueError(f"solver must be 'auto', 'ring' or 'full', got {solver!r}")
    if ring_width < 1:
        raise ValueError(f"ring_width must be >= 1, got {ring_width}")
    if not tol > 0:
        raise ValueError(f"tol must be > 0 (metres), got {tol}")


def complete_depth_with_info(
    raw_depth: np.ndarray,
    normals: np.ndarray,
    boundary_weight: np.ndarray,
    K: np.ndarray,
    delete_mask: np.ndarray | None = None,
    *,
    inertia_weight: float = 1000.0,
    smoothness_weight: float = 0.001,
    tangent_weight: float = 1.0,
    solver: Solver = "auto",
    ring_width: int = 3,
    tol: float = 1e-8,
) -> tuple[np.ndarray, SolveInfo]:
    """:func:`complete_depth` in float64, also returning a :class:`SolveInfo` (for the CLI, benchmarks and tests).

    The CLI needs float64: it truncates ``depth * 4000`` to uint16 like the C++ program, and a float32 round trip
    would move observed pixels that sit within 1e-7 of an integer step across it.
    """
    start = time.perf_counter()
    raw_depth, normals, boundary_weight = np.asarray(raw_depth), np.asarray(normals), np.asarray(boundary_weight)
    delete_mask = None if delete_mask is None else np.asarray(delete_mask)
    _validate(
        raw_depth, normals, boundary_weight, K, delete_mask, inertia_weight, smoothness_weight,
        tangent_weight, solver, ring_width, tol,
    )  # fmt: skip
    depth = raw_depth.astype(np.float64)
    if delete_mask is not None:
        depth[delete_mask] = 0.0
    observed = depth > 0
    if not observed.any():
        raise ValueError("no observed depth left (all zero after delete_mask); depth2depth needs some raw depth")
    median = float(np.median(depth[observed]))
    if median > 20.0:
        raise ValueError(
            f"raw_depth looks like millimetres (median of valid depth {median:.4g} > 20); pass metres (depth / 1000)"
        )
    system = assemble_system(
        depth, normals, boundary_weight, np.asarray(K, dtype=np.float64),
        inertia_weight, smoothness_weight, tangent_weight,
    )  # fmt: skip

    block = ndimage.binary_dilation(~observed, structure=_CROSS, iterations=ring_width) if (~observed).any() else ~observed
    n_block = int(np.count_nonzero(block))
    if solver == "auto":
        # Jacobi on the rest converges fast only where it is strongly diagonally dominant (Gershgorin ratio);
        # and a block covering most of the image saves nothing over one full factorisation.
        off = _System(np.zeros_like(depth), np.abs(system.east), np.abs(system.south), system.rhs)
        ratio = off.off_product(np.ones_like(depth))[~block] / system.diag[~block]
        dominant = ratio.size == 0 or float(ratio.max()) < 0.5
        solver = "ring" if dominant and n_block < 0.6 * depth.size else "full"

    if solver == "ring":
        result, outer = _solve_ring(system, block, np.where(observed, depth, 0.0), tol)
    else:
        result, outer, n_block = _solve_full(system), 1, depth.size
    if not np.isfinite(result).all():
        raise ValueError("depth2depth produced non-finite depth; the system is ill-posed (check weights and normals)")
    info = SolveInfo(
        solver=solver,  # type: ignore[arg-type]
        n_pixels=depth.size,
        n_unknown=int(np.count_nonzero(~observed)),
        n_factorised=n_block,
        outer_iterations=outer,
        seconds=time.perf_counter() - start,
    )
    return result, info


def complete_depth(
    raw_depth: np.ndarray,
    normals: np.ndarray,
    boundary_weight: np.ndarray,
    K: np.ndarray,
    delete_mask: np.ndarray | None = None,
    *,
    inertia_weight: float = 1000.0,
    smoothness_weight: float = 0.001,
    tangent_weight: float = 1.0,
    solver: Solver = "auto",
    ring_width: int = 3,
    tol: float = 1e-8,
) -> np.ndarray:
    """Complete ``raw_depth`` (H, W) metres, 0 = missing, by depth2depth's global optimisation; returns float32 metres.

    Args:
        raw_depth: observed depth in metres; 0 marks missing pixels (NaN is rejected: set it to 0).
        normals: (3, H, W) unit surface normals in the OpenCV camera frame; zero vectors mean "no normal".
        boundary_weight: (H, W) ``B`` in [0, 1]: the tangent term of pixel p is scaled by ``B_p``; ClearGrasp uses
            ``(1 - P(occlusion boundary))^3`` so the surface may tear where the network sees an occlusion edge.
        K: 3x3 pinhole intrinsics of the image.
        delete_mask: optional (H, W) bool; raw depth there is dropped before solving (e.g. transparent objects).
        inertia_weight, smoothness_weight, tangent_weight: ``w_D, w_S, w_N`` (each multiplies a residual).
        solver: "ring" (holes + a ring factorised, the rest relaxed; exact to ``tol``), "full" (one factorisation of
            all pixels) or "auto" (ring where the data term makes it converge fast, else full).
        ring_width: ring of observed pixels solved together with the holes (4-neighbour steps).
        tol: convergence tolerance of the ring solver in metres (max change of any pixel).

    Observed pixels move too (by ~0.1 mm on ClearGrasp's sample), since the data term is soft, as in the original.
    """
    depth, _ = complete_depth_with_info(
        raw_depth, normals, boundary_weight, K, delete_mask,
        inertia_weight=inertia_weight, smoothness_weight=smoothness_weight, tangent_weight=tangent_weight,
        solver=solver, ring_width=ring_width, tol=tol,
    )  # fmt: skip
    return depth.astype(np.float32)


@dataclass(frozen=True)
class SphereScene:
    """An analytic scene for tests and benchmarks: exact depth, normals and masks of spheres before a tilted plane."""

    depth: np.ndarray  # (H, W) float64 metres, exact
    normals: np.ndarray  # (3, H, W) float64, OpenCV frame, exact
    K: np.ndarray  # (3, 3)
    sphere_mask: np.ndarray  # (H, W) bool: pixels that see a sphere
    occlusion_boundary: np.ndarray  # (H, W) bool: pixels with a 4-neighbour on the other surface


def sphere_scene(
    height: int,
    width: int,
    spheres: tuple[tuple[float, float, float, float], ...] = ((0.03, 0.01, 0.7, 0.09),),
    plane_normal: tuple[float, float, float] = (0.15, -0.45, -1.0),
    plane_point: tuple[float, float, float] = (0.0, 0.0, 1.0),
    focal: float | None = None,
) -> SphereScene:
    """Ray-cast spheres ``(x, y, z, radius)`` (metres, camera frame) in front of a plane, with a centred pinhole K.

    ``focal`` defaults to ``0.9 * width`` (a ~58 degree horizontal field of view, like an RGB-D sensor).
    """
    f = 0.9 * width if focal is None else focal
    K = np.array([[f, 0.0, (width - 1) / 2.0], [0.0, f, (height - 1) / 2.0], [0.0, 0.0, 1.0]])
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    ray = np.stack([(u - K[0, 2]) / f, (v - K[1, 2]) / f, np.ones_like(u)])
    n_plane = np.asarray(plane_normal, dtype=np.float64)
    n_plane /= np.linalg.norm(n_plane)
    depth = np.full((height, width), float(n_plane @ np.asarray(plane_point))) / np.tensordot(n_plane, ray, axes=1)
    normals = np.broadcast_to(n_plane[:, None, None], ray.shape).copy()
    sphere_mask = np.zeros((height, width), dtype=bool)
    ray2 = np.sum(ray**2, axis=0)
    for x, y, z, radius in spheres:
        centre = np.array([x, y, z])
        rc = np.tensordot(centre, ray, axes=1)
        disc = rc**2 - ray2 * (centre @ centre - radius**2)
        t = (rc - np.sqrt(np.maximum(disc, 0.0))) / ray2
        hit = (disc > 0) & (t < depth)
        depth[hit] = t[hit]
        normals[:, hit] = (t[hit] * ray[:, hit] - centre[:, None]) / radius
        sphere_mask |= hit
    boundary = np.zeros_like(sphere_mask)
    for axis in (0, 1):
        edge = np.diff(sphere_mask, axis=axis)
        if axis == 0:
            boundary[:-1] |= edge
            boundary[1:] |= edge
        else:
            boundary[:, :-1] |= edge
            boundary[:, 1:] |= edge
    return SphereScene(depth=depth, normals=normals, K=K, sphere_mask=sphere_mask, occlusion_boundary=boundary)
