"""Per-pixel semantics of a culvert frame: a compact U-Net in plain torch, its shipped weights, and the contract
for a user's own segmentation command.

Labels are ``base.labels.CLASS_NAMES``, those of the generator's masks: 0 background (no surface), 1 wall,
2 joint, 3 corrosion, 4 pole, 5 sediment, 6 water, 7 deformation, 8 debris.

The network (``SegmenterNet``): five encoder levels (two 3x3 conv + batch norm + ReLU each, max-pooling between
them, widths ``WIDTHS``), a decoder that upsamples bilinearly and concatenates the skip connection, and a linear
1x1 projection of the last decoder layer to ``FEATURE_DIM`` features per pixel, from which a 1x1 convolution gives
the logits of the nine labels. The features are therefore exactly what the classifier reads: rendered or fused in
3D, the same head turns them into labels. Input: sRGB uint8 of any size; it is padded (edge-replicated) to a
multiple of 16 and the outputs are cropped back.

Shipped weights: ``assets/segmenter.pt`` (trained by ``cipher train-segmenter``; how, and its measured scores, in
``assets/segmenter.md``). The file is a plain dict readable with ``torch.load(weights_only=True)``:
``{"format": "cipher-segmenter-1", "arch": {"widths", "features", "classes"}, "class_names", "state_dict"}``.

External segmenter (``--segmenter "command {image} {out}"``): ``{image}`` is replaced by the path of an RGB image
(PNG) and ``{out}`` by the path of a file to write (in an empty temporary folder); the command must exit with 0
after writing ``{out}`` as an ``.npy`` array (H, W, 9) float32 (float64 accepted) of class probabilities in the
order above, H, W the image's size, every value finite and >= 0, each pixel's probabilities summing to 1 within
1e-3. Anything else raises ``SegmentationError`` saying what was wrong.
"""
from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np

from ..base.errors import CipherError, InputError
from ..base.external import run_external
from ..base.labels import CLASS_NAMES, NUM_CLASSES

WIDTHS = (16, 32, 48, 64, 96)
FEATURE_DIM = 8
FORMAT = "cipher-segmenter-1"
WEIGHTS_PATH = Path(__file__).resolve().parents[3] / "assets" / "segmenter.pt"
"""The shipped weights (inside the extension; read only)."""
MEAN, STD = 0.45, 0.25
"""Input normalisation of sRGB values in [0, 1]."""
SUM_TOLERANCE = 1e-3
"""How far a pixel's probabilities from an external segmenter may sum from 1."""


class SegmentationError(CipherError):
    """The segmenter cannot run, or an external segmenter broke the contract; the message says how."""


def _torch():
    try:
        import torch
    except ImportError:
        raise SegmentationError("the segmenter needs torch (pip install torch), which is not installed") from None
    return torch


def _build_net_class():
    torch = _torch()
    nn = torch.nn
    F = torch.nn.functional

    def block(cin, cout):
        return nn.Sequential(
            nn.Conv2d(cin, cout, 3, padding=1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True),
            nn.Conv2d(cout, cout, 3, padding=1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True))

    class SegmenterNet(nn.Module):
        """(B, 3, H, W) normalised RGB, H and W multiples of 16 -> ((B, classes, H, W) logits,
        (B, features, H, W) features)."""

        def __init__(self, widths=WIDTHS, features=FEATURE_DIM, classes=NUM_CLASSES):
            super().__init__()
            self.arch = {"widths": list(widths), "features": int(features), "classes": int(classes)}
            self.down = nn.ModuleList()
            cin = 3
            for w in widths:
                self.down.append(block(cin, w))
                cin = w
            self.up = nn.ModuleList(block(widths[k + 1] + widths[k], widths[k]) for k in range(len(widths) - 2, -1, -1))
            self.project = nn.Conv2d(widths[0], features, 1)
            self.head = nn.Conv2d(features, classes, 1)

        def forward(self, x):
            skips = []
            for k, layer in enumerate(self.down):
                x = layer(x if k == 0 else F.max_pool2d(x, 2))
                skips.append(x)
            x = skips.pop()
            for layer in self.up:
                skip = skips.pop()
                x = F.interpolate(x, size=skip.shape[-2:], mode="bilinear", align_corners=False)
                x = layer(torch.cat([x, skip], 1))
            feat = self.project(x)
            return self.head(feat), feat

    return SegmenterNet


_NET = None


def SegmenterNet(*args, **kwargs):
    """The network (a ``torch.nn.Module``; see the module docstring). torch is imported on first use."""
    global _NET
    if _NET is None:
        _NET = _build_net_class()
    return _NET(*args, **kwargs)


def parameter_count(model) -> int:
    return int(sum(p.numel() for p in model.parameters()))


def to_input(rgb: np.ndarray):
    """(H, W, 3) uint8 or (B, H, W, 3) uint8/float in [0, 1] -> (B, 3, H', W') float32 tensor, normalised and
    edge-padded to multiples of 16; also returns (H, W)."""
    torch = _torch()
    x = np.asarray(rgb)
    if x.ndim == 3:
        x = x[None]
    x = x.astype(np.float32) / 255.0 if x.dtype == np.uint8 else x.astype(np.float32)
    h, w = x.shape[1:3]
    t = torch.from_numpy(np.ascontiguousarray(x)).permute(0, 3, 1, 2)
    t = (t - MEAN) / STD
    ph, pw = (-h) % 16, (-w) % 16
    if ph or pw:
        t = torch.nn.functional.pad(t, (0, pw, 0, ph), mode="replicate")
    return t, (h, w)


def save_weights(model, path: str | Path) -> Path:
    """Write ``model``'s weights in the shipped format (atomically) -> the path."""
    import io

    from ..base import atomic
    torch = _torch()
    buf = io.BytesIO()
    state = {k: v.detach().cpu().clone() for k, v in model.state_dict().items()}
    torch.save({"format": FORMAT, "arch": dict(model.arch), "class_names": list(CLASS_NAMES), "state_dict": state},
               buf)
    return atomic.write_bytes(path, buf.getvalue())


def source_name(path: str | Path | None = None) -> str:
    """How the outputs name the segmenter ``load_segmenter(path)`` loads."""
    return f"shipped segmenter ({Path(path or WEIGHTS_PATH).name})"


def load_segmenter(path: str | Path | None = None):
    """The network with weights from ``path`` (default: the shipped ``assets/segmenter.pt``), in eval mode on the
    CPU. Raises ``SegmentationError`` when torch is missing or the file is absent or not segmenter weights."""
    torch = _torch()
    path = Path(path) if path is not None else WEIGHTS_PATH
    if not path.is_file():
        raise SegmentationError(f"no segmenter weights at {path} (train them with cipher train-segmenter)")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 - any unreadable file is one message
        raise SegmentationError(f"cannot read segmenter weights {path}: {e}") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise SegmentationError(f"{path} is not a CIPHER segmenter file (format {FORMAT})")
    if list(data.get("class_names", [])) != list(CLASS_NAMES):
        raise SegmentationError(f"{path} was trained for classes {data.get('class_names')}, not {list(CLASS_NAMES)}")
    arch = data["arch"]
    model = SegmenterNet(widths=tuple(arch["widths"]), features=arch["features"], classes=arch["classes"])
    try:
        model.load_state_dict(data["state_dict"])
    except RuntimeError as e:
        raise SegmentationError(f"{path}: the weights do not fit the network: {e}") from None
    return model.eval()


def segment(model, rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One frame -> (probs (H, W, 9) float32 summing to 1 per pixel, features (H, W, F) float32).

    ``rgb`` (H, W, 3) uint8 RGB, at least 16 pixels a side."""
    return segment_all(model, [rgb])[0]


def segment_all(model, images: list[np.ndarray]) -> list[tuple[np.ndarray, np.ndarray]]:
    """``segment`` of each frame, each in a thread of its own with torch single-threaded (its OpenMP threads spin
    while they wait for each other: the two frames of a run at 512x288 took 2.9 s with torch's 2 threads on this
    project's loaded 2-core machine, 0.85 s with 1); the results do not depend on the threads."""
    from concurrent.futures import ThreadPoolExecutor

    from ..base.optional import torch_single_threaded
    torch = _torch()
    for rgb in images:
        rgb = np.asarray(rgb)
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise InputError(f"segment needs an (H, W, 3) uint8 RGB image, got {rgb.shape} {rgb.dtype}")
        if min(rgb.shape[:2]) < 16:
            raise InputError(f"an image of {rgb.shape[1]}x{rgb.shape[0]} pixels is too small to segment")

    def infer(rgb):
        x, (h, w) = to_input(np.asarray(rgb))
        with torch.inference_mode():
            logits, feat = model(x)
        probs = torch.softmax(logits[0, :, :h, :w], 0).permute(1, 2, 0).numpy().astype(np.float32)
        features = feat[0, :, :h, :w].permute(1, 2, 0).numpy().astype(np.float32)
        return np.ascontiguousarray(probs), np.ascontiguousarray(features)

    was_training = model.training
    model.eval()
    try:
        with torch_single_threaded(), ThreadPoolExecutor(max(1, min(len(images), os.cpu_count() or 1))) as pool:
            return list(pool.map(infer, images))
    finally:
        model.train(was_training)


def labels_from_probs(probs: np.ndarray) -> np.ndarray:
    """(..., C) probabilities -> (...) uint8 argmax labels."""
    return np.argmax(probs, axis=-1).astype(np.uint8)


def check_probabilities(probs, shape: tuple[int, int], source: str = "the segmenter") -> np.ndarray:
    """Check an (H, W, 9) probability map against the contract -> float32 copy. ``SegmentationError`` names the
    first problem (type, shape, non-finite or negative values, sums away from 1)."""
    if not isinstance(probs, np.ndarray) or probs.dtype.kind != "f":
        raise SegmentationError(f"{source} must give a float32 array, got "
                                f"{getattr(probs, 'dtype', type(probs).__name__)}")
    h, w = shape
    if probs.shape != (h, w, NUM_CLASSES):
        raise SegmentationError(f"{source} gave an array of shape {probs.shape}; the contract needs "
                                f"(H, W, C) = ({h}, {w}, {NUM_CLASSES}): the image's size and one channel per "
                                f"class ({', '.join(CLASS_NAMES)})")
    if not np.isfinite(probs).all():
        raise SegmentationError(f"{source} gave non-finite probabilities (NaN or inf)")
    if probs.min() < -SUM_TOLERANCE:
        raise SegmentationError(f"{source} gave negative probabilities (down to {probs.min():.3g})")
    sums = probs.sum(axis=-1, dtype=np.float64)
    worst = float(np.abs(sums - 1).max())
    if worst > SUM_TOLERANCE:
        v, u = np.unravel_index(int(np.argmax(np.abs(sums - 1))), sums.shape)
        raise SegmentationError(f"{source}'s probabilities must sum to 1 per pixel (within {SUM_TOLERANCE:g}); at "
                                f"pixel (x={u}, y={v}) they sum to {sums[v, u]:.6g}")
    return np.clip(probs, 0, None).astype(np.float32)


def segment_with_command(command: str, image_path: str | Path) -> np.ndarray:
    """Run a user's segmentation command (the contract in the module docstring) on one image -> its checked
    probabilities (H, W, 9) float32. Raises ``SegmentationError``."""
    import cv2

    image_path = Path(image_path)
    image = cv2.imread(str(image_path), cv2.IMREAD_COLOR)
    if image is None:
        raise InputError(f"cannot read image {image_path}")
    with tempfile.TemporaryDirectory(prefix="cipher-segment-") as tmp:
        out = Path(tmp) / "probs.npy"
        run_external(command, {"image": str(image_path), "out": str(out)}, "the segmenter", SegmentationError)
        if not out.is_file():
            raise SegmentationError(f"the segmenter wrote nothing at {out} (the contract: an .npy (H, W, 9) float32 "
                                    "probability map)")
        try:
            probs = np.load(out, allow_pickle=False)
        except (OSError, ValueError) as e:
            raise SegmentationError(f"the segmenter's output is no .npy array: {e}") from None
    return check_probabilities(probs, image.shape[:2], "the segmenter")


# ------------------------------------------------------------------------------------------------ pictures
PALETTE = np.array([[0, 0, 0], [150, 150, 150], [255, 230, 0], [230, 80, 0], [230, 0, 230], [140, 90, 40],
                    [0, 120, 255], [0, 220, 80], [255, 255, 255]], np.uint8)
"""RGB colour of each class in overlays."""


def overlay(rgb: np.ndarray, labels: np.ndarray, alpha: float = 0.45) -> np.ndarray:
    """(H, W, 3) uint8 image with the (H, W) labels' colours blended over it (wall left uncoloured)."""
    colour = PALETTE[labels].astype(np.float32)
    a = np.where((labels == CLASS_NAMES.index("wall"))[..., None], 0.0, alpha)
    return (rgb.astype(np.float32) * (1 - a) + colour * a).round().astype(np.uint8)
