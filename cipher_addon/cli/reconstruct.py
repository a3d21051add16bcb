"""`cipher reconstruct`: two frames -> 3D Gaussians, cameras, depth maps and a preview (see ``splats.folder``)."""
from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

from ..core.base.errors import ConfigError, OutputExistsError
from ..core.base.progress import ProgressBar
from ..core.splats.folder import OUTPUTS, intrinsics_from_transforms, run_backend, write_reconstruction
from ..core.splats.reconstruct import ReconstructConfig, as_rgb, reconstruct


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("image_a", type=Path, help="first frame (PNG, JPEG ...)")
    parser.add_argument("image_b", type=Path, help="second frame, same size")
    parser.add_argument("--out", type=Path, required=True, help="output folder")
    cam = parser.add_mutually_exclusive_group()
    cam.add_argument("--intrinsics", help="fx,fy,cx,cy in pixels (pixel-centre convention)")
    cam.add_argument("--transforms", type=Path, help="transforms.json or cameras.json to take the intrinsics from")
    parser.add_argument("--refine-steps", type=int, default=ReconstructConfig.refine_steps,
                        help=f"refinement steps against the two frames, 0 for none (default "
                             f"{ReconstructConfig.refine_steps})")
    parser.add_argument("--backend", help='an external command instead of the built-in method, e.g. "python '
                                          'my_lsm.py {image_a} {image_b} {out}" (see the README for the contract)')
    parser.add_argument("--overwrite", action="store_true", help="replace an existing reconstruction in --out")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def parse_intrinsics(text: str) -> tuple[float, float, float, float]:
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        values = ()
    if len(values) != 4:
        raise ConfigError(f"--intrinsics must be four numbers fx,fy,cx,cy, got {text!r}")
    return values


def run(args: argparse.Namespace) -> int:
    if not args.overwrite and any((args.out / name).exists() for name in OUTPUTS):
        raise OutputExistsError(f"{args.out} already holds a reconstruction (use --overwrite to replace it)")
    if args.backend:
        produced = run_backend(args.backend, args.image_a, args.image_b, args.out)
        print(f"backend wrote {', '.join(produced)} into {args.out}")
        return 0
    rgb = [as_rgb(args.image_a), as_rgb(args.image_b)]
    h, w = rgb[0].shape[:2]
    if args.intrinsics:
        k = parse_intrinsics(args.intrinsics)
    elif args.transforms:
        k = intrinsics_from_transforms(args.transforms, w, h)
    else:
        k = None
    cfg = dataclasses.replace(ReconstructConfig(), intrinsics=k, refine_steps=args.refine_steps)
    rec = reconstruct(rgb[0], rgb[1], cfg, progress=None if args.quiet else ProgressBar())
    write_reconstruction(rec, args.out, (str(args.image_a), str(args.image_b)), rgb,
                         {"config": dataclasses.asdict(cfg), "intrinsics_source": rec.intrinsics_source})
    info = rec.info
    print(f"{len(rec.gaussians)} Gaussians from {info['inliers']} inlier matches; prior {info['prior']}; "
          f"intrinsics {rec.intrinsics_source} (f = {rec.K[0, 0]:.1f} px)")
    rms = info["pose_rms_deg"]
    print(f"pose uncertainty from the matches: rotation +-{rms['rotation']:.2f}, direction of travel "
          f"+-{rms['translation_direction']:.2f} degrees (RMS over resampled matches)")
    for warning in info["warnings"]:
        print(f"warning: {warning}")
    if rec.intrinsics_source == "default":
        print("the focal length could not be estimated from these frames (forward motion leaves it undetermined): "
              "a default field of view was used; pass --intrinsics or --transforms for metric shape")
    if info.get("refine_loss"):
        print(f"refinement loss {info['refine_loss'][0]:.4f} -> {info['refine_loss'][-1]:.4f}")
    print(f"wrote {args.out}/gaussians.ply, cameras.json, depth and confidence maps, preview.png")
    return 0
