"""One model from the chain: every pair's Gaussians carried into the map by its similarity, and where pairs
overlap, each small cube of space keeping the Gaussians of the pair that verified it best."""
from __future__ import annotations

import numpy as np

from ..geometry.align import Sim3
from ..io.gaussians import Gaussians, quaternions_from_matrices
from ..splats.reconstruct import Reconstruction


def _quaternion_product(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(4,) a times (N, 4) b, unit quaternions (w, x, y, z) -> (N, 4)."""
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b.T
    return np.stack([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2], 1)


def moved(g: Gaussians, sim3: Sim3) -> Gaussians:
    """The Gaussians ``g`` carried by ``sim3``: means mapped, scales times its scale, rotations turned by R."""
    q = quaternions_from_matrices(sim3.R[None])[0].astype(np.float64)
    return Gaussians(means=sim3.apply(g.means).astype(np.float32), scales=(g.scales * sim3.scale).astype(np.float32),
                     rotations=_quaternion_product(q, g.rotations.astype(np.float64)).astype(np.float32),
                     opacities=g.opacities, sh=g.sh, features=g.features)


def confidence(rec: Reconstruction) -> np.ndarray:
    """(N,) the confidence of the pixel each of the reconstruction's Gaussians came from (0: completed)."""
    view, pixel = rec.origins
    return rec.confidence[view, pixel[:, 1], pixel[:, 0]]


def fuse(parts: list[tuple[Gaussians, np.ndarray]], voxel: float) -> tuple[Gaussians, dict]:
    """One set of Gaussians from every pair's ((N_k) Gaussians in the map, (N_k,) confidence): space is cut into
    cubes of edge ``voxel`` (map units) and a cube that several pairs fill keeps the Gaussians of the pair whose
    Gaussians there have the highest mean confidence (the earlier pair on ties); a pair's own Gaussians are never
    thinned -> (the fused Gaussians, {"before", "after", "voxel"})."""
    means = np.concatenate([g.means for g, _ in parts])
    conf = np.concatenate([c for _, c in parts]).astype(np.float64)
    pair = np.repeat(np.arange(len(parts)), [len(g) for g, _ in parts])
    cell = np.floor(means / voxel).astype(np.int64)
    cell -= cell.min(axis=0)
    span = cell.max(axis=0) + 1
    _, cube = np.unique((cell[:, 0] * span[1] + cell[:, 1]) * span[2] + cell[:, 2], return_inverse=True)
    cube = cube.ravel()
    groups, group = np.unique(cube * len(parts) + pair, return_inverse=True)
    group = group.ravel()
    mean_conf = np.bincount(group, conf) / np.bincount(group)
    group_cube, group_pair = groups // len(parts), groups % len(parts)
    best = np.lexsort((group_pair, -mean_conf, group_cube))              # per cube: best confidence, then earliest
    first = np.ones(len(best), bool)
    first[1:] = group_cube[best][1:] != group_cube[best][:-1]
    chosen = np.zeros(len(groups), bool)
    chosen[best[first]] = True
    keep = chosen[group]
    cat = lambda name: np.concatenate([getattr(g, name) for g, _ in parts])[keep]  # noqa: E731
    features = None if any(g.features is None for g, _ in parts) else cat("features")
    fused = Gaussians(means=means[keep], scales=cat("scales"), rotations=cat("rotations"),
                      opacities=cat("opacities"), sh=cat("sh"), features=features)
    return fused, {"before": int(len(means)), "after": int(keep.sum()), "voxel": float(voxel)}
