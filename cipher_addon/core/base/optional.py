"""Optional packages: torch (the renderer, the refinement, the segmenter) is not bundled with the Blender extension;
what needs it says so instead of failing."""
from __future__ import annotations

import importlib.util
import sys

TORCH_INSTALL = "{python} -m pip install torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu"


def torch_available() -> bool:
    return importlib.util.find_spec("torch") is not None


def torch_hint() -> str:
    """The command that installs torch into this Python."""
    return TORCH_INSTALL.format(python=sys.executable)
