"""What a training runs: ``TrainConfig`` and the ``--quick`` smoke test's settings."""
from __future__ import annotations

from dataclasses import dataclass

from ...cipher_addon.core.base.errors import ConfigError


@dataclass
class TrainConfig:
    scenes: int = 64
    """training scenes (seeds 10000 ...; one in four rendered by Cycles)"""
    frames: int = 8
    """frames per training scene"""
    crawler_scenes: int = 0
    """CCTV crawler runs trained on as well (seeds 60000+: ``inspection`` path, ``cctv`` camera, wider joints and
    more debris; 0 = none, as the shipped weights were trained)"""
    crawler_frames: int = 12
    """frames taken from each crawler run, evenly spaced"""
    joint_scenes: int = 0
    """scenes of the training recipe with wide, varied joints trained on as well (seeds 70000+: joints 5-15 cm wide,
    0.5-3 cm deep, 1-2.5 m apart, as real joints are; ``frames`` each; 0 = none, as the shipped weights were
    trained)"""
    joint_tone: float = 0.0
    """share of the training samples whose joint pixels get a brightness of their own (x 0.4-2.5: the darker or
    lighter band of a real joint; 0 = none, as the shipped weights were trained)"""
    debris_tone: float = 0.0
    """share of the training samples whose debris get a brightness and tint of their own (x 0.4-3, tint +-25 %:
    real obstacles are white stones and yellow-orange lumps; 0 = none, as the shipped weights were trained)"""
    appearance: float = 0.0
    """share of the training samples given the wide appearance randomisation for real footage (``step.augment``:
    zoom, pipe colours, class colours, off-centre lamp, exposure clipping, chroma bleed, JPEG; 0 = none, as the
    shipped weights were trained)"""
    init: str | None = None
    """weights (``segmenter.pt``) to start from instead of a random initialisation"""
    epochs: int = 48
    """passes over the training frames"""
    minutes: float | None = None
    """stop training after this many minutes (the schedule is not shortened: the card says it stopped early)"""
    seed: int = 0
    """seed of the weights' initialisation, the data order and the augmentations"""
    resolution: str = "256x144"
    """WxH of the generated frames"""
    batch: int = 8
    """training samples per step"""
    lr: float = 3e-3
    """peak learning rate of AdamW's one-cycle schedule"""
    weight_decay: float = 1e-4
    """AdamW's weight decay"""
    crop_width: int = 128
    """training crops: this many columns (full height); 0 = whole frames"""
    weight_power: float = 0.5
    """cross-entropy class weights: pixel frequency to the power -weight_power (0 = unweighted)"""
    jaccard: float = 0.5
    """weight of the soft-Jaccard (IoU) term added to the cross-entropy (0 = cross-entropy only)"""
    val_scenes: int = 16
    """validation scenes of the training recipe (seeds 50000+) on which the per-class logit offsets are
    calibrated (0 = no calibration)"""
    val_frames: int = 4
    """frames per validation scene"""
    val_crawler_scenes: int = 0
    """CCTV crawler runs (seeds 80000+, the crawler recipe, ``crawler_frames`` each) added to the validation scenes
    of the calibration (0 = none, as the shipped weights were calibrated)"""
    heldout_scenes: int = 6
    """held-out Workbench scenes (seeds 20000+) the scores are measured on"""
    heldout_frames: int = 5
    """frames per held-out Workbench scene"""
    cycles_scenes: int = 4
    """held-out scenes path traced by Cycles (seeds 30000+: the render-engine gap)"""
    cycles_frames: int = 4
    """frames per held-out Cycles scene"""
    defect_scenes: int = 16
    """reconstructed held-out scenes for the 3D defect scores (0 = none)"""
    threads: int = 1
    """torch threads (on a shared machine one thread is several times faster than two fighting for cores)"""
    quick: bool = False
    """tiny everything (a smoke test of the whole command)"""

    def validate(self) -> None:
        for name in ("scenes", "frames", "epochs", "batch"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{name} must be at least 1, got {getattr(self, name)}")
        if self.scenes > 10000:
            raise ConfigError("at most 10000 training scenes (the seed range 10000-19999)")
        if self.threads < 1:
            raise ConfigError(f"threads must be at least 1, got {self.threads}")
        if self.minutes is not None and self.minutes <= 0:
            raise ConfigError(f"minutes must be positive, got {self.minutes}")
        for name in ("weight_power", "jaccard", "val_scenes", "crawler_scenes", "crawler_frames",
                     "appearance", "joint_scenes", "joint_tone", "debris_tone", "val_crawler_scenes"):
            if getattr(self, name) < 0:
                raise ConfigError(f"{name} must not be negative, got {getattr(self, name)}")
        for name in ("appearance", "joint_tone", "debris_tone"):
            if getattr(self, name) > 1:
                raise ConfigError(f"{name} is a share of the samples, at most 1, got {getattr(self, name)}")
        if not self.lr > 0:
            raise ConfigError(f"lr must be positive, got {self.lr}")


QUICK = dict(scenes=2, frames=3, epochs=2, resolution="128x72", crop_width=0, heldout_scenes=1, heldout_frames=2,
             cycles_scenes=0, defect_scenes=0, val_scenes=1, val_frames=2, batch=4)


def quick_config(**overrides) -> TrainConfig:
    return TrainConfig(**{**QUICK, "quick": True, **overrides})
