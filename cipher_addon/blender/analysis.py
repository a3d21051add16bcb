"""Pair selection, reconstruction and comparison with the ground truth, as operators on the CIPHER settings
(``scene.cipher``). Each runs its core call in a background thread (``jobs.ThreadJob``; blocking in background
mode and from Python) and applies the result to the scene on the main thread.

- ``CIPHER_OT_select_pair`` (``cipher.select_pair``): ``selection.pairs.select_pair`` on the input (a video, an image
  folder, or a dataset: a dataset's ``images/``, the exact pinhole frames of its ``transforms.json``, not its
  lens-distorted, compressed ``video.mp4``). Stores the pair in ``frame_a``/``frame_b`` (which the user may
  change) and the score, and loads both frames as images ``CIPHER frame A (i)`` / ``B (j)`` (packed into the
  .blend file). The scene keeps what Reconstruct needs of the selection (``SELECTION_KEY``): the best-ranked
  pairs that passed (``run.attempts`` of them) and the burnt-in overlay it found.
- ``CIPHER_OT_reconstruct`` (``cipher.reconstruct``): ``splats.reconstruct.reconstruct`` on frames A and B (read
  as the selection reads the input: rebuilt from one field when interlaced), with the intrinsics of a dataset's
  ``transforms.json`` and without the selection's overlay. When A and B are the selection's pair and do not
  reconstruct, the next-best pairs are tried as ``cipher run`` tries them (``selection.pairs.first_reconstructed``),
  and the report says which failed and why; frames the user set are tried alone. Into the reconstruction
  folder: the two frames as
  ``frame_NNNNN.png`` (the dataset's names), and the folder of ``splats.folder`` with ``source_frames`` in
  ``reconstruction.json`` (``splats.folder.write_reconstruction_with_frames``); earlier files of that folder are
  replaced. Then the Gaussians and cameras are imported (``import_gaussians``). torch is not bundled with the
  extension: without it the refinement is skipped (``refine_steps`` 0) and so is ``preview.png`` (the renderer
  needs torch); the report says so.
- ``CIPHER_OT_compare_ground_truth`` (``cipher.compare_ground_truth``): ``evaluation.evaluate.evaluate`` of the
  folder against the dataset (with ``compare_target`` 'map': ``mapping.measure.evaluate_map`` of the Map Folder,
  its ``map.ply`` and all its cameras, aligned by one Sim(3) over them). The Gaussians object (imported first when
  it is not in the file) gets the Sim(3) as its ``matrix_world`` (its data stay in the reconstruction's units), a
  ``distance`` point attribute (metres from each Gaussian, aligned, to the true surface; matched to the file's
  Gaussians by position, so any import density or opacity threshold works) and a ``CIPHER Distance`` modifier that
  colours it by distance (0 to ``distance_max``; toggle the modifier to see the colours again); its cameras move
  with the Sim(3); the true cameras of frames A and B (a map's: of all its frames) are added (collection ``CIPHER
  Compare``), and the metrics are stored in ``metrics_json`` for the panel (``evaluation.summary.metric_rows``
  lists them). The colours: ``distance_colours``.
"""
from __future__ import annotations

import base64
import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path

import bpy
import numpy as np

from ..core.base import atomic
from ..core.base.errors import ConfigError, InputError
from ..core.base.optional import torch_available, torch_hint
from ..core.io.dataset import known_intrinsics, read_dataset
from ..core.io.frames import is_dataset, open_source
from ..core.splats.display import imported_indices
from . import import_gaussians as imp
from .distance_colours import colour_by_distance
from .jobs import JobOperator, ThreadJob
from .settings import abspath

IMAGE_KIND = "cipher_frame"
"""Custom property on the images ``select_pair`` loads: 'A' or 'B'."""
COMPARE_COLLECTION = "CIPHER Compare"
COMPARE_KEY = "cipher_compare"
"""Custom property on what ``compare_ground_truth`` made (true cameras): the reconstruction folder."""
SELECTION_KEY = "cipher_selection"
"""Custom property on the scene: JSON of the last selection's pair, its ``ranked`` pairs (best first) and its
``overlay`` (a base64 PNG of the mask at the analysis size, or None)."""
# ---------------------------------------------------------------------------------------------- helpers
def _settings(context):
    return context.scene.cipher


def _frames(path: Path):
    """The ``FrameSource`` of the input: a dataset gives its ``images/`` (pinhole, pixel-aligned with the truth)."""
    return open_source(path, prefer_images=True)


def run_config(s):
    """The ``RunConfig`` the operators use: the Settings File's (``core/run/config.py``) when one is set, else the
    defaults with the panel's method and refinement steps. Checked."""
    from ..core.run.config import RunConfig, read_config

    path = abspath(s.config_path)
    if path is not None:
        cfg = read_config(path)
    else:
        cfg = RunConfig()
        cfg.selection.method, cfg.reconstruction.refine_steps = s.selection_method, int(s.refine_steps)
    cfg.validate()
    return cfg


def _input(s) -> Path:
    path = abspath(s.input_path)
    if path is None:
        raise ConfigError("set the input (a video, an image folder or a dataset folder) first")
    if not path.exists():
        raise InputError(f"{path}: no such file or folder")
    return path


def _recon_folder(s) -> Path:
    path = abspath(s.recon_path)
    if path is None:
        raise ConfigError("set the reconstruction folder first")
    return path


def _pair(s) -> tuple[int, int]:
    a, b = int(s.frame_a), int(s.frame_b)
    if a == b:
        raise ConfigError(f"frames A and B are both {a}: select a pair first, or set two different frames")
    return a, b


def load_frame_image(slot: str, index: int, rgb: np.ndarray) -> bpy.types.Image:
    """An image ``CIPHER frame {slot} ({index})`` holding ``rgb`` (H, W, 3) uint8 (packed, with a fake user: no
    object uses it, and Blender saves no unused data), replacing the earlier image of that slot."""
    for old in [im for im in bpy.data.images if im.get(IMAGE_KIND) == slot]:
        bpy.data.images.remove(old)
    h, w = rgb.shape[:2]
    image = bpy.data.images.new(f"CIPHER frame {slot} ({index})", w, h, alpha=False)
    rgba = np.ones((h, w, 4), np.float32)
    rgba[..., :3] = rgb[::-1] / 255.0  # Blender's rows run bottom to top; byte images hold display values
    image.pixels.foreach_set(rgba.ravel())
    image.update()
    image.pack()
    image.use_fake_user = True
    image[IMAGE_KIND] = slot
    image["cipher_frame_index"] = index
    return image


def remember_selection(scene, selection, attempts: int) -> None:
    """Keep on ``scene`` (``SELECTION_KEY``) what Reconstruct needs of a ``Selection``."""
    import cv2

    overlay = None
    if selection.overlay is not None:
        overlay = base64.b64encode(cv2.imencode(".png", selection.overlay.astype(np.uint8) * 255)[1]).decode()
    ranked = [[c.a, c.b] for c in selection.ranked(attempts)] or [list(selection.pair)]
    scene[SELECTION_KEY] = json.dumps({"pair": list(selection.pair), "ranked": ranked, "overlay": overlay})


def pairs_to_try(scene, pair: tuple[int, int]) -> tuple[list[tuple[int, int]], np.ndarray | None]:
    """(the pairs Reconstruct tries, best first; the overlay mask at the analysis size or None): the last
    selection's ranked pairs and overlay when ``pair`` is its choice, else ``pair`` alone (the user's frames)."""
    import cv2

    remembered = json.loads(scene.get(SELECTION_KEY, "null"))
    if remembered is None or tuple(remembered["pair"]) != tuple(pair):
        return [tuple(pair)], None
    overlay = remembered["overlay"]
    if overlay is not None:
        overlay = cv2.imdecode(np.frombuffer(base64.b64decode(overlay), np.uint8), cv2.IMREAD_GRAYSCALE) > 0
    return [tuple(p) for p in remembered["ranked"]], overlay


def frame_images() -> dict:
    """{'A': image, 'B': image} of the last selection (those still in the file)."""
    return {im[IMAGE_KIND]: im for im in bpy.data.images if im.get(IMAGE_KIND) in ("A", "B")}


# ---------------------------------------------------------------------------------------------- select
@dataclass
class SelectResult:
    selection: object
    frames: dict


class CIPHER_OT_select_pair(JobOperator, bpy.types.Operator):
    """Choose the informative pair of frames of the input (video, image folder or dataset)"""
    bl_idname = "cipher.select_pair"
    bl_label = "Select Pair"
    bl_options = {"REGISTER", "UNDO"}

    def make_job(self, context):
        s = _settings(context)
        path = _input(s)
        source = _frames(path)
        cfg = run_config(s)
        self._attempts = cfg.attempts
        known = known_intrinsics(cfg.reconstruction.intrinsics, read_dataset(path) if is_dataset(path) else None,
                                 source.kind)

        def work(progress):
            from ..core.selection.pairs import select_pair

            selection = select_pair(source, cfg.selection, progress, known)
            return SelectResult(selection, selection.source_of(source).read(selection.pair))

        return ThreadJob(work, label="Select pair")

    def finish(self, context, result: SelectResult):
        s, sel = _settings(context), result.selection
        a, b = sel.pair
        s.frame_a, s.frame_b = a, b
        s.selection_score = sel.score if sel.score is not None else 0.0
        score = f", score {sel.score:.3f}" if sel.score is not None else ""
        s.selection_info = f"{sel.method}{score}, thresholds {sel.thresholds_mode}, {sel.frame_count} frames"
        remember_selection(context.scene, sel, self._attempts)
        for slot, index in (("A", a), ("B", b)):
            image = load_frame_image(slot, index, result.frames[index])
            if not bpy.app.background:
                image.preview_ensure()
        self.report({"INFO"}, f"Pair: frames {a} and {b} ({s.selection_info})")
        return {"FINISHED"}


# ------------------------------------------------------------------------------------------ reconstruct
@dataclass
class ReconResult:
    folder: Path
    count: int
    intrinsics_source: str
    refined: bool
    warnings: list[str]
    """the reconstruction's (``Reconstruction.info``)"""
    pair: tuple[int, int]
    """the frames reconstructed"""
    rgb: list
    """their (H, W, 3) uint8 RGB"""
    tried: list[dict]
    """better-ranked pairs tried first that did not reconstruct: {"pair", "reason"} each"""


class CIPHER_OT_reconstruct(JobOperator, bpy.types.Operator):
    """Reconstruct frames A and B of the input into 3D Gaussians and cameras (in the reconstruction folder),
    and import them; when they are the selection's pair and do not reconstruct, the next-best pairs are tried"""
    bl_idname = "cipher.reconstruct"
    bl_label = "Reconstruct"
    bl_options = {"REGISTER", "UNDO"}

    def make_job(self, context):
        s = _settings(context)
        path, out, pair = _input(s), _recon_folder(s), _pair(s)
        pairs, overlay = pairs_to_try(context.scene, pair)
        refine = torch_available()
        cfg_run = run_config(s)
        base = cfg_run.reconstruction
        self._wanted_steps = base.refine_steps
        if not refine:
            base.refine_steps = 0

        def work(progress):
            from ..core.io.interlace import check_source
            from ..core.selection.pairs import first_reconstructed, resized_mask
            from ..core.splats.folder import intrinsics_from_transforms, write_reconstruction_with_frames
            from ..core.splats.reconstruct import reconstruct

            source, interlace = check_source(_frames(path), cfg_run.selection.interlace)

            def attempt(p):
                frames = source.read(p)
                rgb = [frames[p[0]], frames[p[1]]]
                h, w = rgb[0].shape[:2]
                # A dataset's images share the pinhole camera of its transforms.json (its video does not).
                exact = is_dataset(path) and source.images is not None
                k = intrinsics_from_transforms(path / "transforms.json", w, h) if exact else None
                cfg = dataclasses.replace(base, intrinsics=base.intrinsics or k)
                ignore = None if overlay is None else resized_mask(overlay, w, h)
                return rgb, cfg, reconstruct(rgb[0], rgb[1], cfg, progress, ignore=ignore)

            done, (rgb, cfg, rec), tried = first_reconstructed(pairs, attempt)
            extra = {"reconstruction": dataclasses.asdict(cfg), "intrinsics_source": rec.intrinsics_source,
                     "source": str(path), "source_frames": list(done), "interlace": interlace.to_json(),
                     **({"tried_first": tried} if tried else {})}
            if not refine:
                extra["skipped"] = "refinement and preview.png: torch is not installed"
            write_reconstruction_with_frames(rec, out, done, rgb, extra, with_preview=refine)
            return ReconResult(out, len(rec.gaussians), rec.intrinsics_source, refine, rec.info.warnings, done, rgb,
                               tried)

        return ThreadJob(work, label="Reconstruct")

    def finish(self, context, result: ReconResult):
        s = _settings(context)
        for t in result.tried:
            self.report({"WARNING"}, f"Frames {t['pair'][0]} and {t['pair'][1]} did not reconstruct: {t['reason']}")
        if result.tried:                                                 # the next-best pair stands in
            s.frame_a, s.frame_b = result.pair
            for slot, index, rgb in zip("AB", result.pair, result.rgb):
                load_frame_image(slot, index, rgb)
        imp.import_gaussians(result.folder / "gaussians.ply", imp.ImportOptions())
        note = "" if result.refined or not self._wanted_steps else (
            f"; no refinement and no preview.png: torch is not installed (install it: {torch_hint()})")
        self.report({"INFO"}, f"Reconstructed {result.count:,} Gaussians from frames {result.pair[0]} and "
                              f"{result.pair[1]} (intrinsics {result.intrinsics_source}) into {result.folder}{note}")
        for warning in result.warnings:
            self.report({"WARNING"}, warning[0].upper() + warning[1:])
        return {"FINISHED"}


# -------------------------------------------------------------------------------------------- compare
@dataclass
class CompareResult:
    evaluation: object
    means: np.ndarray
    recon_cameras: list
    true_cameras: list
    ply: Path


def _ground_truth(s) -> Path:
    path = abspath(s.compare_path)
    if path is None:
        candidate = abspath(s.input_path)
        if candidate is None or not is_dataset(candidate):
            raise ConfigError("set the ground-truth dataset folder first (the input is no dataset)")
        path = candidate
    if not is_dataset(path):
        raise InputError(f"{path} is no dataset: it has no transforms.json")
    return path


def _camera_object(name: str, frame, collection, tag: str):
    ob = imp.camera_object(name, frame, collection)
    ob[COMPARE_KEY] = ob.data[COMPARE_KEY] = tag
    return ob


def _remove_compare(tag: str) -> None:
    for ob in [ob for ob in bpy.data.objects if ob.get(COMPARE_KEY) == tag]:
        data = ob.data
        bpy.data.objects.remove(ob)
        if data is not None and data.users == 0:
            bpy.data.cameras.remove(data)


class CIPHER_OT_compare_ground_truth(JobOperator, bpy.types.Operator):
    """Measure the reconstruction against the dataset's ground truth: align it, colour the Gaussians by their
    distance to the true surface, add the true cameras, show the metrics"""
    bl_idname = "cipher.compare_ground_truth"
    bl_label = "Compare with Ground Truth"
    bl_options = {"REGISTER", "UNDO"}

    def make_job(self, context):
        s = _settings(context)
        dataset = _ground_truth(s)
        whole = s.compare_target == "map"
        if whole:
            folder = abspath(s.map_path)
            if folder is None:
                raise ConfigError("set the map folder first")
        else:
            folder = _recon_folder(s)
        ply = folder / ("map.ply" if whole else "gaussians.ply")
        for need in (ply, folder / "cameras.json"):
            if not need.is_file():
                raise InputError(f"{need}: missing ({'map the culvert' if whole else 'reconstruct'} first)")

        def work(progress):
            from ..core.io.cameras import read_cameras
            from ..core.evaluation.evaluate import evaluate
            from ..core.io.gaussians_ply import read_gaussians
            from ..core.mapping.measure import evaluate_map

            evaluation = evaluate_map(dataset, folder) if whole else evaluate(dataset, folder, progress=progress)
            if evaluation.point_errors is None:
                raise InputError(f"{dataset} has no gt_points.ply: no distance to the true surface")
            truth = read_cameras(dataset / "transforms.json")
            return CompareResult(evaluation, read_gaussians(ply).means, read_cameras(folder / "cameras.json"),
                                 [truth[i] for i in evaluation.frames], ply)

        return ThreadJob(work, label="Compare")

    def finish(self, context, result: CompareResult):
        from mathutils import Matrix

        s, ev = _settings(context), result.evaluation
        ply = result.ply.resolve()
        errors = np.asarray(ev.point_errors, np.float64)
        if len(errors) != len(result.means):
            raise InputError(f"the evaluation has {len(errors)} distances for {len(result.means)} Gaussians")
        ob = next(iter(imp.imported_objects(ply, "gaussians")), None)
        if ob is None:
            ob = imp.import_gaussians(ply, imp.ImportOptions()).object
        positions = np.empty(len(ob.data.vertices) * 3, np.float32)
        ob.data.vertices.foreach_get("co", positions)
        index = imported_indices(positions.reshape(-1, 3), result.means)  # checked before anything changes

        ob.matrix_world = Matrix(ev.sim3.matrix().tolist())
        colour_by_distance(ob, errors[index], s.distance_max)

        by_name = {c.name: c for c in result.recon_cameras}
        for cam in [c for c in imp.imported_objects(ply, "camera") if c.name.split(".")[0] in by_name]:
            cam.matrix_world = Matrix(ev.sim3.apply_c2w(by_name[cam.name.split(".")[0]].c2w).tolist())
        tag = str(result.ply.parent.resolve())
        _remove_compare(tag)
        collection = imp.scene_collection(COMPARE_COLLECTION, context.scene)
        slots = "AB" if len(result.true_cameras) == 2 else [""] * len(result.true_cameras)
        for slot, frame in zip(slots, result.true_cameras):
            _camera_object(f"true {slot} {frame.name}" if slot else f"true {frame.name}", frame, collection, tag)

        metrics = atomic.plain(ev.metrics)
        s.metrics_json = json.dumps(metrics)
        median = float(np.median(errors[index])) if len(index) else float("nan")
        frames = (f"frames {ev.frames[0]} and {ev.frames[1]}" if len(ev.frames) == 2 else
                  f"the map's {len(ev.frames)} cameras, frames {ev.frames[0]} to {ev.frames[-1]}")
        self.report({"INFO"}, f"Compared: median distance {median * 100:.2f} cm over {len(index):,} Gaussians; "
                              f"{frames}")
        return {"FINISHED"}


def metrics(scene) -> dict:
    """The metrics of the last comparison in ``scene`` ({} when none)."""
    try:
        return json.loads(scene.cipher.metrics_json) if scene.cipher.metrics_json else {}
    except ValueError:
        return {}


classes = (CIPHER_OT_select_pair, CIPHER_OT_reconstruct, CIPHER_OT_compare_ground_truth)

register, unregister = bpy.utils.register_classes_factory(classes)

