"""LPIPS (Zhang et al. 2018, v0.1, AlexNet) from locally stored weights, in plain torch; never downloads.

Two files are needed in the folder named by ``$CIPHER_LPIPS_WEIGHTS`` (default ``~/.cache/cipher/lpips``):
``alexnet-owt-7be5be79.pth``, torchvision's ImageNet AlexNet checkpoint (keys ``features.{0,3,6,8,10}.weight``
and ``.bias``), and ``alex.pth``, the LPIPS v0.1 linear weights shipped with the ``lpips`` package
(``lpips/weights/v0.1/alex.pth``, keys ``lin{0..4}.model.1.weight`` of shape (1, C, 1, 1)). Without them
``lpips`` returns None and ``lpips_available`` says what is missing: there is no substitute.

Method: images in [0, 1] -> [-1, 1] -> (x - shift) / scale; AlexNet's five ReLU outputs (conv 11x11/4 pad 2, 64;
max-pool 3/2; conv 5x5 pad 2, 192; max-pool 3/2; conv 3x3 pad 1, 384; 256; 256); each feature normalised to unit
length over its channels; squared difference of the two images' features, weighted per channel by the linear
layer, averaged over the pixels, summed over the five layers.
"""
from __future__ import annotations

import functools
import os
from pathlib import Path

import numpy as np

from ..base.errors import InputError

ALEXNET_FILE = "alexnet-owt-7be5be79.pth"
LINEAR_FILE = "alex.pth"
SOURCES = {ALEXNET_FILE: "torchvision's ImageNet AlexNet checkpoint",
           LINEAR_FILE: "the LPIPS v0.1 linear weights, weights/v0.1/alex.pth in the lpips package"}
SHIFT = (-0.030, -0.088, -0.188)
SCALE = (0.458, 0.448, 0.450)
CONVS = ((0, 64, 3, 11, 4, 2), (3, 192, 64, 5, 1, 2), (6, 384, 192, 3, 1, 1), (8, 256, 384, 3, 1, 1),
         (10, 256, 256, 3, 1, 1))
"""(torchvision index, out channels, in channels, kernel, stride, padding) of AlexNet's five convolutions."""
MIN_SIZE = 31
"""Smallest image side (pixels) that survives AlexNet's two max-pools."""


def weights_dir() -> Path:
    """The folder searched for the weights: ``$CIPHER_LPIPS_WEIGHTS`` or ``~/.cache/cipher/lpips``."""
    return Path(os.environ.get("CIPHER_LPIPS_WEIGHTS", "~/.cache/cipher/lpips")).expanduser()


def lpips_available() -> tuple[bool, str]:
    """(True, '') when torch and both weight files are there, else (False, what is missing and where it goes)."""
    try:
        import torch  # noqa: F401
    except ImportError:
        return False, "LPIPS needs torch, which is not installed"
    folder = weights_dir()
    missing = [f for f in (ALEXNET_FILE, LINEAR_FILE) if not (folder / f).is_file()]
    if missing:
        return False, (f"LPIPS weights missing: {'; '.join(f'{f} ({SOURCES[f]})' for f in missing)}. Put them "
                       f"into {folder}, or set CIPHER_LPIPS_WEIGHTS to the folder that holds them")
    return True, ""


def lpips(img: np.ndarray, ref: np.ndarray) -> float | None:
    """LPIPS distance (0 for equal images, larger is more different) between float (H, W, 3) images in [0, 1],
    H, W >= 31; None when the weights are not available (see ``lpips_available``). ``InputError`` when a
    weight file lacks a key or has the wrong shapes."""
    a, b = np.asarray(img), np.asarray(ref)
    if a.shape != b.shape or a.ndim != 3 or a.shape[2] != 3 or min(a.shape[:2]) < MIN_SIZE:
        raise InputError(f"lpips needs two (H, W, 3) images of one shape, H, W >= {MIN_SIZE}; got {a.shape} and "
                         f"{b.shape}")
    if not (np.isfinite(a).all() and np.isfinite(b).all()):
        raise InputError("lpips: the images hold non-finite values")
    if not lpips_available()[0]:
        return None
    import torch
    alexnet, linear = weights_dir() / ALEXNET_FILE, weights_dir() / LINEAR_FILE
    convs, lins = _load(str(alexnet), str(linear), alexnet.stat().st_mtime_ns, linear.stat().st_mtime_ns)
    x = torch.from_numpy(np.stack([a, b]).astype(np.float32)).permute(0, 3, 1, 2)
    x = (2 * x - 1 - torch.tensor(SHIFT).view(1, 3, 1, 1)) / torch.tensor(SCALE).view(1, 3, 1, 1)
    total = 0.0
    with torch.no_grad():
        for i, ((w, bias, stride, pad), lin) in enumerate(zip(convs, lins)):
            if i in (1, 2):
                x = torch.nn.functional.max_pool2d(x, 3, 2)
            x = torch.relu(torch.nn.functional.conv2d(x, w, bias, stride, pad))
            f = x / (torch.sqrt(torch.sum(x * x, dim=1, keepdim=True)) + 1e-10)
            total += float(torch.nn.functional.conv2d((f[0:1] - f[1:2]) ** 2, lin).mean())
    return total


@functools.lru_cache(maxsize=2)
def _load(alexnet_path: str, linear_path: str, *mtimes: int):
    """The two checkpoints -> ([(weight, bias, stride, padding)] * 5, [linear weight (1, C, 1, 1)] * 5); the
    files' modification times are part of the cache key."""
    import torch
    tensors = {}
    for path in (alexnet_path, linear_path):
        try:
            tensors[path] = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as e:  # torch raises many types for a corrupt or foreign file
            raise InputError(f"{path}: cannot read the checkpoint ({e})") from None
        if not isinstance(tensors[path], dict):
            raise InputError(f"{path}: not a state dict")
    convs, lins = [], []
    for k, (idx, c_out, c_in, size, stride, pad) in enumerate(CONVS):
        w = _tensor(tensors[alexnet_path], alexnet_path, f"features.{idx}.weight", (c_out, c_in, size, size))
        b = _tensor(tensors[alexnet_path], alexnet_path, f"features.{idx}.bias", (c_out,))
        convs.append((w, b, stride, pad))
        lins.append(_tensor(tensors[linear_path], linear_path, f"lin{k}.model.1.weight", (1, c_out, 1, 1)))
    return convs, lins


def _tensor(state: dict, path: str, key: str, shape: tuple):
    if key not in state:
        raise InputError(f"{path}: key {key} missing (is this the right checkpoint?)")
    t = state[key]
    if tuple(t.shape) != shape:
        raise InputError(f"{path}: {key} has shape {tuple(t.shape)}, expected {shape}")
    return t.float()
