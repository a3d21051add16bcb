"""One training step: class weights, augmentation, batching, the loss (weighted cross-entropy plus a
soft-Jaccard term) and the optimiser's step."""
from __future__ import annotations

import numpy as np

from ...cipher_addon.core.base.labels import NUM_CLASSES


def class_weights(labels: np.ndarray, n: int = NUM_CLASSES, power: float = 0.5) -> np.ndarray:
    """(n,) float32 loss weight per class: pixel frequency ** -power, normalised so the mean weight over the
    pixels is 1, clipped to [0.05, 30]; 1 for classes absent from ``labels``."""
    counts = np.bincount(labels.ravel(), minlength=n)[:n].astype(np.float64)
    freq = counts / counts.sum()
    w = np.where(freq > 0, np.maximum(freq, 1e-12) ** -power, 0.0)
    w /= (freq * w).sum()
    return np.where(freq > 0, np.clip(w, 0.05, 30.0), 1.0).astype(np.float32)


def augment(image: np.ndarray, label: np.ndarray, rng: np.random.Generator, crop_width: int = 0):
    """One training sample: (H, W, 3) uint8 and (H, W) labels -> (H, W', 3) float32 in [0, 1] and (H, W') int64."""
    import cv2

    h, w = label.shape
    if crop_width and crop_width < w:
        x0 = int(rng.integers(0, w - crop_width + 1))
        image, label = image[:, x0:x0 + crop_width], label[:, x0:x0 + crop_width]
    x = image.astype(np.float32) / 255.0
    if rng.random() < 0.5:
        x, label = x[:, ::-1], label[:, ::-1]
    x = x ** rng.uniform(0.7, 1.4)
    x = x * rng.uniform(0.6, 1.5) * rng.uniform(0.92, 1.08, 3).astype(np.float32)
    if rng.random() < 0.2:
        x = cv2.GaussianBlur(np.ascontiguousarray(x), (0, 0), rng.uniform(0.4, 1.0))
    x = x + rng.normal(0, rng.uniform(0, 0.03), x.shape).astype(np.float32)
    return np.clip(x, 0, 1).astype(np.float32), np.ascontiguousarray(label).astype(np.int64)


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
