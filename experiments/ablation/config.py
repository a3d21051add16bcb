"""What the ablation runs: its configuration, the strategies compared and the scene recipe (the package
docstring)."""
from __future__ import annotations

from dataclasses import dataclass, field, replace

from ..colmap_peer import ColmapConfig
from ...cipher_addon.core.base.errors import ConfigError
from ...cipher_addon.core.splats.reconstruct import ReconstructConfig

STRATEGIES = ("random", "first-last", "q1-q3", "cipher")
"""Table order of the paper's Table 2 (ours last)."""
BASELINES = ("random", "first-last", "q1-q3")
LABELS = {"random": "Random Selection", "first-last": "First and Last", "q1-q3": "Q1 and Q3",
          "cipher": "Ours (informative pair)"}
SHAPES = ("circular", "box")
MATERIALS = ("concrete", "steel")
TRAJECTORIES = ("dolly", "pan", "tilt")
PATHS = ("inspection", "simple")
"""The scene recipes: ``inspection``, crawler runs (``--trajectory inspection``: drives, stops, head turns,
reverses) through circular and box culverts of concrete and corrugated steel, filmed by the ``cctv`` camera;
``simple``, the three simple paths (dolly, pan, tilt) through circular and box culverts (the secondary table)."""

QUICK = {"resolution": "160x90", "refine_steps": 0, "colmap_scenes": 1}
FULL = {"resolution": "256x144", "refine_steps": ReconstructConfig.refine_steps, "colmap_scenes": None}
RECIPE = {"inspection": {"scenes": 48, "frames": 300, "degrade": "cctv"},
          "simple": {"scenes": 12, "frames": 32, "degrade": "realistic"}}
QUICK_RECIPE = {"inspection": {"scenes": 4, "frames": 100}, "simple": {"scenes": 6, "frames": 24}}
"""Defaults of the fields left None: ``QUICK`` or ``FULL``, then the recipe's (``QUICK_RECIPE`` over ``RECIPE`` when
quick); ``colmap_scenes`` None means every scene."""


@dataclass
class AblationConfig:
    """What the ablation runs; None fields take their value from ``QUICK``/``FULL`` and the recipe (``resolved``)."""
    scenes: int | None = None
    """number of scenes (inspection 48, 4 quick; simple 12, 6 quick); scene k's shape, material or path, and seed
    follow from k"""
    quick: bool = False
    """small and fast: 160x90, fewer scenes and shorter videos, no refinement, COLMAP on the first scene only"""
    paths: str = "inspection"
    """scene recipe: inspection (crawler runs, the cctv camera) or simple (dolly, pan and tilt)"""
    seed: int = 0
    """scene k uses seed + k (also the seed of its random pair)"""
    resolution: str | None = None
    """WxH of the generated videos (160x90 quick, 256x144 otherwise)"""
    frames: int | None = None
    """frames per scene (inspection 300, 120 quick; simple 32, 24 quick)"""
    engine: str = "workbench"
    """workbench (fast, shaded from the truth) or cycles (path traced; slow on a CPU)"""
    degrade: str | None = None
    """camera preset of the scenes the four strategies see (synth/degrade.py; inspection cctv, simple realistic)"""
    refine_steps: int | None = None
    """Gaussian refinement steps of the reconstruction (0 quick, ReconstructConfig's default otherwise)"""
    colmap: bool = True
    """run the COLMAP peer"""
    colmap_presets: tuple[str, ...] = ("clean", "realistic")
    """camera presets COLMAP runs on (a preset other than ``degrade`` renders the scene again with it)"""
    colmap_scenes: int | None = None
    """COLMAP runs on the first this many scenes (1 quick, all otherwise)"""
    colmap_config: ColmapConfig = field(default_factory=ColmapConfig)

    def resolved(self) -> "AblationConfig":
        """A validated copy without None fields."""
        if self.paths not in PATHS:
            raise ConfigError(f"ablation.paths must be one of {', '.join(PATHS)}, got {self.paths!r}")
        preset = {**(QUICK if self.quick else FULL), **RECIPE[self.paths],
                  **(QUICK_RECIPE[self.paths] if self.quick else {})}
        values = {k: (getattr(self, k) if getattr(self, k) is not None else v) for k, v in preset.items()}
        cfg = replace(self, **values, colmap_presets=tuple(self.colmap_presets))
        if cfg.colmap_scenes is None:
            cfg.colmap_scenes = cfg.scenes
        cfg.validate()
        return cfg

    def validate(self) -> None:
        from ...synth import degrade

        if not isinstance(self.scenes, int) or self.scenes < 1:
            raise ConfigError(f"ablation.scenes must be at least 1, got {self.scenes!r}")
        if not isinstance(self.seed, int) or self.seed < 0:
            raise ConfigError(f"ablation.seed must be a whole number >= 0, got {self.seed!r}")
        if self.engine not in ("workbench", "cycles"):
            raise ConfigError(f"ablation.engine must be workbench or cycles, got {self.engine!r}")
        for preset in (self.degrade, *self.colmap_presets):
            if preset not in degrade.PRESETS:
                raise ConfigError(f"camera preset must be one of {', '.join(degrade.PRESETS)}, got {preset!r}")
        if self.refine_steps < 0:
            raise ConfigError(f"ablation.refine_steps must be >= 0, got {self.refine_steps}")
        if self.colmap_scenes is not None and self.colmap_scenes < 0:
            raise ConfigError(f"ablation.colmap_scenes must be >= 0, got {self.colmap_scenes}")
        self.colmap_config.validate()


def scene_list(cfg: AblationConfig) -> list[dict]:
    """The scenes of a resolved config: id, index, shape, trajectory, material (None: drawn from the seed), seed.
    Scene k: ``SHAPES[k % 2]`` and, for crawler runs, ``MATERIALS[(k // 2) % 2]``, for the simple paths
    ``TRAJECTORIES[(k // 2) % 3]``; so 4 crawler scenes, or 6 simple ones, cover the recipe once."""
    def recipe(k: int) -> dict:
        if cfg.paths == "inspection":
            return {"trajectory": "inspection", "material": MATERIALS[(k // len(SHAPES)) % len(MATERIALS)]}
        return {"trajectory": TRAJECTORIES[(k // len(SHAPES)) % len(TRAJECTORIES)], "material": None}

    return [{"id": f"scene_{k:04d}", "index": k, "shape": SHAPES[k % len(SHAPES)], **recipe(k), "seed": cfg.seed + k}
            for k in range(cfg.scenes)]


def scene_config(cfg: AblationConfig, scene: dict, preset: str | None = None):
    """The ``SceneConfig`` of ``scene`` (camera preset ``preset``, default the ablation's)."""
    from ...synth.config import SceneConfig, with_overrides

    return with_overrides(SceneConfig(), dict(shape=scene["shape"], trajectory=scene["trajectory"],
                                              material=scene.get("material"), seed=scene["seed"],
                                              frames=cfg.frames, resolution=cfg.resolution, engine=cfg.engine,
                                              degrade=preset or cfg.degrade))
