"""One training step: class weights, augmentation, batching, the loss (weighted cross-entropy plus a
soft-Jaccard term) and the optimiser's step."""
from __future__ import annotations

import numpy as np

from ...cipher_addon.core.base.labels import CLASS_NAMES, NUM_CLASSES


def class_weights(labels: np.ndarray, n: int = NUM_CLASSES, power: float = 0.5) -> np.ndarray:
    """(n,) float32 loss weight per class: pixel frequency ** -power, normalised so the mean weight over the
    pixels is 1, clipped to [0.05, 30]; 1 for classes absent from ``labels``."""
    counts = np.bincount(labels.ravel(), minlength=n)[:n].astype(np.float64)
    freq = counts / counts.sum()
    w = np.where(freq > 0, np.maximum(freq, 1e-12) ** -power, 0.0)
    w /= (freq * w).sum()
    return np.where(freq > 0, np.clip(w, 0.05, 30.0), 1.0).astype(np.float32)


WALL_TINTS = np.array([[1.35, 0.95, 0.6], [1.2, 0.95, 0.75], [1.0, 1.0, 1.0], [0.95, 1.0, 1.05],
                       [0.8, 1.1, 0.8], [1.15, 1.1, 0.95]], np.float32)
"""Per-channel gains (sRGB) that turn the generator's grey walls into the colours of real pipes: orange clay,
brown concrete, grey, blue-grey steel, green liner, cream PVC."""
WALL, BACKGROUND = 1, 0


def recolour(x: np.ndarray, label: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Wide appearance randomisation by class: (H, W, 3) float32 sRGB in [0, 1] and (H, W) labels -> the frame
    tinted as a real pipe (``WALL_TINTS``, jittered, x 0.67-1.5: the wall, its joints, stains and dents, and what
    lies beyond), then in 0.7 each other surface class given its own brightness (x 0.4-3, so debris may come out
    white or near black) and tint instead, so that no class is known by the generator's fixed albedo."""
    gains = np.ones((256, 3), np.float32)
    wall = WALL_TINTS[rng.integers(len(WALL_TINTS))] * rng.uniform(0.9, 1.1, 3) * np.exp(rng.uniform(-0.4, 0.4))
    gains[:9] = wall
    for c in range(9):
        if c not in (BACKGROUND, WALL) and rng.random() < 0.7:
            gains[c] = np.exp(rng.uniform(np.log(0.4), np.log(3.0))) * rng.uniform(0.75, 1.25, 3)
    return x * gains[label]


TONES = {"joint": (2.5, 0.1), "debris": (3.0, 0.25)}
"""Per class: the largest brightness gain of ``tone_class`` (the smallest is 0.4) and the per-channel tint (+-):
a joint's darker or lighter band; debris from near black to white stones and yellow-orange lumps."""


def tone_class(x: np.ndarray, label: np.ndarray, name: str, rng: np.random.Generator) -> np.ndarray:
    """(H, W, 3) float32 sRGB and (H, W) labels -> the pixels of class ``name`` (a key of ``TONES``) x one gain,
    log-uniform from 0.4 to the class's largest, tinted per channel; every other pixel unchanged."""
    most, tint = TONES[name]
    gain = np.exp(rng.uniform(np.log(0.4), np.log(most))) * rng.uniform(1 - tint, 1 + tint, 3).astype(np.float32)
    return np.where((label == CLASS_NAMES.index(name))[..., None], x * gain, x).astype(np.float32)


def _lamp_field(h: int, w: int, rng: np.random.Generator) -> np.ndarray:
    """(H, W, 1) float32 smooth gain of an off-centre lamp: 0.4-1 at the far side, up to 1.2-2.5 at its hotspot."""
    cy, cx = rng.uniform(0.2, 1.0) * h, rng.uniform(0, 1) * w
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    r2 = ((yy - cy) ** 2 + (xx - cx) ** 2) / (rng.uniform(0.3, 0.8) * max(h, w)) ** 2
    lo, hi = rng.uniform(0.4, 1.0), rng.uniform(1.2, 2.5)
    return (lo + (hi - lo) * np.exp(-r2))[..., None].astype(np.float32)


def _cctv_look(x: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Composite video and compression: (H, W, 3) float32 in [0, 1] -> chroma blurred (sigma 1-3 px) in half the
    samples, then JPEG-compressed at quality 15-70 in half."""
    import cv2

    if rng.random() < 0.5:
        ycc = cv2.cvtColor(x, cv2.COLOR_RGB2YCrCb)
        s = rng.uniform(1.0, 3.0)
        ycc[..., 1:] = cv2.GaussianBlur(np.ascontiguousarray(ycc[..., 1:]), (0, 0), s)
        x = cv2.cvtColor(ycc, cv2.COLOR_YCrCb2RGB)
    if rng.random() < 0.5:
        u8 = (np.clip(x, 0, 1) * 255).round().astype(np.uint8)
        ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(u8[..., ::-1]),
                               [cv2.IMWRITE_JPEG_QUALITY, int(rng.integers(15, 71))])
        x = cv2.imdecode(buf, cv2.IMREAD_COLOR)[..., ::-1].astype(np.float32) / 255.0
    return x


def _zoom(image: np.ndarray, label: np.ndarray, rng: np.random.Generator, most: float):
    """Enlarge by 1-``most`` (image bilinear, labels nearest) and crop back to the size at a random place: the same
    culvert seen at a higher resolution (real footage comes at 320x240 to 1080p)."""
    import cv2

    h, w = label.shape
    z = rng.uniform(1.0, most)
    big_w, big_h = int(round(w * z)), int(round(h * z))
    image = cv2.resize(image, (big_w, big_h), interpolation=cv2.INTER_LINEAR)
    label = cv2.resize(label, (big_w, big_h), interpolation=cv2.INTER_NEAREST)
    y0, x0 = int(rng.integers(0, big_h - h + 1)), int(rng.integers(0, big_w - w + 1))
    return image[y0:y0 + h, x0:x0 + w], label[y0:y0 + h, x0:x0 + w]


def augment(image: np.ndarray, label: np.ndarray, rng: np.random.Generator, crop_width: int = 0,
            appearance: float = 0.0, joint_tone: float = 0.0, debris_tone: float = 0.0):
    """One training sample: (H, W, 3) uint8 and (H, W) labels (``scenes.IGNORE`` ignored) -> (H, W', 3) float32 in
    [0, 1] and (H, W') int64 (-100 where ignored). ``appearance``: the share of samples given the wide randomisation
    for real footage as well (zoom up to 2x in half the samples, ``recolour`` in 0.8, an off-centre lamp in half, exposure up to 2.5x with
    clipping (x 0.6-1.8), ``_cctv_look``). ``joint_tone``, ``debris_tone``: the shares of samples whose joints,
    whose debris get a brightness and tint of their own (``tone_class``)."""
    import cv2

    from .scenes import IGNORE

    appearance = bool(appearance) and rng.random() < appearance
    if appearance and rng.random() < 0.5:
        image, label = _zoom(image, label, rng, 2.0)
    h, w = label.shape
    if crop_width and crop_width < w:
        x0 = int(rng.integers(0, w - crop_width + 1))
        image, label = image[:, x0:x0 + crop_width], label[:, x0:x0 + crop_width]
    x = image.astype(np.float32) / 255.0
    if rng.random() < 0.5:
        x, label = x[:, ::-1], label[:, ::-1]
    if appearance and rng.random() < 0.8:
        x = recolour(x, label, rng)
    for name, share in (("joint", joint_tone), ("debris", debris_tone)):
        if share and rng.random() < share:
            x = tone_class(x, label, name, rng)
    if appearance and rng.random() < 0.5:
        x = x * _lamp_field(*label.shape, rng)
    x = np.clip(x, 0, 1) ** rng.uniform(0.7, 1.4)
    x = x * (rng.uniform(0.6, 1.8) if appearance else rng.uniform(0.6, 1.5)) * rng.uniform(0.92, 1.08, 3)
    if appearance:
        x = np.clip(x, 0, 1)        # the exposure clips, as a sensor does
    x = x.astype(np.float32)
    if rng.random() < 0.2:
        x = cv2.GaussianBlur(np.ascontiguousarray(x), (0, 0), rng.uniform(0.4, 1.0))
    if appearance:
        x = _cctv_look(np.ascontiguousarray(x), rng)
    x = x + rng.normal(0, rng.uniform(0, 0.03), x.shape).astype(np.float32)
    y = np.ascontiguousarray(label).astype(np.int64)
    y[y == IGNORE] = -100
    return np.clip(x, 0, 1).astype(np.float32), y


def batch_tensors(images, labels):
    """Lists of augmented samples -> ((B, 3, H', W') normalised input, (B, H', W') labels), padded to 16."""
    import torch

    from ...cipher_addon.core.semantics.segmenter import to_input
    x, (h, w) = to_input(np.stack(images))
    y = torch.from_numpy(np.stack(labels))
    ph, pw = x.shape[2] - h, x.shape[3] - w
    if ph or pw:
        y = torch.nn.functional.pad(y, (0, pw, 0, ph), value=-100)     # padding is ignored by the loss
    return x, y


def soft_jaccard_loss(logits, y):
    """1 - mean soft IoU over the classes present in the batch's truth: (B, C, H, W) logits, (B, H, W) labels
    (-100 ignored) -> scalar tensor. Soft IoU of class c: sum(p_c t_c) / sum(p_c + t_c - p_c t_c) with p the
    softmax and t the one-hot truth, so the loss falls as the IoU that is scored rises."""
    import torch

    valid = (y >= 0).unsqueeze(1)
    p = torch.softmax(logits, 1) * valid
    t = torch.nn.functional.one_hot(y.clamp(min=0), logits.shape[1]).permute(0, 3, 1, 2) * valid
    inter = (p * t).sum((0, 2, 3))
    union = (p + t).sum((0, 2, 3)) - inter
    present = t.sum((0, 2, 3)) > 0
    return 1 - (inter[present] / union[present].clamp(min=1e-6)).mean()


def train_step(model, optimiser, x, y, weights, jaccard: float = 0.0) -> float:
    """One optimisation step on a batch -> the loss (weighted cross-entropy + jaccard * soft-Jaccard loss)."""
    import torch

    model.train()
    optimiser.zero_grad()
    logits, _ = model(x)
    loss = torch.nn.functional.cross_entropy(logits, y, weight=weights, ignore_index=-100)
    if jaccard:
        loss = loss + jaccard * soft_jaccard_loss(logits, y)
    loss.backward()
    optimiser.step()
    return float(loss.detach())
