"""A real Structure-from-Motion peer: COLMAP (pycolmap, CPU) on every frame of a generated dataset, measured
against the dataset's true cameras. No bpy, no torch.

What COLMAP is given (decided to be fair to it, and to match what CIPHER's pipeline gets):
- the frames the user has: the dataset's ``video.mp4`` (H.264, with the lens distortion of the ``realistic``
  preset), each frame undistorted onto the dataset's exact pinhole camera K with ``cameras.undistort`` (the same
  step ``run.job.run`` applies to its two frames), written as PNG. The ``clean`` preset has no distortion and
  the undistortion is the identity. An interlaced video (the ``cctv`` preset) is rebuilt from its top field when
  CIPHER's own check finds it combed (``io.interlace.check_source``, as ``cipher run`` and ``cipher map`` do);
- where the frames carry an on-screen display (the ``cctv`` preset's text), its true per-frame mask (the
  dataset's ``osd/``, dilated by ``OVERLAY_MARGIN_PX``) is handed to COLMAP's feature extraction, so that no
  feature lies on the text: generous to COLMAP (CIPHER finds the overlay itself, from the video); Undistorting ourselves rather than handing COLMAP the distorted frames with an
  OPENCV model keeps one camera model (PINHOLE) for both presets and lets the true intrinsics stay fixed;
- the true intrinsics, camera model ``PINHOLE``, one camera for all frames, held fixed in every bundle adjustment
  and pose refinement. COLMAP puts the centre of the top-left pixel at (0.5, 0.5), CIPHER at (0, 0) (see
  ``conventions``): the principal point is shifted by +0.5 px on the way in;
- otherwise COLMAP's own defaults (SIFT, ratio 0.8, cross-check, geometric verification, incremental mapper
  with its initial-pair relaxation), bounded for speed: at most ``max_features`` SIFT features per frame,
  sequential matching of each frame with the next ``overlap`` frames (quadratic overlap, COLMAP's default), all
  on the CPU with ``threads`` threads, and a mapping time limit. The mapper's random seed is fixed.

What is measured (``ColmapResult``), on the largest model COLMAP produced (it may produce several, or none):
- registered frames / total frames;
- the registered cameras mapped onto the true ones by ``align.align_cameras`` (Umeyama on the centres, or the
  first/last-camera fallback for straight paths), then ``align.ate_rmse`` in metres and as a fraction of the
  true trajectory length (sum of the distances between consecutive true camera centres, all frames);
- the mean rotation error of the registered cameras after the best common rotation (and, for reference, after
  the Sim(3) of the centres), and the mean rotation and translation-direction errors of the relative poses
  between consecutive registered frames (independent of any alignment);
- wall time of feature extraction, matching and mapping (the frame preparation is timed apart).

A COLMAP that finds no initial pair or registers few frames is a result (``model`` False, ``reason`` says why),
not an exception. ``success`` follows ``SUCCESS_DEFINITION``.
"""
from __future__ import annotations

import json
import shutil
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import cv2
import numpy as np

from ..cipher_addon.core.base import atomic
from ..cipher_addon.core.geometry.align import align_cameras, ate_rmse
from ..cipher_addon.core.io.cameras import read_cameras, undistort, video_lens
from ..cipher_addon.core.base.conventions import c2w_gl_to_w2c_cv, principal_point_to_file, w2c_cv_to_c2w_gl
from ..cipher_addon.core.base.errors import Cancelled, ConfigError, InputError
from ..cipher_addon.core.io.frames import frame_name, open_source
from ..cipher_addon.core.io.interlace import check_source
from ..cipher_addon.core.base.progress import Progress, notify
from ..cipher_addon.core.geometry.two_view import direction_error_deg, relative_from_poses, rotation_error_deg

OVERLAY_MARGIN_PX = 2
"""the on-screen display's mask is grown by this many pixels (a feature's support reaches beyond its centre)"""
MIN_REGISTERED_FRACTION = 0.5
"""Success needs at least this fraction of the frames registered in one model, ..."""
MAX_ATE_FRACTION = 0.05
"""... and an ATE RMSE after Sim(3) alignment below this fraction of the true trajectory length."""
SUCCESS_DEFINITION = (
    f"COLMAP success: COLMAP produces a model that registers at least {MIN_REGISTERED_FRACTION:.0%} of the "
    f"frames, and after Sim(3) alignment of the registered cameras to the truth (align.align_cameras) their "
    f"absolute trajectory error (RMSE of the camera centres) is below {MAX_ATE_FRACTION:.0%} of the true "
    f"trajectory length (sum of the distances between consecutive true camera centres over all frames).")


@dataclass
class ColmapConfig:
    """How COLMAP is run; every field has a default and is written next to the result."""
    max_features: int = 2000
    """SIFT features kept per frame (COLMAP's default is 8192; fewer bound the matching time)."""
    matching: str = "sequential"
    """sequential: each frame with the next ``overlap`` frames (video order); exhaustive: every pair."""
    overlap: int = 10
    """Sequential matching: how many following frames each frame is matched with."""
    threads: int = 2
    """CPU threads for extraction, matching and mapping."""
    max_runtime_s: float = 300.0
    """Incremental mapping stops after this many seconds (COLMAP's ``max_runtime_seconds``)."""
    seed: int = 0
    """Random seed of COLMAP's RANSAC and mapper."""

    def validate(self) -> None:
        if self.matching not in ("sequential", "exhaustive"):
            raise ConfigError(f"colmap.matching must be sequential or exhaustive, got {self.matching!r}")
        for name in ("max_features", "overlap", "threads", "max_runtime_s"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"colmap.{name} must be positive, got {getattr(self, name)!r}")


@dataclass
class ColmapResult:
    """What one COLMAP run achieved (see the module docstring); lengths in metres, angles in degrees, times in
    seconds. Fields that could not be measured are None, and ``reason`` says why when there is no success."""
    total_frames: int
    registered: int = 0
    model: bool = False
    """COLMAP produced at least one model."""
    models: int = 0
    ate_m: float | None = None
    path_length_m: float | None = None
    ate_fraction: float | None = None
    rotation_error_deg: float | None = None
    """Mean rotation error of the registered cameras after the best common rotation (closed form, chordal): how
    well their orientations agree with the truth, whatever the centres do."""
    aligned_rotation_error_deg: float | None = None
    """Mean rotation error after the Sim(3) of the centres (on a short, straight path the roll about the path is
    set by noise, so this can be large while the orientations agree)."""
    relative_rotation_error_deg: float | None = None
    """Mean rotation error of the relative poses between consecutive registered frames."""
    relative_translation_error_deg: float | None = None
    """Mean translation-direction error of those relative poses."""
    time_s: float = 0.0
    """Extraction + matching + mapping."""
    timings_s: dict = field(default_factory=dict)
    registered_frames: list = field(default_factory=list)
    prepared: dict = field(default_factory=dict)
    """How the frames were prepared: ``deinterlaced``, ``overlay_masked`` (module docstring)."""
    success: bool = False
    reason: str | None = None

    @property
    def registered_fraction(self) -> float:
        return self.registered / self.total_frames if self.total_frames else 0.0

    def to_dict(self) -> dict:
        return {**asdict(self), "registered_fraction": self.registered_fraction}


def judge(result: ColmapResult) -> tuple[bool, str | None]:
    """(success, reason of the failure or None) by ``SUCCESS_DEFINITION``."""
    if not result.model:
        return False, result.reason or "COLMAP produced no model"
    if result.registered_fraction < MIN_REGISTERED_FRACTION:
        return False, (f"registered {result.registered}/{result.total_frames} frames "
                       f"(< {MIN_REGISTERED_FRACTION:.0%})")
    if result.ate_fraction is None:
        return False, result.reason or "the pose error could not be measured"
    if result.ate_fraction >= MAX_ATE_FRACTION:
        return False, f"ATE {result.ate_fraction:.1%} of the trajectory length (>= {MAX_ATE_FRACTION:.0%})"
    return True, None


def _frames_for_colmap(dataset: Path, images: Path, masks: Path,
                       progress: Progress | None) -> tuple[list[str], np.ndarray, dict]:
    """Write the frames COLMAP sees and, where the dataset has an overlay, their masks (module docstring) ->
    (file names in frame order, pinhole K (3, 3), how the frames were prepared)."""
    transforms = json.loads((dataset / "transforms.json").read_text())
    K = read_cameras(dataset / "transforms.json")[0].K
    lens = video_lens(dataset / "transforms.json")
    source, interlace = check_source(open_source(dataset))
    total = source.count or len(transforms["frames"])
    overlays = [f.get("osd_mask_path") for f in transforms["frames"]]
    grow = np.ones((2 * OVERLAY_MARGIN_PX + 1,) * 2, np.uint8)
    names = []
    for index, rgb in source.frames():
        notify(progress, "colmap frames", index, total)
        if source.kind == "video" and lens is not None:
            rgb = undistort(rgb, lens[0], lens[1], K)
        names.append(frame_name(index))
        atomic.write_png(images / names[-1], rgb)
        if index < len(overlays) and overlays[index]:
            text = cv2.imread(str(dataset / overlays[index]), cv2.IMREAD_GRAYSCALE)
            atomic.write_png(masks / f"{names[-1]}.png", np.where(cv2.dilate(text, grow) > 0, 0, 255).astype(np.uint8))
    notify(progress, "colmap frames", total, total)
    return names, K, {"deinterlaced": interlace.field is not None, "overlay_masked": any(overlays)}


def _call(fn, progress: Progress | None, stage: str, *args, **kwargs):
    """Run a blocking pycolmap call in a worker thread so that Ctrl-C (and a progress callback returning False)
    cancels it through COLMAP's cancellation token instead of waiting for it to finish. The worker is always
    waited for: a Python thread still inside COLMAP at interpreter exit aborts the process. (It signals an Event
    rather than being joined: on Python 3.11 a join interrupted by Ctrl-C marks a running thread stopped.)"""
    import pycolmap

    token = pycolmap.CancellationToken()
    done = threading.Event()
    box: dict = {}

    def work():
        try:
            box["value"] = fn(*args, cancellation_token=token, **kwargs)
        except BaseException as e:  # handed to the calling thread
            box["error"] = e
        finally:
            done.set()

    def cancel_and_wait():
        token.cancel()
        while True:
            try:
                done.wait()
                return
            except KeyboardInterrupt:  # a second Ctrl-C while COLMAP winds down: keep waiting
                continue

    threading.Thread(target=work, name=f"colmap-{stage}", daemon=True).start()
    try:
        while not done.wait(0.2):
            if progress is not None and progress(stage, 0, 1) is False:
                cancel_and_wait()
                raise Cancelled(f"cancelled during {stage}")
    except KeyboardInterrupt:
        cancel_and_wait()
        raise
    if "error" in box:
        raise box["error"]
    notify(progress, stage, 1, 1)
    return box.get("value")


def run_colmap(dataset: str | Path, out: str | Path, config: ColmapConfig | None = None,
               progress: Progress | None = None) -> ColmapResult:
    """COLMAP SfM on every frame of the generated dataset ``dataset``; work files (``images/``, ``masks/``,
    ``database.db``, ``sparse/``) go to ``out`` (earlier ones there are replaced), and ``colmap.json`` holds the
    configuration and the result. Raises ``InputError`` when ``dataset`` is no complete dataset; COLMAP's own
    failures are reported in the result."""
    cfg = config or ColmapConfig()
    cfg.validate()
    dataset, out = Path(dataset), Path(out)
    if not (dataset / "transforms.json").is_file():
        raise InputError(f"{dataset} is no complete dataset: it has no transforms.json")
    _clear(out)

    clock = time.perf_counter()
    names, K, prepared = _frames_for_colmap(dataset, out / "images", out / "masks", progress)
    timings = {"frames": time.perf_counter() - clock}
    truth = read_cameras(dataset / "transforms.json")
    result = ColmapResult(total_frames=len(names), prepared=prepared)
    if len(truth) != len(names):
        raise InputError(f"{dataset}: the video has {len(names)} frames but transforms.json {len(truth)}")

    models, steps, result.reason = _sfm(out, names, K, cfg, prepared["overlay_masked"], progress)
    result.timings_s = {**timings, **steps}
    result.time_s = steps["extraction"] + steps["matching"] + steps["mapping"]
    result.models = len(models)
    if models:
        _measure(result, max(models.values(), key=lambda r: r.num_reg_images()), names, truth)
    elif result.reason is None:
        result.reason = "COLMAP produced no model (no initial pair passed its checks)"
    result.success, why = judge(result)
    if not result.success and result.reason is None:
        result.reason = why
    atomic.write_json(out / "colmap.json", {"config": asdict(cfg), "dataset": str(dataset),
                                            "success_definition": SUCCESS_DEFINITION, "result": result.to_dict()})
    return result


def _clear(out: Path) -> None:
    """Remove an earlier run's work files from ``out``; leave an empty ``sparse/``."""
    for name in ("images", "masks", "sparse"):
        shutil.rmtree(out / name, ignore_errors=True)
    for name in ("database.db", "database.db-shm", "database.db-wal", "colmap.json"):
        (out / name).unlink(missing_ok=True)
    (out / "sparse").mkdir(parents=True)


def _options(cfg: ColmapConfig, K: np.ndarray) -> tuple:
    """pycolmap's options for ``cfg`` and the true pinhole K (3, 3), fixed in every adjustment (module docstring)
    -> (reader, extraction, matching, verification, mapping)."""
    import pycolmap

    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = "PINHOLE"
    reader.camera_params = ",".join(f"{v:.10g}" for v in (K[0, 0], K[1, 1], *principal_point_to_file(K[0, 2], K[1, 2])))
    extraction = pycolmap.FeatureExtractionOptions()
    extraction.num_threads = cfg.threads
    extraction.sift.max_num_features = cfg.max_features
    matching = pycolmap.FeatureMatchingOptions()
    matching.num_threads = cfg.threads
    verification = pycolmap.TwoViewGeometryOptions()
    verification.ransac.random_seed = cfg.seed
    mapping = pycolmap.IncrementalPipelineOptions()
    mapping.num_threads = cfg.threads
    mapping.random_seed = cfg.seed
    mapping.max_runtime_seconds = int(np.ceil(cfg.max_runtime_s))
    mapping.ba_refine_focal_length = False
    mapping.ba_refine_principal_point = False
    mapping.ba_refine_extra_params = False
    mapping.mapper.abs_pose_refine_focal_length = False
    mapping.mapper.abs_pose_refine_extra_params = False
    return reader, extraction, matching, verification, mapping


def _sfm(out: Path, names: list[str], K: np.ndarray, cfg: ColmapConfig, masked: bool,
         progress: Progress | None) -> tuple[dict, dict, str | None]:
    """COLMAP's feature extraction (``masked``: no features where ``out/masks`` is black), matching and
    incremental mapping of ``out/images`` -> (models by index, seconds per step, why the mapping failed or None)."""
    import pycolmap

    reader, extraction, matching, verification, mapping = _options(cfg, K)
    if masked:
        reader.mask_path = str(out / "masks")
    timings, reason = {}, None
    previous_log = pycolmap.logging.minloglevel
    pycolmap.logging.minloglevel = 3  # fatal only: COLMAP's log would tear the progress bar (the result says why)
    db = out / "database.db"
    try:
        clock = time.perf_counter()
        _call(pycolmap.extract_features, progress, "colmap sift", db, out / "images", image_names=names,
              camera_mode=pycolmap.CameraMode.SINGLE, reader_options=reader, extraction_options=extraction,
              device=pycolmap.Device.cpu)
        timings["extraction"] = time.perf_counter() - clock
        clock = time.perf_counter()
        if cfg.matching == "sequential":
            pairing = pycolmap.SequentialPairingOptions()
            pairing.overlap = cfg.overlap
            pairing.num_threads = cfg.threads
            _call(pycolmap.match_sequential, progress, "colmap match", db, matching_options=matching,
                  pairing_options=pairing, verification_options=verification, device=pycolmap.Device.cpu)
        else:
            _call(pycolmap.match_exhaustive, progress, "colmap match", db, matching_options=matching,
                  verification_options=verification, device=pycolmap.Device.cpu)
        timings["matching"] = time.perf_counter() - clock
        clock = time.perf_counter()
        try:
            models = _call(pycolmap.incremental_mapping, progress, "colmap map", db, out / "images",
                           out / "sparse", mapping) or {}
        except RuntimeError as e:  # COLMAP gives up (e.g. no usable image pair) by raising
            models, reason = {}, f"COLMAP mapping failed: {e}"
        timings["mapping"] = time.perf_counter() - clock
    finally:
        pycolmap.logging.minloglevel = previous_log
    return models, timings, reason


def _measure(result: ColmapResult, model, names: list[str], truth) -> None:
    """Fill ``result`` from the pycolmap ``Reconstruction`` ``model`` against the true cameras."""
    index = {name: i for i, name in enumerate(names)}
    est = {}
    for image in model.images.values():
        if image.has_pose and image.name in index:
            w2c = np.eye(4)
            w2c[:3, :] = image.cam_from_world().matrix()
            est[index[image.name]] = w2c_cv_to_c2w_gl(w2c)
    frames = sorted(est)
    result.model = bool(frames)
    result.registered = len(frames)
    result.registered_frames = frames
    true_all = np.stack([c.c2w for c in truth])
    result.path_length_m = float(np.sum(np.linalg.norm(np.diff(true_all[:, :3, 3], axis=0), axis=1)))
    if len(frames) < 2:
        result.reason = f"COLMAP registered {len(frames)} frame(s): the pose error is not defined"
        return
    est_c2w = np.stack([_orthonormal(est[i]) for i in frames])
    true_c2w = true_all[frames]
    sim = align_cameras(est_c2w, true_c2w)
    result.ate_m = ate_rmse(est_c2w, true_c2w, sim)
    result.ate_fraction = result.ate_m / result.path_length_m if result.path_length_m > 0 else None
    aligned = sim.apply_c2w(est_c2w)
    result.aligned_rotation_error_deg = float(np.mean([rotation_error_deg(a[:3, :3], t[:3, :3])
                                                       for a, t in zip(aligned, true_c2w)]))
    best = _best_rotation(est_c2w[:, :3, :3], true_c2w[:, :3, :3])
    result.rotation_error_deg = float(np.mean([rotation_error_deg(best @ e[:3, :3], t[:3, :3])
                                               for e, t in zip(est_c2w, true_c2w)]))
    rot, trans = [], []
    for i, j in zip(frames[:-1], frames[1:]):
        R_e, t_e = relative_from_poses(c2w_gl_to_w2c_cv(est[i]), c2w_gl_to_w2c_cv(est[j]))
        R_t, t_t = relative_from_poses(c2w_gl_to_w2c_cv(true_all[i]), c2w_gl_to_w2c_cv(true_all[j]))
        rot.append(rotation_error_deg(R_e, R_t))
        if np.linalg.norm(t_e) > 0 and np.linalg.norm(t_t) > 0:
            trans.append(direction_error_deg(t_e, t_t))
    result.relative_rotation_error_deg = float(np.mean(rot))
    result.relative_translation_error_deg = float(np.mean(trans)) if trans else None


def _best_rotation(est: np.ndarray, true: np.ndarray) -> np.ndarray:
    """(3, 3) rotation R maximising sum trace(true_i^T R est_i) over (N, 3, 3) rotations: the projection of
    sum true_i est_i^T onto SO(3)."""
    u, _, vt = np.linalg.svd(np.einsum("nij,nkj->ik", true, est))
    return u @ np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))]) @ vt


def _orthonormal(c2w: np.ndarray) -> np.ndarray:
    """Re-orthonormalise the rotation block (COLMAP's quaternion -> matrix leaves ~1e-16 errors; ``align`` checks
    at 1e-6, so this only guards against accumulated round-off)."""
    u, _, vt = np.linalg.svd(c2w[:3, :3])
    out = c2w.copy()
    out[:3, :3] = u @ vt
    return out
