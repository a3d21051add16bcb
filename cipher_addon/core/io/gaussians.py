"""3D Gaussians as CIPHER holds them in memory (numpy; the renderer converts to torch).

Conventions (converted to and from the 3DGS PLY layout only in ``gaussians_ply``):
- ``means`` (N, 3) float32, world coordinates in metres (see ``conventions``).
- ``scales`` (N, 3) float32, standard deviations along the Gaussian's local axes, metres (linear, not log).
- ``rotations`` (N, 4) float32, unit quaternions (w, x, y, z) rotating local axes into the world.
- ``opacities`` (N,) float32 in [0, 1] (not logits).
- ``sh`` (N, K, 3) float32 spherical-harmonic colour coefficients, K = (degree + 1)^2, ``sh[:, 0]`` the DC term;
  colour = 0.5 + SH_C0 * sh[:, 0] for degree 0.
- ``features`` (N, F) float32 per-Gaussian feature vectors (semantics), or None.
- ``extra``: any other per-Gaussian fields read from a file, kept as they were ({name: (N,) array}).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

SH_C0 = 0.28209479177387814
"""Degree-0 real spherical harmonic: colour = 0.5 + SH_C0 * f_dc."""


@dataclass
class Gaussians:
    means: np.ndarray
    scales: np.ndarray
    rotations: np.ndarray
    opacities: np.ndarray
    sh: np.ndarray
    features: np.ndarray | None = None
    extra: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.means)

    @property
    def sh_degree(self) -> int:
        return int(round(np.sqrt(self.sh.shape[1]))) - 1

    @property
    def colours(self) -> np.ndarray:
        """(N, 3) base colour in [0, 1] from the DC term."""
        return np.clip(0.5 + SH_C0 * self.sh[:, 0], 0.0, 1.0)

    def validate(self) -> None:
        """Check shapes and value ranges; raise ValueError naming the field."""
        n = len(self.means)
        expect = {"means": (n, 3), "scales": (n, 3), "rotations": (n, 4), "opacities": (n,)}
        for name, shape in expect.items():
            if getattr(self, name).shape != shape:
                raise ValueError(f"gaussians.{name} must have shape {shape}, got {getattr(self, name).shape}")
        if self.sh.ndim != 3 or self.sh.shape[0] != n or self.sh.shape[2] != 3 or \
                (self.sh_degree + 1) ** 2 != self.sh.shape[1]:
            raise ValueError(f"gaussians.sh must have shape (N, (d+1)^2, 3), got {self.sh.shape}")
        if self.features is not None and (self.features.ndim != 2 or len(self.features) != n):
            raise ValueError(f"gaussians.features must have shape (N, F), got {self.features.shape}")


def quaternions_from_matrices(M: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotation matrices -> (N, 4) unit quaternions (w, x, y, z), w >= 0."""
    M = np.asarray(M, np.float64)
    tr = np.trace(M, axis1=1, axis2=2)
    diag = np.diagonal(M, axis1=1, axis2=2)
    # Four candidates, the quaternion scaled by 4 times one of its components; the largest is used for stability.
    # They share the matrix's off-diagonal sums and differences: each row picks from ten (N,) arrays.
    d21, d02, d10 = M[:, 2, 1] - M[:, 1, 2], M[:, 0, 2] - M[:, 2, 0], M[:, 1, 0] - M[:, 0, 1]
    s01, s02, s12 = M[:, 0, 1] + M[:, 1, 0], M[:, 0, 2] + M[:, 2, 0], M[:, 1, 2] + M[:, 2, 1]
    e = [1 + tr, 1 + 2 * diag[:, 0] - tr, 1 + 2 * diag[:, 1] - tr, 1 + 2 * diag[:, 2] - tr]
    candidates = [[e[0], d21, d02, d10], [d21, e[1], s01, s02], [d02, s01, e[2], s12], [d10, s02, s12, e[3]]]
    pick = np.argmax(np.stack([tr, diag[:, 0], diag[:, 1], diag[:, 2]], -1), axis=1)
    q = np.stack([np.choose(pick, [c[j] for c in candidates]) for j in range(4)], -1)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return (q * np.where(q[:, :1] < 0, -1.0, 1.0)).astype(np.float32)
