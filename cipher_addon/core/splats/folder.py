"""A reconstruction folder on disk, and the contract an external reconstruction command must meet.

Folder layout (written by ``write_reconstruction``; every file atomically):
- ``gaussians.ply``: the Gaussians, standard INRIA 3DGS PLY (``gaussians_ply``).
- ``cameras.json``: intrinsics (``fl_x fl_y cx cy w h``) and ``frames`` [A, B], each with ``file_path`` and
  ``transform_matrix`` (camera-to-world, Blender/OpenGL axes), as the dataset's ``transforms.json``.
- ``depth_a.npy``, ``depth_b.npy`` (H, W) float32 z-depth in the reconstruction's units (0 = none);
  ``confidence_a.npy``, ``confidence_b.npy`` (H, W) float32 in [0, 1].
- ``preview.png``: the frames, their depths, and a render from halfway between the cameras.
- ``reconstruction.json``: the configuration used, the numbers of the run (inliers, pipe fit, timings...).
- with ``write_reconstruction_with_frames`` (the add-on's Reconstruct): also the two frames, named as in a dataset's
  ``images/`` (``io.frames.frame_name``: ``frame_00012.png``), which ``cameras.json``'s ``file_path`` names.

External command (``--backend "command ..."``): the placeholders ``{image_a}``, ``{image_b}`` and ``{out}`` are
replaced by the two frames' paths and an empty folder; the command must exit with 0 after writing
``{out}/gaussians.ply`` and ``{out}/cameras.json`` as above (``cameras``: intrinsics with the image size ``w h``,
two frames; other files are kept when present, but never replace a file of the output folder that is no part of
a reconstruction) within ``ReconstructConfig.backend_timeout`` seconds.
"""
from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

import cv2
import numpy as np

from ..base import atomic
from ..io.cameras import read_cameras
from ..base.conventions import c2w_gl_to_w2c_cv, intrinsics_params, scale_intrinsics
from ..base.errors import InputError
from ..base.external import run_external, stops_as_interrupt
from ..io.frames import frame_name
from ..io.gaussians_ply import read_gaussians, write_gaussians
from ..geometry.two_view import ReconstructionError

OUTPUTS = ("gaussians.ply", "cameras.json", "depth_a.npy", "depth_b.npy", "confidence_a.npy", "confidence_b.npy",
           "preview.png", "reconstruction.json")


def intrinsics_from_transforms(path: str | Path, width: int, height: int) -> tuple[float, float, float, float]:
    """fx, fy, cx, cy for images of ``width`` x ``height`` from the first frame of a transforms.json or
    cameras.json (scaled when its ``w``, ``h`` differ; pixel-centre convention kept)."""
    cam = read_cameras(path)[0]
    K = scale_intrinsics(cam.K, width / cam.w, height / cam.h)
    return intrinsics_params(K)


def _depth_image(depth: np.ndarray) -> np.ndarray:
    valid = depth > 0
    top = np.percentile(depth[valid], 98) if valid.any() else 1.0
    img = cv2.applyColorMap(np.clip(depth / top * 255, 0, 255).astype(np.uint8), cv2.COLORMAP_TURBO)[..., ::-1]
    img[~valid] = 0
    return img


def preview(rec, rgb) -> np.ndarray:
    """(2H, 3W, 3) uint8 RGB: frames A and B, their depths, a render halfway between them and its depth."""
    from .render import render_gaussians

    h, w = rec.depth.shape[1:]
    rgb = [im if im.shape[:2] == (h, w) else cv2.resize(im, (w, h), interpolation=cv2.INTER_AREA) for im in rgb]
    c2w = rec.c2w_gl
    mid = c2w[0].copy()
    mid[:3, 3] = (c2w[0][:3, 3] + c2w[1][:3, 3]) / 2
    out = render_gaussians(rec.gaussians, rec.K, c2w_gl_to_w2c_cv(mid), w, h, with_features=False)
    view = (out["rgb"].clamp(0, 1).numpy() * 255).astype(np.uint8)
    top = np.hstack([rgb[0], rgb[1], view])
    bottom = np.hstack([_depth_image(rec.depth[0]), _depth_image(rec.depth[1]), _depth_image(out["depth"].numpy())])
    return np.vstack([top, bottom])


def write_reconstruction(rec, out: str | Path, names: tuple[str, str], rgb, extra: dict,
                         with_preview: bool = True) -> list[str]:
    """All of the folder layout above; ``extra`` goes into ``reconstruction.json`` with ``rec.info``. Without
    ``with_preview`` (the renderer needs torch) no ``preview.png``, and an older one is removed. -> the names of
    the files written."""
    out = Path(out)
    write_gaussians(out / "gaussians.ply", rec.gaussians)
    atomic.write_json(out / "cameras.json", rec.cameras_json(names))
    for i, tag in enumerate("ab"):
        atomic.write_npy(out / f"depth_{tag}.npy", rec.depth[i])
        atomic.write_npy(out / f"confidence_{tag}.npy", rec.confidence[i])
    if with_preview:
        atomic.write_png(out / "preview.png", preview(rec, rgb))
    else:
        (out / "preview.png").unlink(missing_ok=True)
    atomic.write_json(out / "reconstruction.json", {**extra, **rec.info.to_json()})
    return [name for name in OUTPUTS if with_preview or name != "preview.png"]


def write_reconstruction_with_frames(rec, out: str | Path, pair: tuple[int, int], rgb, extra: dict,
                                     with_preview: bool = True) -> list[str]:
    """``write_reconstruction`` into ``out`` (made when missing) with frames ``pair`` (their indices) beside it,
    ``rgb`` their (H, W, 3) uint8 images, as ``frame_name`` PNGs -> the names of the files written."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    names = tuple(frame_name(i) for i in pair)
    for name, image in zip(names, rgb):
        atomic.write_png(out / name, image)
    return [*names, *write_reconstruction(rec, out, names, rgb, extra, with_preview=with_preview)]


def run_backend(command: str, image_a: str | Path, image_b: str | Path, out: str | Path,
                timeout_s: float | None = None) -> list[str]:
    """Run an external reconstruction command (the contract above) into a temporary folder, check its outputs,
    then move them into ``out`` -> the names of the files it produced. ReconstructionError on failure, and when
    it ran longer than ``timeout_s`` seconds (None: no limit) or made a file other than ``OUTPUTS`` that ``out``
    already holds (a user's own file is never replaced). The temporary folder goes on any failure, Ctrl-C or
    SIGTERM included."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    with stops_as_interrupt(), tempfile.TemporaryDirectory(dir=out, prefix=".backend-") as tmp:
        run_external(command, {"image_a": str(image_a), "image_b": str(image_b), "out": tmp}, "the backend",
                     ReconstructionError, timeout_s=timeout_s)
        tmp = Path(tmp)
        for name in ("gaussians.ply", "cameras.json"):
            if not (tmp / name).is_file():
                raise ReconstructionError(f"the backend wrote no {name} (the contract needs gaussians.ply and "
                                          "cameras.json)")
        try:
            read_gaussians(tmp / "gaussians.ply")
            poses = read_cameras(tmp / "cameras.json")
        except InputError as e:
            raise ReconstructionError(f"the backend's output is malformed: {e}") from None
        if len(poses) != 2:
            raise ReconstructionError(f"the backend's cameras.json has {len(poses)} frames, not 2 (A then B)")
        produced = sorted(p.name for p in tmp.iterdir() if p.is_file())
        taken = [name for name in produced if name not in OUTPUTS and (out / name).exists()]
        if taken:
            raise ReconstructionError(f"the backend wrote {', '.join(taken)}, and {out} already holds a file of "
                                      "that name that is no part of a reconstruction: nothing was moved (remove "
                                      "it or choose another --out)")
        for name in produced:
            shutil.move(str(tmp / name), str(out / name))                 # same file system: a rename
    return produced
