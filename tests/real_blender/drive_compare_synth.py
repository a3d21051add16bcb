"""A dataset written by a real ``blender`` against the bpy module's dataset of the same arguments (.ci/real-blender).

    python drive_compare_synth.py BLENDER_DATASET BPY_DATASET [--json OUT.json]   # exit 1 when the truth differs
    python drive_compare_synth.py --summary OUT.json                              # one line from that file

The truth must agree: the scene (``scene.json`` but ``BUILD_KEYS``), intrinsics and poses to 1e-9, the true
surface samples byte for byte, the depth maps' valid pixels exactly and their depths to ``DEPTH_REL_TOL``, the
label and instance maps on all but ``EDGE_PIXELS`` of the pixels. The pixels of the frames and of the video are
measured (PSNR, mean and largest difference), not judged: another Blender version renders other noise.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import cv2
import numpy as np

from cipher.cipher_addon.core.evaluation.metrics import psnr

POSE_TOL = 1e-9
"""Largest difference of an intrinsic or pose entry (pixels, metres, unitless rotation): both are numpy's."""
DEPTH_REL_TOL = 1e-3
"""Largest z-depth difference on pixels both renders see, relative to the depth. Measured between Blender 4.3.2
and 5.0.1: most pixels bit-identical, the worst 3e-4 (5 mm at 16 m) where the walls graze the view ray at the far
end and the depth changes by metres from one pixel to the next, so a rasteriser's 1/500 pixel moves it."""
EDGE_PIXELS = 1e-3
"""Largest fraction of pixels whose label or instance id may differ (a silhouette's pixel centre on the edge)."""
INTRINSICS = ("fl_x", "fl_y", "cx", "cy", "w", "h")
BUILD_KEYS = ("software", "rendering")
"""``scene.json`` entries that say what the build had and chose (versions, denoiser), not what the scene is."""


def _read(path: Path):
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise SystemExit(f"cannot read {path}")
    return image


def _video_frames(path: Path) -> list[np.ndarray]:
    capture = cv2.VideoCapture(str(path))
    frames = []
    while True:
        ok, frame = capture.read()
        if not ok:
            return frames
        frames.append(frame)


def _pixels(pairs) -> dict:
    """8-bit image pairs -> their PSNR (dB), mean and largest absolute difference (0-255) over all of them."""
    a = np.stack([p for p, _ in pairs]).astype(np.float64)
    b = np.stack([q for _, q in pairs]).astype(np.float64)
    diff = np.abs(a - b)
    return {"psnr_db": psnr(a.reshape(-1, a.shape[-2], a.shape[-1]) / 255.0,
                            b.reshape(-1, b.shape[-2], b.shape[-1]) / 255.0),
            "mean_abs": float(diff.mean()), "max_abs": float(diff.max()),
            "equal_fraction": float(np.all(diff == 0, axis=-1).mean())}


def compare(real: Path, module: Path) -> dict:
    """-> {"checks": {name: (passed, what was measured)}, "pixels": {...}, "build": {...}}"""
    checks = {}
    scenes = [json.loads((d / "scene.json").read_text()) for d in (real, module)]
    differing = sorted(k for k in set(scenes[0]) | set(scenes[1])
                       if k not in BUILD_KEYS and scenes[0].get(k) != scenes[1].get(k))
    checks["scene.json"] = (not differing, f"differs in {differing}" if differing else f"equal but {BUILD_KEYS}")
    tfs = [json.loads((d / "transforms.json").read_text()) for d in (real, module)]
    for name, a, b in (("intrinsics", tfs[0], tfs[1]), ("video intrinsics", tfs[0]["video"], tfs[1]["video"])):
        worst = max(abs(a[k] - b[k]) for k in INTRINSICS)
        checks[name] = (worst <= POSE_TOL, f"largest difference {worst:.3g}")
    if len(tfs[0]["frames"]) != len(tfs[1]["frames"]):
        checks["poses"] = (False, f"{len(tfs[0]['frames'])} frames against {len(tfs[1]['frames'])}")
        return {"checks": checks}
    frames = list(zip(tfs[0]["frames"], tfs[1]["frames"]))
    worst = max(float(np.abs(np.subtract(f["transform_matrix"], g["transform_matrix"])).max()) for f, g in frames)
    checks["poses"] = (worst <= POSE_TOL, f"largest difference {worst:.3g}")
    same_ply = (real / "gt_points.ply").read_bytes() == (module / "gt_points.ply").read_bytes()
    checks["gt_points.ply"] = (same_ply, "byte-identical" if same_ply else "differs")

    depth = [(np.load(real / f["depth_file_path"]), np.load(module / g["depth_file_path"])) for f, g in frames]
    valid_differs = sum(int(((a > 0) != (b > 0)).sum()) for a, b in depth)
    both = [(a[(a > 0) & (b > 0)], b[(a > 0) & (b > 0)]) for a, b in depth]
    worst = max(float((np.abs(a - b) / b).max(initial=0.0)) for a, b in both)
    worst_m = max(float(np.abs(a - b).max(initial=0.0)) for a, b in both)
    equal = sum(int((a == b).sum()) for a, b in both) / max(sum(a.size for a, _ in both), 1)
    checks["depth"] = (valid_differs == 0 and worst <= DEPTH_REL_TOL,
                       f"valid pixels differ at {valid_differs}; depth by at most {worst:.2g} of it "
                       f"({worst_m * 1000:.2f} mm), {equal:.1%} of the pixels bit-identical")
    pixels = sum(a.size for a, _ in depth)
    for key in ("mask_path", "instance_path"):
        differ = sum(int((_read(real / f[key]) != _read(module / g[key])).sum()) for f, g in frames)
        checks[key.split("_")[0] + "s"] = (differ <= EDGE_PIXELS * pixels, f"{differ} of {pixels} pixels differ")

    images = [(_read(real / f["file_path"]), _read(module / g["file_path"])) for f, g in frames]
    videos = list(zip(*(_video_frames(d / "video.mp4") for d in (real, module))))
    build = {k: scenes[0]["software"].get(k) for k in ("blender", "python", "numpy", "opencv", "pyav")}
    build["rendering"] = scenes[0].get("rendering")
    return {"checks": checks, "pixels": {"frames": _pixels(images), "video": _pixels(videos) if videos else None},
            "build": build, "reference": {"blender": scenes[1]["software"].get("blender"),
                                          "rendering": scenes[1].get("rendering")}}


def summary(result: dict) -> str:
    failed = [name for name, (passed, _) in result["checks"].items() if not passed]
    truth = "truth agrees" if not failed else f"truth DIFFERS: {', '.join(failed)}"
    pix = result.get("pixels", {})
    shown = [f"{what} PSNR {p['psnr_db']:.1f} dB, mean |d| {p['mean_abs']:.2f}, max {p['max_abs']:.0f}"
             for what, p in pix.items() if p]
    def blender(build: dict) -> str:
        denoiser = (build.get("rendering") or {}).get("denoiser")
        return f"Blender {build.get('blender')}" + (f" {denoiser}" if denoiser else "")

    return (f"{result['engine']}: {truth}; {'; '.join(shown)} (0-255; {blender(result.get('build', {}))} against "
            f"{blender(result.get('reference', {}))})")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("datasets", nargs="*", type=Path, help="the real Blender's dataset, the bpy module's")
    parser.add_argument("--json", type=Path, help="write the measurements here")
    parser.add_argument("--summary", type=Path, help="print the one-line summary of a --json file and exit")
    args = parser.parse_args()
    if args.summary:
        print("  " + summary(json.loads(args.summary.read_text())))
        return 0
    if len(args.datasets) != 2:
        parser.error("give two datasets")
    real, module = args.datasets
    result = {"engine": json.loads((module / "scene.json").read_text())["config"]["render"]["engine"],
              **compare(real, module)}
    for name, (passed, what) in result["checks"].items():
        print(f"{'ok  ' if passed else 'FAIL'} {name}: {what}")
    for what, p in result.get("pixels", {}).items():
        if p:
            print(f"     {what}: {json.dumps(p)}")
    if args.json:
        args.json.write_text(json.dumps(result, indent=1))
    print(summary(result))
    return 0 if all(passed for passed, _ in result["checks"].values()) else 1


if __name__ == "__main__":
    sys.exit(main())
