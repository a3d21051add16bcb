"""Older code in the same process as this checkout's, for benchmarks that time old against new (issue 19).

``import_tree(path, "cipher_addon.core.splats.reconstruct")`` imports that module of another checkout (a
``git worktree add /tmp/old HEAD~3``, say) as ``cipher_against.cipher_addon.core...``: a symlink named
``cipher_against`` to the checkout, in a temporary folder put on ``sys.path``. The core's modules import each
other relatively, so the old tree's modules use each other, never this checkout's."""
from __future__ import annotations

import atexit
import importlib
import shutil
import sys
import tempfile
from pathlib import Path

PACKAGE = "cipher_against"


def import_tree(path: Path, module: str):
    """The module ``module`` (dotted, below the package root) of the checkout at ``path``."""
    path = Path(path).resolve()
    if not (path / "cipher_addon" / "core").is_dir():
        raise SystemExit(f"--against {path}: not a CIPHER checkout (no cipher_addon/core)")
    if PACKAGE not in sys.modules:
        folder = Path(tempfile.mkdtemp(prefix="cipher_against_"))
        atexit.register(shutil.rmtree, folder, True)
        (folder / PACKAGE).symlink_to(path, target_is_directory=True)
        sys.path.insert(0, str(folder))
    elif Path(sys.modules[PACKAGE].__path__[0]).resolve() != path:
        raise SystemExit(f"another checkout is already imported as {PACKAGE}")
    return importlib.import_module(f"{PACKAGE}.{module}")
