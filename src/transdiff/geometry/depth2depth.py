"""Global depth completion ("depth2depth") of Zhang & Funkhouser (2018), the optimisation stage of ClearGrasp.

Written from the published energy (see the project's design brief, section 4); no code of the original program is
used. Conventions are the project's: depth in metres (0 = missing), unit normals in the OpenCV camera frame (x right,
y down, z forward), pixel (u, v) at integer coordinates, so its ray is ``((u - cx) / fx, (v - cy) / fy, 1)``.

The unknown is the depth ``d`` at every pixel; with ``P(p) = d_p * ray(p)`` every residual is linear in ``d``:

* data:       ``w_D * c_p * (d_p - d0_p)``                      at pixels with observed depth ``d0_p > 0``
  (``c_p`` = ``data_weight``, 1 by default: weak data such as a sensor's noisy hits on glass take ``c_p < 1``);
* smoothness: ``w_S * (d_p - d_q)``                             for every ordered 4-neighbour pair (p, q);
* tangent:    ``w_N * fx * B_p * <n_p, P(q) - P(p)>``           for every ordered pair whose ``n_p`` faces the camera
  (``n_z < 0``) and whose ``B_p > 0``; ``B = (1 - P(occlusion boundary))^3`` cuts the surface at predicted edges.

Solving: the normal equations form a symmetric positive-definite 5-point system. Factorising all of it costs
~0.2 s at 320x240 and ~2 s at 640x480 here. But only the holes need a direct solve: at observed pixels the data term
(``w_D^2 = 1e6``) outweighs the tangent coupling (``~(fx |<n, ray>|)^2`` per pair), so those rows are diagonally
dominant (Gershgorin ratio ~0.25 on ClearGrasp's sample, ~0.45 on a 320x240 frame) and relaxation converges there
quickly. The "ring" solver factorises the holes plus a ring of observed pixels and relaxes the rest by red-black
Gauss-Seidel, alternating the two (block Gauss-Seidel). Each step minimises the convex energy over its pixels, so the
iteration converges to the solution of the full system, and it stops when no pixel moves by more than ``tol``
(1e-8 m): the answer is the full solve's to ~1e-10 m (tests require 1e-7 m), not the approximation of holding the rest at the raw
depth, which would be off by up to centimetres where normals and raw depth disagree. Where the data term does not
dominate (small ``inertia_weight``, large focal lengths) or the holes cover most of the image, "auto" factorises the
full system instead.

One module, over 400 lines: the energy, its two solvers and their shared sparse operators are one method, tested
against ClearGrasp's C++ output as a whole.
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
# "auto" uses the ring solver only below this Gershgorin ratio of the relaxed pixels, and only when the holes plus
# ring cover at most this fraction of the image.
_MAX_RING_RATIO = 0.85
_MAX_RING_FRACTION = 0.75


@dataclass(frozen=True)
class Depth2DepthConfig:
    """Weights and solver settings of :func:`complete_depth` (ClearGrasp's values by default): the one place their
    defaults live, for the functions here, the ClearGrasp baseline and ``transdiff-depth2depth``.

    ``complete_depth(raw, normals, weight, K, **dataclasses.asdict(cfg))`` runs it; the field names are the keyword
    arguments, and the weights are the C++ program's ``-inertia_weight -smoothness_weight -tangent_weight``.
    """

    #: ``w_D``, ``w_S``, ``w_N``: each multiplies its term's residuals
    inertia_weight: float = 1000.0
    smoothness_weight: float = 0.001
    tangent_weight: float = 1.0
    #: "ring" (holes + a ring factorised, the rest relaxed; exact to ``tol``), "full" (one factorisation of all
    #: pixels) or "auto" (ring where the data term makes it converge fast, else full)
    solver: Solver = "auto"
    #: ring of observed pixels solved together with the holes (4-neighbour steps)
    ring_width: int = 2
    #: convergence tolerance of the ring solver in metres (max change of any pixel)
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


def _assemble_system(
    observed_depth: np.ndarray,
    data_weight: np.ndarray,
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

    data = np.where(
        observed_depth > 0, inertia_weight**2 * np.asarray(data_weight, dtype=np.float64) ** 2, 0.0
    )
    ws2 = 2.0 * smoothness_weight**2  # both ordered pairs of an edge
    diag = data.copy()
    rhs = data * observed_depth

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


def _block_factor(system: _System, block: np.ndarray):
    """The factorisation of ``M`` restricted to ``block``: the ring solver's and :func:`posterior_std`'s, one
    call, so that either may hand it to the other bit for bit."""
    return _factorise(system.matrix(block))


def _solve_full(system: _System) -> np.ndarray:
    factor = _factorise(system.matrix())
    return factor.solve(system.rhs.ravel()).reshape(system.diag.shape)


class _Stencil:
    """Gather form of the off-diagonal stencil at a set of pixels, on a zero-padded flat grid (no bounds checks)."""

    def __init__(self, system: _System, pixels: np.ndarray, exclude: np.ndarray | None = None) -> None:
        h, w = system.diag.shape
        self.stride = w + 2
        v, u = np.nonzero(pixels)
        self.index = (v + 1) * self.stride + (u + 1)
        east = np.zeros((h, w + 1))
        east[:, 1:-1] = system.east  # east[v, u + 1] couples (v, u) with (v, u + 1); padded both sides
        south = np.zeros((h + 1, w))
        south[1:-1, :] = system.south
        # coefficients towards the east, west, south and north neighbours
        coefs = [east[v, u + 1], east[v, u], south[v + 1, u], south[v, u]]
        self.offsets = [1, -1, self.stride, -self.stride]
        if exclude is not None:  # drop couplings to these pixels (e.g. the block, when holding the rest)
            padded = np.zeros((h + 2, w + 2), dtype=bool)
            padded[1:-1, 1:-1] = exclude
            flat = padded.ravel()
            coefs = [np.where(flat[self.index + o], 0.0, c) for c, o in zip(coefs, self.offsets, strict=True)]
        self.coefs = coefs

    def apply(self, x_padded: np.ndarray) -> np.ndarray:
        """``sum_q M[p, q] x_q`` over the 4 neighbours q of every pixel p of the set."""
        total = np.zeros(self.index.shape)
        for coef, offset in zip(self.coefs, self.offsets, strict=True):
            total += coef * x_padded[self.index + offset]
        return total


def _solve_ring(
    system: _System, block: np.ndarray, initial: np.ndarray, tol: float, factor=None, max_sweeps: int = 500
) -> tuple[np.ndarray, int]:
    """Block Gauss-Seidel: exact solve on ``block`` (holes + ring), red-black Gauss-Seidel on the rest.

    Each outer iteration minimises the energy exactly over the block with the rest held, then relaxes the rest with
    the block held until it settles; every step lowers the convex energy, so the iteration converges to the full
    system's solution (for any SPD matrix; fast when the rest is diagonally dominant). Errors on the rest decay
    geometrically away from the holes, so 2 to 5 outer iterations reach ``tol`` at ClearGrasp's weights (~15 at a
    Gershgorin ratio of 0.9). Red-black ordering makes each half-sweep one vectorised update of a colour.
    ``factor``: the block's factorisation (:func:`_block_factor`) when the caller has it already.
    """
    h, w = initial.shape
    x = np.zeros((h + 2) * (w + 2))
    inner = np.zeros((h + 2, w + 2), dtype=bool)
    inner[1:-1, 1:-1] = True
    x[inner.ravel()] = initial.ravel()
    checker = (np.add.outer(np.arange(h), np.arange(w)) % 2).astype(bool)
    colours = []
    for colour in (~block & ~checker, ~block & checker):
        stencil = _Stencil(system, colour)
        colours.append((stencil, system.rhs[colour], 1.0 / system.diag[colour]))
    if factor is None and block.any():
        factor = _block_factor(system, block)
    held = _Stencil(system, block, exclude=block)  # the block pixels' couplings to the held rest
    block_rhs = system.rhs[block]
    sweeps, outer = 0, 0
    while True:
        outer += 1
        block_change = 0.0
        if factor is not None:
            new = factor.solve(block_rhs - held.apply(x))
            block_change = float(np.max(np.abs(new - x[held.index])))
            x[held.index] = new
        first_change = None
        while True:
            change = 0.0
            for stencil, rhs, inv_diag in colours:
                new = (rhs - stencil.apply(x)) * inv_diag
                change = max(change, float(np.max(np.abs(new - x[stencil.index]), initial=0.0)))
                x[stencil.index] = new
            sweeps += 1
            first_change = change if first_change is None else first_change
            if change <= tol:
                break
            if sweeps >= max_sweeps:
                raise _NotConverged(sweeps)
        if outer > 1 and block_change <= tol and first_change <= tol:
            return x.reshape(h + 2, w + 2)[1:-1, 1:-1].copy(), outer


def _checked_initial(initial: np.ndarray, depth: np.ndarray) -> np.ndarray:
    initial = np.asarray(initial, dtype=np.float64)
    if initial.shape != depth.shape or not np.isfinite(initial).all():
        raise ValueError(
            f"initial must be a finite (H, W) depth like raw_depth {depth.shape}, got {initial.shape}"
        )
    return initial


class _NotConverged(RuntimeError):
    def __init__(self, sweeps: int) -> None:
        super().__init__(f"depth2depth: ring solver did not converge in {sweeps} sweeps; use solver='full'")


def _validate(
    raw_depth: np.ndarray,
    normals: np.ndarray,
    boundary_weight: np.ndarray,
    K: np.ndarray,
    delete_mask: np.ndarray | None,
    data_weight: np.ndarray | None,
    config: Depth2DepthConfig,
) -> None:
    if raw_depth.ndim != 2 or min(raw_depth.shape) < 2:
        raise ValueError(f"raw_depth must be an (H, W) array with H, W >= 2, got shape {raw_depth.shape}")
    h, w = raw_depth.shape
    if not np.issubdtype(raw_depth.dtype, np.number):
        raise ValueError(f"raw_depth must be numeric (float metres), got dtype {raw_depth.dtype}")
    if np.isnan(raw_depth).any():
        raise ValueError(
            "raw_depth contains NaN; mark missing depth with 0 (e.g. np.nan_to_num(depth, nan=0.0))"
        )
    if not np.isfinite(raw_depth).all() or (raw_depth < 0).any():
        raise ValueError(
            "raw_depth must be finite and >= 0 (metres, 0 = missing); it has inf or negative values"
        )
    if normals.shape != (3, h, w):
        hint = " (channels last? pass normals.transpose(2, 0, 1))" if normals.shape == (h, w, 3) else ""
        raise ValueError(f"normals must have shape (3, H, W) = (3, {h}, {w}), got {normals.shape}{hint}")
    if not np.isfinite(normals).all():
        raise ValueError(
            "normals contain NaN or inf; pass unit normals, or zero vectors where there is no normal"
        )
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
    if data_weight is not None and data_weight.shape != (h, w):
        raise ValueError(f"data_weight must have shape (H, W) = ({h}, {w}), got {data_weight.shape}")
    if data_weight is not None and (
        not np.isfinite(data_weight).all() or data_weight.min() < 0 or data_weight.max() > 1
    ):
        raise ValueError("data_weight must be finite and in [0, 1] (1 = an observed pixel's full data term)")
    for name, value, strict in (
        ("inertia_weight", config.inertia_weight, True),
        ("smoothness_weight", config.smoothness_weight, False),
        ("tangent_weight", config.tangent_weight, False),
    ):
        if not np.isfinite(value) or value < 0 or (strict and value == 0):
            raise ValueError(f"{name} must be finite and {'> 0' if strict else '>= 0'}, got {value}")
    if config.solver not in ("auto", "ring", "full"):
        raise ValueError(f"solver must be 'auto', 'ring' or 'full', got {config.solver!r}")
    if config.ring_width < 1:
        raise ValueError(f"ring_width must be >= 1, got {config.ring_width}")
    if not config.tol > 0:
        raise ValueError(f"tol must be > 0 (metres), got {config.tol}")


def _prepare(
    raw_depth, normals, boundary_weight, K, delete_mask, data_weight, config: Depth2DepthConfig
) -> tuple[np.ndarray, _System, np.ndarray]:
    """Checked inputs as the solvers take them: the observed depth (float64, 0 = unknown), the normal equations
    and the block (the pixels without a full data term, plus ``ring_width`` of the observed ones around them)."""
    raw_depth = np.asarray(raw_depth)
    normals = np.asarray(normals)
    boundary_weight = np.asarray(boundary_weight)
    delete_mask = None if delete_mask is None else np.asarray(delete_mask)
    data_weight = None if data_weight is None else np.asarray(data_weight, dtype=np.float64)
    _validate(raw_depth, normals, boundary_weight, K, delete_mask, data_weight, config)
    depth = raw_depth.astype(np.float64)
    if delete_mask is not None:
        depth[delete_mask] = 0.0
    if data_weight is not None:
        depth[data_weight == 0] = 0.0
    observed = depth > 0
    if not observed.any():
        raise ValueError(
            "no observed depth left (all zero after delete_mask); depth2depth needs some raw depth"
        )
    median = float(np.median(depth[observed]))
    if median > 20.0:
        raise ValueError(
            f"raw_depth looks like millimetres (median of valid depth {median:.4g} > 20); pass metres (depth / 1000)"
        )
    data_weight = np.ones_like(depth) if data_weight is None else data_weight
    system = _assemble_system(
        depth, data_weight, normals, boundary_weight, np.asarray(K, dtype=np.float64),
        config.inertia_weight, config.smoothness_weight, config.tangent_weight,
    )  # fmt: skip
    # pixels without a full data term are solved directly: relaxation converges fast only where it dominates
    missing = ~observed | (data_weight < 1.0)
    block = (
        ndimage.binary_dilation(missing, structure=_CROSS, iterations=config.ring_width)
        if missing.any()
        else missing
    )
    return depth, system, block


def complete_depth_with_info(
    raw_depth: np.ndarray,
    normals: np.ndarray,
    boundary_weight: np.ndarray,
    K: np.ndarray,
    delete_mask: np.ndarray | None = None,
    data_weight: np.ndarray | None = None,
    *,
    initial: np.ndarray | None = None,
    **settings,
) -> tuple[np.ndarray, SolveInfo]:
    """:func:`complete_depth` in float64, also returning a :class:`SolveInfo` (for the CLI, benchmarks and tests).

    The CLI needs float64: it truncates ``depth * 4000`` to uint16 like the C++ program, and a float32 round trip
    would move observed pixels that sit within 1e-7 of an integer step across it.
    """
    start = time.perf_counter()
    config = Depth2DepthConfig(**settings)
    depth, system, block = _prepare(raw_depth, normals, boundary_weight, K, delete_mask, data_weight, config)
    return _solve(depth, system, block, config, start, initial=initial)


def _solve(
    depth: np.ndarray,
    system: _System,
    block: np.ndarray,
    config: Depth2DepthConfig,
    start: float,
    factor=None,
    initial: np.ndarray | None = None,
) -> tuple[np.ndarray, SolveInfo]:
    """:func:`complete_depth_with_info` on prepared inputs; ``factor``: the block's (:func:`_block_factor`) when
    the caller has it already (the ring solver takes it instead of its own); ``initial``: where the ring
    solver starts (default: the observed depth, 0 in the holes)."""
    observed = depth > 0
    start_from = np.where(observed, depth, 0.0) if initial is None else _checked_initial(initial, depth)
    n_block = int(np.count_nonzero(block))
    chosen: Literal["ring", "full"] = "full" if config.solver == "full" else "ring"
    if config.solver == "auto":
        # Gauss-Seidel on the rest converges fast only where the data term dominates its row (Gershgorin ratio
        # < 0.85: rate <= 0.72 per sweep); and a block covering most of the image saves nothing over one full solve.
        absolute = _System(system.diag, np.abs(system.east), np.abs(system.south), system.rhs)
        ratio = absolute.off_product(np.ones_like(depth))[~block] / system.diag[~block]
        dominant = ratio.size == 0 or float(ratio.max()) < _MAX_RING_RATIO
        chosen = "ring" if dominant and n_block <= _MAX_RING_FRACTION * depth.size else "full"
    result, outer = None, 1
    if chosen == "ring":
        try:
            result, outer = _solve_ring(system, block, start_from, config.tol, factor)
        except _NotConverged:
            if config.solver == "ring":
                raise
            chosen = "full"
    if result is None:
        result, n_block = _solve_full(system), depth.size
    if not np.isfinite(result).all():
        raise ValueError(
            "depth2depth produced non-finite depth; the system is ill-posed (check weights and normals)"
        )
    info = SolveInfo(
        solver=chosen,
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
    data_weight: np.ndarray | None = None,
    *,
    initial: np.ndarray | None = None,
    **settings,
) -> np.ndarray:
    """Complete ``raw_depth`` (H, W) metres, 0 = missing, by depth2depth's global optimisation; returns float32 metres.

    Args:
        raw_depth: observed depth in metres; 0 marks missing pixels (NaN is rejected: set it to 0).
        normals: (3, H, W) unit surface normals in the OpenCV camera frame; zero vectors mean "no normal".
        boundary_weight: (H, W) ``B`` in [0, 1]: the tangent term of pixel p is scaled by ``B_p``; ClearGrasp uses
            ``(1 - P(occlusion boundary))^3`` so the surface may tear where the network sees an occlusion edge.
        K: 3x3 pinhole intrinsics of the image.
        delete_mask: optional (H, W) bool; raw depth there is dropped before solving (e.g. transparent objects).
        data_weight: optional (H, W) in [0, 1], the data term's weight per pixel relative to ``inertia_weight``
            (1 where None): weak data where the raw depth is only a hint, 0 drops it like ``delete_mask``.
        initial: optional (H, W) metres where the iterative ("ring") solver starts, e.g. the solve of the same
            frame with a few data weights changed: the same answer (to ``tol``) in fewer iterations.
        settings: fields of :class:`Depth2DepthConfig` by name (the weights, ``solver``, ``ring_width``, ``tol``);
            its defaults for those left out.

    Observed pixels move too (by ~0.1 mm on ClearGrasp's sample), since the data term is soft, as in the original.
    """
    depth, _ = complete_depth_with_info(
        raw_depth, normals, boundary_weight, K, delete_mask, data_weight, initial=initial, **settings
    )
    return depth.astype(np.float32)


#: Relative accuracy of the eigenvalues of :func:`posterior_std`'s Lanczos iteration (ARPACK's ``tol``; 0:
#: machine precision, as before): the one place its default lives. On 300 synthetic 320x240 frames (the shipped
#: priors) 1e-3 takes 22% fewer solves at 40 modes, with the std unchanged at the median frame (rank correlation
#: over the block 0.996 with the machine-precision std, its top decile the same) and the refined uncertainty's
#: AUSE 0.2% lower; where modes cluster at the cut, the 40th may be another one of the cluster.
MODE_TOL = 1e-3


def posterior_std(
    raw_depth: np.ndarray,
    normals: np.ndarray,
    boundary_weight: np.ndarray,
    K: np.ndarray,
    delete_mask: np.ndarray | None = None,
    data_weight: np.ndarray | None = None,
    *,
    residual_std: float,
    modes: int,
    mode_tol: float = MODE_TOL,
    focus: np.ndarray | None = None,
    **settings,
) -> np.ndarray:
    """How loosely the energy holds each completed pixel: (H, W) float32 metres; 0 beyond ``ring_width`` of the
    pixels without a full data term, where the data term pins the depth.

    Read as a Gaussian, ``exp(-E / (2 residual_std^2))``, the energy gives the depth the covariance
    ``residual_std^2 M^-1`` (``M``: its normal equations), taken here for the unknown pixels given the rest (the
    block: holes plus ring). Only its low-rank part is kept: the ``modes`` loosest eigenmodes of the block
    (shift-invert Lanczos on its factorisation, eigenvalues to a relative ``mode_tol``; 0: machine precision;
    the pipeline's count is ``ClearGraspBaseline``'s ``uncertainty_modes``), the deformations the energy barely
    resists, such as the scale along the rays of a glass that touches the scene through no contact edge (held
    only by the boundary floor and any weak data: such glasses come out centimetres off). The rest of
    ``M^-1``, each pixel's own stiffness against its neighbours, is alike wherever normals tie the surface and
    says nothing about where it is wrong.
    ``residual_std`` is not a sensor noise: it sets this spread against other sources of error (the caller's
    calibration). A surface that is held firmly but wrongly (a depth jump left uncut) does not show here.
    ``focus`` (H, W) bool, the pixels whose spread is wanted (e.g. around the glass): the spread is then taken
    over the block's pixels among them given all the others at their depth (their conditional spread, 0
    elsewhere), so the modes go to them and not to holes elsewhere, and the eigenproblem shrinks with them.
    ``settings`` are :class:`Depth2DepthConfig`'s fields, as for :func:`complete_depth` (nothing is solved here,
    so ``solver`` and ``tol`` do not matter). :func:`complete_depth_with_std` gives the depth too, sharing the
    work.
    """
    _check_uncertainty(residual_std, modes, mode_tol)
    config = Depth2DepthConfig(**settings)
    depth, system, block = _prepare(raw_depth, normals, boundary_weight, K, delete_mask, data_weight, config)
    return _posterior_std(system, _focused(block, focus), residual_std, modes, mode_tol)


def complete_depth_with_std(
    raw_depth: np.ndarray,
    normals: np.ndarray,
    boundary_weight: np.ndarray,
    K: np.ndarray,
    delete_mask: np.ndarray | None = None,
    data_weight: np.ndarray | None = None,
    *,
    residual_std: float,
    modes: int,
    mode_tol: float = MODE_TOL,
    focus: np.ndarray | None = None,
    initial: np.ndarray | None = None,
    **settings,
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`complete_depth` and :func:`posterior_std` of the same inputs at once: (depth, std), both (H, W)
    float32 metres, each as the two functions give it (the depth bit for bit, the std too at the same settings).

    The inputs are checked and the system assembled once, and where the ring solver runs (most frames) its
    factorisation of the block is the one the Lanczos iteration needs: it is made once, for both (without a
    ``focus``, whose smaller block takes its own). ``initial``: as for :func:`complete_depth`.
    """
    _check_uncertainty(residual_std, modes, mode_tol)
    start = time.perf_counter()
    config = Depth2DepthConfig(**settings)
    depth, system, block = _prepare(raw_depth, normals, boundary_weight, K, delete_mask, data_weight, config)
    factor = _block_factor(system, block) if block.any() else None
    result, _ = _solve(depth, system, block, config, start, factor, initial)
    if focus is not None:
        block, factor = _focused(block, focus), None
    return result.astype(np.float32), _posterior_std(system, block, residual_std, modes, mode_tol, factor)


def _focused(block: np.ndarray, focus: np.ndarray | None) -> np.ndarray:
    if focus is None:
        return block
    focus = np.asarray(focus, dtype=bool)
    if focus.shape != block.shape:
        raise ValueError(f"focus must be (H, W) like the depth {block.shape}, got {focus.shape}")
    return block & focus


def _check_uncertainty(residual_std: float, modes: int, mode_tol: float) -> None:
    if not residual_std > 0 or modes < 1 or not mode_tol >= 0:
        raise ValueError(
            f"posterior_std: residual_std must be > 0, modes >= 1 and mode_tol >= 0, got {residual_std}, "
            f"{modes}, {mode_tol}"
        )


def _posterior_std(
    system: _System, block: np.ndarray, residual_std: float, modes: int, mode_tol: float, factor=None
) -> np.ndarray:
    """:func:`posterior_std` on prepared inputs; ``factor``: the block's (:func:`_block_factor`) if made."""
    from scipy.sparse.linalg import LinearOperator, eigsh

    variance = np.zeros(block.shape)
    n = int(np.count_nonzero(block))
    if n == 0:
        return variance.astype(np.float32)
    matrix = system.matrix(block)
    if n <= 2 * modes + 1:  # too few pixels for Lanczos: the exact inverse
        variance[block] = np.diag(np.linalg.inv(matrix.toarray()))
    else:
        factor = _factorise(matrix) if factor is None else factor  # as _block_factor makes it
        inverse = LinearOperator(matrix.shape, matvec=factor.solve, dtype=np.float64)
        # ARPACK's own start is random: a seeded one gives the same frame the same answer
        start = np.random.default_rng(0).standard_normal(n)
        values, vectors = eigsh(matrix, k=modes, sigma=0.0, which="LM", OPinv=inverse, v0=start, tol=mode_tol)
        variance[block] = (vectors**2 / values).sum(axis=1)
    return (residual_std * np.sqrt(np.clip(variance, 0.0, None))).astype(np.float32)


@dataclass(frozen=True)
class SphereScene:
    """An analytic scene for tests and benchmarks: exact depth, normals and masks of spheres before a tilted plane."""

    depth: np.ndarray  # (H, W) float64 metres, exact
    normals: np.ndarray  # (3, H, W) float64, OpenCV frame, exact
    K: np.ndarray  # (3, 3)
    sphere_mask: np.ndarray  # (H, W) bool: pixels that see a sphere
    occlusion_boundary: np.ndarray  # (H, W) bool: both pixels of every pair across a depth jump


def sphere_scene(
    height: int,
    width: int,
    spheres: tuple[tuple[float, float, float, float], ...] = ((0.03, 0.01, 0.7, 0.09),),
    plane_normal: tuple[float, float, float] = (0.15, -0.45, -1.0),
    plane_point: tuple[float, float, float] = (0.0, 0.0, 1.0),
    focal: float | None = None,
    jump: float = 0.05,
) -> SphereScene:
    """Ray-cast spheres ``(x, y, z, radius)`` (metres, camera frame) in front of a plane, with a centred pinhole K.

    ``focal`` defaults to ``0.9 * width`` (a ~58 degree horizontal field of view, like an RGB-D sensor). A sphere
    whose centre lies within its radius of the plane makes a dome: its near rim meets the plane with continuous
    depth (a contact edge), its far rim occludes the plane (an occlusion boundary, depth jump > ``jump`` x depth).
    """
    f = 0.9 * width if focal is None else focal
    K = np.array([[f, 0.0, (width - 1) / 2.0], [0.0, f, (height - 1) / 2.0], [0.0, 0.0, 1.0]])
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    ray = np.stack([(u - K[0, 2]) / f, (v - K[1, 2]) / f, np.ones_like(u)])
    n_plane = np.asarray(plane_normal, dtype=np.float64)
    n_plane /= np.linalg.norm(n_plane)
    depth = np.full((height, width), float(n_plane @ np.asarray(plane_point))) / np.tensordot(
        n_plane, ray, axes=1
    )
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
    # Occlusion boundary: both pixels of every 4-neighbour pair whose depth jumps by more than ``jump`` (relative).
    boundary = np.zeros_like(sphere_mask)
    jump_e = np.abs(np.diff(depth, axis=1)) > jump * np.minimum(depth[:, 1:], depth[:, :-1])
    jump_s = np.abs(np.diff(depth, axis=0)) > jump * np.minimum(depth[1:, :], depth[:-1, :])
    boundary[:, :-1] |= jump_e
    boundary[:, 1:] |= jump_e
    boundary[:-1, :] |= jump_s
    boundary[1:, :] |= jump_s
    return SphereScene(
        depth=depth, normals=normals, K=K, sphere_mask=sphere_mask, occlusion_boundary=boundary
    )
