"""The whole culvert from one video (``cipher map``): the chain of pairs (``chain``), the joint refinement of all
the chosen cameras (``bundle``), metric scale from the nominal size, one fused model (``fuse``) and, on a generated
dataset, the figures against the truth (``measure``).

Output folder:
- ``map.ply``: the fused 3D Gaussians (3DGS PLY), in the map's unit;
- ``cameras.json``: every chosen frame's camera (the ``transforms.json`` convention of ``io.cameras``), with
  ``unit`` and ``scale_note`` saying what the unit of length is;
- ``frames/``: the chosen frames as the map saw them (a dataset's video undistorted onto its pinhole camera);
- ``defects.json``, ``defects/``, ``wall.png``, ``report.html``: the defect list, the unrolled wall and the page
  showing them (``inspection``);
- ``map.json``: the settings (``config``), the pairs, the links and what each measured, the bundle adjustment,
  the scale, the fusion, timings and (on a dataset) ``evaluation``.
The map's world is the first pair's (camera A of the first pair at the origin looking along +Y, image up +Z); its
unit is the metre when a nominal size was given and a pipe fitted, else the first pair's baseline.
"""
from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np

from ..base import atomic
from ..base.claim import refuse_overwriting_inputs
from ..base.conventions import intrinsics as make_K
from ..base.conventions import scale_intrinsics
from ..base.errors import OutputExistsError
from ..base.optional import import_torch_in_background
from ..base.progress import Progress, notify
from ..geometry.align import Sim3, align_two_cameras
from ..io.cameras import FORMAT_VERSION as CAMERAS_FORMAT_VERSION
from ..io.cameras import intrinsics_json, undistort
from ..io.dataset import read_dataset
from ..io.frames import frame_name, is_dataset, open_source
from ..io.gaussians_ply import write_gaussians
from ..io.interlace import check_source
from .bundle import adjust_with_frames_between, frames_between
from .chain import Chain, FrameStream, build_chain, compose, refine_pairs, speeds_per_frame
from .config import MapConfig
from .fuse import confidence, fuse, moved
from .inspection import finish_report, inspect_map
from .inventory import segment_chosen
from .link import MAX_SPEED_OVER_MEDIAN, detect
from .measure import against_truth, align_to_truth

OUTPUTS = ("map.ply", "cameras.json", "map.json")
"""The files of a finished map (one of them present: ``out`` holds a map)."""
WRITES = (*OUTPUTS, "frames", "defects.json", "defects", "wall.png", "report.html")
"""Everything a map may write into its folder."""
BASELINE_UNIT = "the first pair's baseline (the distance between its two cameras)"


@dataclass
class MapResult:
    """Where the map went, and ``record``: ``map.json``'s content."""
    out: Path
    record: dict

    @property
    def warnings(self) -> list[str]:
        return self.record["warnings"]


def _camera_of(dataset, source, cfg: MapConfig):
    """-> (a function taking a decoded frame onto the map's camera and working size, the map's K at that size or
    None (to be estimated), its source). A dataset's video frames are undistorted onto its pinhole camera."""
    given = cfg.reconstruction.intrinsics
    pinhole = None if dataset is None else dataset.frames[0].camera
    K = make_K(*given) if given is not None else (pinhole.K if pinhole is not None else None)
    lens = dataset.lens if dataset is not None and source.kind == "video" else None
    state = {"K": K}

    def prepare(rgb: np.ndarray) -> np.ndarray:
        if lens is not None:
            rgb = undistort(rgb, lens[0], lens[1], pinhole.K)
        h, w = rgb.shape[:2]
        limit = cfg.reconstruction.max_size
        if limit and max(h, w) > limit:
            s = limit / max(h, w)
            size = (max(1, round(w * s)), max(1, round(h * s)))
            if "scaled" not in state and state["K"] is not None:
                state["K"] = scale_intrinsics(state["K"], size[0] / w, size[1] / h)
            state["scaled"] = True
            rgb = cv2.resize(rgb, size, interpolation=cv2.INTER_AREA)
        return np.ascontiguousarray(rgb)

    return prepare, state


def _features_between(source, prepare, wanted: list[int], count: int) -> dict:
    """{frame: SIFT features (``link.detect``, ``count`` of them)} of the sorted frames ``wanted``, decoded a second
    time from ``source`` and ``prepare``d onto the map's camera (the overlay is not masked: its tracks lie at
    infinity, and the bundle adjustment leaves them out as nearly parallel rays)."""
    found, wanted_set = {}, set(wanted)
    if not wanted:
        return found
    frames = source.frames()
    try:
        for index, rgb in frames:
            if index in wanted_set:
                found[index] = detect(prepare(rgb), count)
            if index >= wanted[-1]:
                break
    finally:
        frames.close()
    return found


def _initial_cameras(chain: Chain, frames: list[int]) -> np.ndarray:
    """(N, 4, 4) c2w_gl of the chosen frames in the first pair's world, from the chain's links (a frame two pairs
    hold: the earlier pair's)."""
    c2w = {}
    for p in chain.pairs:
        for view, frame in enumerate(p.frames):
            c2w.setdefault(frame, p.to_first.apply_c2w(p.rec.c2w_gl[view]))
    return np.stack([c2w[f] for f in frames])


def _speed_jumps(chain: Chain, position: dict[int, int], cameras: np.ndarray) -> list[str]:
    """A warning for each pair of the chain whose cameras (N, 4, 4) c2w, at ``position[frame]``, lie more than
    ``link.MAX_SPEED_OVER_MEDIAN`` times farther apart per frame than the median pair's: what got past the chain's
    own test (``chain.too_fast``), or what the bundle adjustment made."""
    speed = speeds_per_frame([p.frames for p in chain.pairs], {f: cameras[i, :3, 3] for f, i in position.items()})
    median = float(np.median(speed))
    return [f"frames {a} and {b} lie {v / median:.0f} times farther apart per frame in the map than the median "
            "pair's: the map is likely broken there (a wrong pair or join), and its distances, scale and "
            "trajectory with it" for (a, b), v in zip((p.frames for p in chain.pairs), speed)
            if median > 0 and v > MAX_SPEED_OVER_MEDIAN * median]


SCALE_SPREAD_WARNING_PCT = 20.0
"""When the pairs' scale estimates' quartiles lie more than this many percentage points apart (or fewer than three
pairs give one), the map's metric scale is flagged as uncertain. Measured on the maps of generated dolly and
crawler runs at hand: 0.2-11.9 points where the scale came out within 4.2 % of the truth; 68 and 99 points on the
two with 86 % and 40 % scale error. (A box run whose three estimates agreed within 3.7 points and were all wrong,
173 %, is not caught.)"""


def _scale_warning(scale: dict) -> str | None:
    """What may be wrong with ``_nominal_scale``'s measurement, one sentence, or None."""
    if "metres_per_unit" not in scale:
        return None
    low, high = scale["quartiles_pct"]
    if scale["estimates"] < 3:
        return (f"the metric scale rests on {scale['estimates']} pipe fit(s) only: no other pair confirms it")
    if high - low > SCALE_SPREAD_WARNING_PCT:
        return (f"the pairs' pipe fits disagree on the metric scale (quartiles {low:+.0f} % and {high:+.0f} % of "
                "their median): distances and sizes may be off by that much")
    return None


def weighted_percentiles(values: np.ndarray, weights: np.ndarray, percents) -> np.ndarray:
    """The ``percents`` (0-100) of (N,) ``values`` each counted ``weights`` (N,) > 0 times (linear between the
    middles of the sorted values' weights; equal weights give ``np.percentile``'s median and near its quartiles)."""
    order = np.argsort(values)
    v, w = np.asarray(values, float)[order], np.asarray(weights, float)[order]
    middles = (np.cumsum(w) - w / 2) / w.sum()
    return np.interp(np.asarray(percents, float) / 100, middles, v)


def _nominal_scale(cfg: MapConfig, chain: Chain, to_map: list[Sim3]) -> tuple[float | None, dict]:
    """Metres per map unit from the nominal size and every pair's pipe fit (the median over the pairs' estimates,
    each weighted by its pair's verified fraction; a box's width or height only where the fit found points on both
    its sides), or None when no size was given or no pair fitted a pipe of that shape -> (it, what was measured).
    The weights: on crawler scene 10 the pipe fits of the pairs that verified 14-30 % of their pixels were within
    1.3 % of the true radius, those under 3 % off by 0.5-266 %; a fit's residual and inlier share do not tell them
    apart (the +266 % one: residual 0.003, every point an inlier)."""
    per_pair, weights = [], []
    for p, sim3 in zip(chain.pairs, to_map):
        pipe = p.rec.info.pipe
        if pipe is None:
            continue
        weight = float(np.mean(p.rec.info.verified_fraction))
        if cfg.diameter is not None and pipe["shape"] == "cylinder":
            per_pair.append(cfg.diameter / 2 / (pipe["radius"] * sim3.scale))
            weights.append(weight)
        elif cfg.width is not None and pipe["shape"] == "box":
            across = sim3.R @ np.asarray(pipe["across"], float)
            horizontal = abs(across[2]) < abs(np.cross([0.0, 0.0, 1.0], across)).max()
            sides = pipe.get("observed_sides", [True] * 4)               # -across, +across, -up, +up
            halves = [(pipe["half_width"], sides[0] and sides[1]), (pipe["half_height"], sides[2] and sides[3])]
            for nominal, (half, seen) in zip((cfg.width, cfg.height), halves[:: 1 if horizontal else -1]):
                if seen:                                                  # an unseen side is only a bound
                    per_pair.append(nominal / 2 / (half * sim3.scale))
                    weights.append(weight)
    measured = {"nominal": cfg.nominal, "estimates": len(per_pair)}
    if cfg.nominal is None or not per_pair:
        return None, measured
    values, weights = np.array(per_pair), np.maximum(weights, 1e-6)
    median = float(weighted_percentiles(values, weights, [50])[0])
    spread = weighted_percentiles(values, weights, [25, 75]) / median - 1
    measured.update(metres_per_unit=median, quartiles_pct=[float(100 * s) for s in spread])
    return median, measured


def _bundle_adjustment_undone(adjusted: dict, chained: dict) -> str | None:
    """Why the bundle adjustment is to be undone, or None: the pairs' pipe fits are independent witnesses of each
    pair's size, and when they disagree on the adjusted map's scale (``_nominal_scale``'s quartiles more than
    ``SCALE_SPREAD_WARNING_PCT`` apart) but agree at least twice as well on the chain's, the adjustment has
    stretched a weakly tied stretch of the map (crawler scene 10 of share 1/3: a block of six pairs 10^5-10^6
    times too large, quartiles -100 % and +1 %). ``adjusted``, ``chained``: ``_nominal_scale``'s measurements."""
    if "quartiles_pct" not in adjusted or "quartiles_pct" not in chained:
        return None
    spread_adjusted = adjusted["quartiles_pct"][1] - adjusted["quartiles_pct"][0]
    spread_chained = chained["quartiles_pct"][1] - chained["quartiles_pct"][0]
    if spread_adjusted <= SCALE_SPREAD_WARNING_PCT or spread_chained > spread_adjusted / 2:
        return None
    return (f"the bundle adjustment was undone (the chain's cameras are kept): the pairs' pipe fits disagreed on "
            f"its scale by {spread_adjusted:.0f} points between the quartiles, on the chain's by "
            f"{spread_chained:.0f}")


def _pipe_size(pipe: dict) -> float:
    """A pipe fit's radius (a box: its smaller half side), in its reconstruction's unit."""
    return pipe["radius"] if pipe["shape"] == "cylinder" else min(pipe["half_width"], pipe["half_height"])


def run_map(input_path: str | Path, out: str | Path, config: MapConfig | None = None, overwrite: bool = False,
            progress: Progress | None = None) -> MapResult:
    """Map ``input_path`` (video, image folder or dataset) into ``out`` (module docstring). Inputs are checked
    before any work; ``out`` may not be the input folder, and no output replaces an input."""
    cfg = config or MapConfig()
    cfg.validate()
    out = Path(out)
    if not overwrite and any((out / name).exists() for name in OUTPUTS):
        raise OutputExistsError(f"{out} already holds a map (use --overwrite to replace it)")
    refuse_overwriting_inputs(out, WRITES, [Path(input_path)])
    timings, warnings, clock = {}, [], time.perf_counter()
    import_torch_in_background()                 # for the refinement and the segmenter, beside the first selection
    dataset = read_dataset(input_path) if is_dataset(input_path) else None
    source, interlace = check_source(open_source(input_path), cfg.selection.interlace)
    prepare, camera = _camera_of(dataset, source, cfg)
    stream = FrameStream(source, prepare)
    stream.until(1)                                                        # the working size's K, before the chain
    stretch_cfg = replace(cfg, selection=replace(cfg.selection, interlace="off"))
    chain = build_chain(stream, stretch_cfg, camera["K"], progress)
    timings["chain"] = time.perf_counter() - clock
    if chain.ended:
        warnings.append(f"the map ends early, at {chain.ended}")

    clock = time.perf_counter()
    frames = sorted(chain.images)
    h, w = chain.images[frames[0]].shape[:2]
    initial = _initial_cameras(chain, frames)
    notify(progress, "bundle adjustment", 0, 1)
    between = _features_between(source, prepare, frames_between(frames, cfg.ba_frames_between),
                                cfg.features_per_frame)
    adjusted = adjust_with_frames_between(frames, [chain.features[f] for f in frames], initial, between, chain.K,
                                          (w, h), cfg.track_window, cfg.ba_max_error_px)
    notify(progress, "bundle adjustment", 1, 1)
    timings["bundle_adjustment"] = time.perf_counter() - clock
    timings["refinement"] = refine_pairs(chain, cfg.reconstruction)
    segmentation = None if cfg.segmenter == "off" else segment_chosen(
        chain.images, None if cfg.segmenter == "shipped" else cfg.segmenter)
    timings["segmentation"] = 0.0 if segmentation is None else segmentation[2]
    if "skipped" in adjusted.report:
        warnings.append(f"no bundle adjustment: {adjusted.report['skipped']}")
    position = {f: i for i, f in enumerate(frames)}
    first = chain.pairs[0].frames
    to_map = [align_two_cameras(*p.rec.c2w_gl, *adjusted.c2w[[position[f] for f in p.frames]]) for p in chain.pairs]
    metres, scale = _nominal_scale(cfg, chain, to_map)
    chained_to_map = [p.to_first for p in chain.pairs]
    chained = _nominal_scale(cfg, chain, chained_to_map)
    undo = _bundle_adjustment_undone(scale, chained[1])
    if undo is not None:
        warnings.append(undo)
        adjusted = replace(adjusted, c2w=initial, report={**adjusted.report, "undone": undo})
        to_map, (metres, scale) = chained_to_map, chained
    baseline = np.linalg.norm(adjusted.c2w[position[first[1]], :3, 3] - adjusted.c2w[position[first[0]], :3, 3])
    if cfg.nominal is not None and metres is None:
        warnings.append(f"the {cfg.nominal} given could not be applied (no pair fitted a pipe of that shape): the "
                        "unit is the first pair's baseline")
    warnings += [w for w in [_scale_warning(scale)] if w]
    unit = Sim3(metres if metres is not None else 1.0 / baseline, np.eye(3), np.zeros(3))
    cameras = unit.apply_c2w(adjusted.c2w)
    warnings += _speed_jumps(chain, position, cameras)

    clock = time.perf_counter()
    notify(progress, "fuse", 0, 1)
    pair_to_map = [compose(unit, s) for s in to_map]
    parts = [(moved(p.rec.gaussians, s), confidence(p.rec)) for p, s in zip(chain.pairs, pair_to_map)]
    radii = [s.scale * unit.scale * _pipe_size(p.rec.info.pipe) for p, s in zip(chain.pairs, to_map)
             if p.rec.info.pipe is not None]
    size = float(np.median(radii)) if radii else unit.scale * baseline
    gaussians, fusion = fuse(parts, cfg.dedup_voxel * size)
    notify(progress, "fuse", 1, 1)
    timings["fuse"] = time.perf_counter() - clock

    unit_text = "metre" if metres is not None else BASELINE_UNIT
    scale_note = (f"metric: scaled to the nominal {cfg.nominal} by the pipe fits" if metres is not None else
                  "defined up to scale: the unit of length is " + BASELINE_UNIT)
    names = [f"frames/{frame_name(f)}" for f in frames]
    for name, f in zip(names, frames):
        atomic.write_png(out / name, chain.images[f])
    write_gaussians(out / "map.ply", gaussians)
    atomic.write_json(out / "cameras.json", {
        "format_version": CAMERAS_FORMAT_VERSION, "camera_model": "PINHOLE", **intrinsics_json(chain.K, w, h),
        "intrinsics_source": chain.intrinsics_source, "unit": unit_text, "scale_note": scale_note,
        "frames": [{"file_path": n, "transform_matrix": m, "source_frame": f}
                   for n, m, f in zip(names, cameras, frames)]})
    duration = source.count / source.fps if source.fps and source.count else None
    record = {"input": str(input_path), "unit": unit_text, "scale_note": scale_note,
              "metres_per_unit": None if metres is None else 1.0, "config": dataclasses.asdict(cfg),
              "interlace": interlace.to_json(), "intrinsics_source": chain.intrinsics_source,
              "frames": frames, "pairs": [p.to_json() for p in chain.pairs], "ended_early": chain.ended,
              "stretches_given_up": chain.skipped, "bundle_adjustment": adjusted.report, "scale": scale,
              "fusion": fusion, "gaussians": len(gaussians), "warnings": warnings, "video_duration_s": duration}
    if dataset is not None:
        truth = np.stack([dataset.frames[f].camera.c2w for f in frames])
        record["evaluation"] = against_truth(cameras, truth, metres is not None)
        record["evaluation_before_bundle_adjustment"] = against_truth(initial, truth, False)
    else:
        record["unavailable"] = {"ground_truth": "the input is not a generated dataset: nothing to compare with"}
    clock = time.perf_counter()
    notify(progress, "defects and wall", 0, 1)
    to_truth = align_to_truth(cameras, truth)[0] if dataset is not None else None
    record["wall"], record["defects"], more = inspect_map(chain, pair_to_map, cameras, gaussians, segmentation, cfg,
                                                          out, "m" if metres is not None else "baseline", dataset,
                                                          to_truth)
    warnings += more
    notify(progress, "defects and wall", 1, 1)
    timings["defects_and_wall"] = time.perf_counter() - clock
    record["timings_s"] = {**timings, "total": sum(timings.values())}
    finish_report(out, record)
    atomic.write_json(out / "map.json", record)
    return MapResult(out, record)

