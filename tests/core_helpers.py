"""Helpers that need nothing but the core (no bpy, no generator), shared by tests/core and tests/generated."""
import sys
from pathlib import Path

CIPHER = str(Path(sys.executable).parent / "cipher")
"""The `cipher` command of this environment."""


def given(K) -> tuple[float, float, float, float]:
    """A 3x3 camera matrix as the (fx, fy, cx, cy) that ``ReconstructConfig.intrinsics`` and --intrinsics take."""
    return (K[0, 0], K[1, 1], K[0, 2], K[1, 2])
