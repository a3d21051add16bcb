"""The settings of ``cipher map``: the map's own, and the selection and reconstruction it runs per stretch."""
from __future__ import annotations

from dataclasses import dataclass, field

from ..base.errors import ConfigError
from ..selection.pairs import SelectionConfig
from ..splats.reconstruct import ReconstructConfig


@dataclass
class MapConfig:
    """Everything ``cipher map`` does; the map's lengths are in its unit (metres with a nominal size, else the
    first pair's baseline)."""
    selection: SelectionConfig = field(default_factory=SelectionConfig)
    reconstruction: ReconstructConfig = field(default_factory=ReconstructConfig)
    diameter: float | None = None
    """nominal inner diameter of a round culvert, metres: the map is scaled to it (the pipe fits give the radius in
    the map's units); unset (and no width/height): the unit is the first pair's baseline"""
    width: float | None = None
    """nominal inner width of a box culvert, metres (with ``height``)"""
    height: float | None = None
    """nominal inner height of a box culvert, metres (with ``width``)"""
    stretch_frames: int = 24
    """frames per stretch: each stretch starts at the previous pair's second frame and gives one informative pair,
    so consecutive pairs overlap in view (at 10 fps and 0.3 m/s, 24 frames are 0.7 m)"""
    max_stretch_frames: int = 192
    """a stretch whose pairs do not pass, reconstruct or join (a stop, a turn of the head) is doubled up to this
    many frames; beyond it the map ends there and says so"""
    attempts: int = 3
    """pairs of a stretch tried until one reconstructs and joins the previous pair: the stretch's informative pair,
    then the others that passed, first those that start at the stretch's first frame (the previous pair's second:
    a frame both hold joins them pixel by pixel), then from the one nearest the stretch's start (a grown stretch's
    best pairs may lie beyond the previous pair's view); last, the pair from the stretch's first frame with the
    widest baseline that the selection measured but found too short (``chain._short_from``). Pairs whose matches
    say the camera turned without travelling (``link.turn_without_travel``) are passed over and do not count"""
    link_min_points: int = 30
    """points both pairs place (a depth in both) that must agree with one similarity to join them"""
    link_tolerance: float = 0.03
    """a common point agrees with a link's similarity within this fraction of its distance from the camera"""
    features_per_frame: int = 2000
    """SIFT features per chosen frame for the links and the bundle adjustment's tracks"""
    track_window: int = 4
    """each frame of the bundle adjustment is matched with this many following ones to build the tracks"""
    ba_frames_between: int = 0
    """besides the chosen frames, every this many frames of the video between them join the bundle adjustment
    (decoded a second time; cameras interpolated from the chosen ones): their features join the chosen frames'
    into longer tracks, which hold the map straight where the chosen frames' short tracks leave it free to bend
    (``bundle.adjust_with_frames_between``); 0: the chosen frames only. With 3 and a track window of 8, on crawler
    runs: scene 12 1.4 -> 0.34 % of the path, scene 6 0.76 -> 0.25 %, scene 0 0.24 -> 0.20 or 0.85 % (two
    optima; which one depends on Ceres' threads): not yet the default"""
    ba_max_error_px: float = 3.0
    """after each round of the bundle adjustment (``bundle.bundle_adjust``), observations reprojected farther than this
    (pixels; or behind a camera, or on nearly parallel rays) are left out of the next"""
    dedup_voxel: float = 0.02
    """where pairs overlap, space is cut into cubes of this fraction of the pipe's radius and each cube keeps the
    Gaussians of the pair whose Gaussians there are best verified (mean confidence)"""
    segmenter: str = "shipped"
    """what segments the chosen frames for the defect list (defects.json): 'shipped' (the shipped segmenter),
    'off' (no defect list), or the path of other segmenter weights"""
    merge_gap: float = 0.1
    """two pairs' defects of one type are one defect when their spans along the axis and around the wall come
    within this fraction of the pipe's radius of each other"""

    def validate(self) -> None:
        self.selection.validate()
        self.reconstruction.validate()
        if self.diameter is not None and (self.width is not None or self.height is not None):
            raise ConfigError("give either map.diameter (a round culvert) or map.width and map.height (a box), "
                              "not both")
        if (self.width is None) != (self.height is None):
            raise ConfigError("map.width and map.height go together (a box culvert's inner size)")
        for name in ("diameter", "width", "height"):
            value = getattr(self, name)
            if value is not None and not 0.1 <= value <= 20:
                raise ConfigError(f"map.{name} must be between 0.1 and 20 metres, got {value}")
        if not 0 <= self.merge_gap <= 2:
            raise ConfigError(f"map.merge_gap must be between 0 and 2 (a fraction of the radius), got {self.merge_gap}")
        for name in ("stretch_frames", "attempts", "link_min_points", "features_per_frame", "track_window"):
            if getattr(self, name) < (3 if name == "stretch_frames" else 1):
                raise ConfigError(f"map.{name} is too small: {getattr(self, name)}")
        if self.max_stretch_frames < self.stretch_frames:
            raise ConfigError(f"map.max_stretch_frames ({self.max_stretch_frames}) must be at least "
                              f"map.stretch_frames ({self.stretch_frames})")
        if self.ba_frames_between < 0:
            raise ConfigError(f"map.ba_frames_between must be 0 (off) or positive, got {self.ba_frames_between}")
        for name in ("link_tolerance", "ba_max_error_px", "dedup_voxel"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"map.{name} must be positive, got {getattr(self, name)}")

    @property
    def nominal(self) -> str | None:
        """The nominal size given, in words, or None."""
        if self.diameter is not None:
            return f"diameter {self.diameter:g} m"
        return None if self.width is None else f"width {self.width:g} m, height {self.height:g} m"
