"""Optional packages: torch (the renderer, the refinement, the segmenter) is not bundled with the Blender extension;
what needs it says so instead of failing."""
from __future__ import annotations

import importlib.util
import sys
from contextlib import contextmanager

TORCH_INSTALL = "{python} -m pip install torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu"


def torch_available() -> bool:
    return importlib.util.find_spec("torch") is not None


def torch_hint() -> str:
    """The command that installs torch into this Python."""
    return TORCH_INSTALL.format(python=sys.executable)


@contextmanager
def torch_single_threaded():
    """torch single-threaded within (its thread count restored after; nothing changes when it is 1 already, so
    threads started inside may use it too). Code that deals its own work to Python threads runs in it: torch's
    OpenMP threads wait for each other by spinning, which on a loaded machine costs more than they gain."""
    import torch

    before = torch.get_num_threads()
    if before > 1:
        torch.set_num_threads(1)
    try:
        yield
    finally:
        if before > 1:
            torch.set_num_threads(before)
