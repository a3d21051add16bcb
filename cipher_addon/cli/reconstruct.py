"""`cipher reconstruct`: two frames -> 3D Gaussians, cameras, depth maps and a preview (see ``splats.folder``)."""
from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import cv2

from ..core.base.claim import refuse_overwriting_inputs
from ..core.base.errors import ConfigError, InputError, OutputExistsError
from ..core.base.progress import ProgressBar
from ..core.splats.folder import OUTPUTS, intrinsics_from_transforms, run_backend, write_reconstruction
from ..core.splats.reconstruct import as_rgb, reconstruct
from .options import add_config_arguments, config_from_args


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("image_a", type=Path, help="first frame (PNG, JPEG ...)")
    parser.add_argument("image_b", type=Path, help="second frame, same size")
    parser.add_argument("--out", type=Path, required=True, help="output folder")
    parser.add_argument("--transforms", type=Path, help="transforms.json or cameras.json to take the intrinsics "
                                                        "from (instead of --intrinsics)")
    parser.add_argument("--mask", type=Path, help="an image of the frames' size, non-zero on pixels that show no "
                                                  "scene in either frame (burnt-in text): no match, depth or Gaussian "
                                                  "comes from them")
    add_config_arguments(parser, ("reconstruction", "dense"))
    parser.add_argument("--backend", help='an external command instead of the built-in method, e.g. "python '
                                          'my_lsm.py {image_a} {image_b} {out}" (see the README for the contract)')
    parser.add_argument("--overwrite", action="store_true", help="replace an existing reconstruction in --out")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    refuse_overwriting_inputs(args.out, OUTPUTS, [args.image_a, args.image_b, args.transforms, args.mask])
    if not args.overwrite and any((args.out / name).exists() for name in OUTPUTS):
        raise OutputExistsError(f"{args.out} already holds a reconstruction (use --overwrite to replace it)")
    cfg = config_from_args(args).reconstruction
    if args.backend:
        produced = run_backend(args.backend, args.image_a, args.image_b, args.out, cfg.backend_timeout or None)
        print(f"backend wrote {', '.join(produced)} into {args.out}")
        return 0
    rgb = [as_rgb(args.image_a), as_rgb(args.image_b)]
    if args.transforms:
        if getattr(args, "reconstruction.intrinsics") is not None:
            raise ConfigError("give the intrinsics once: --intrinsics or --transforms")
        h, w = rgb[0].shape[:2]
        cfg.intrinsics = intrinsics_from_transforms(args.transforms, w, h)
    ignore = None
    if args.mask:
        image = cv2.imread(str(args.mask), cv2.IMREAD_GRAYSCALE)
        if image is None:
            raise InputError(f"cannot read the mask {args.mask} (missing, or not an image)")
        ignore = image > 0
    rec = reconstruct(rgb[0], rgb[1], cfg, progress=None if args.quiet else ProgressBar(), ignore=ignore)
    write_reconstruction(rec, args.out, (str(args.image_a), str(args.image_b)), rgb,
                         {"reconstruction": dataclasses.asdict(cfg), "intrinsics_source": rec.intrinsics_source})
    info = rec.info
    print(f"{len(rec.gaussians)} Gaussians from {info.inliers} inlier matches; prior {info.prior}; "
          f"intrinsics {rec.intrinsics_source} (f = {rec.K[0, 0]:.1f} px)")
    print(f"pose uncertainty from the matches: rotation +-{info.pose_rms_rotation_deg:.2f}, direction of travel "
          f"+-{info.pose_rms_direction_deg:.2f} degrees (RMS over resampled matches)")
    for warning in info.warnings:
        print(f"warning: {warning}")
    if rec.intrinsics_source == "default":
        print("the focal length could not be estimated from these frames (forward motion leaves it undetermined): "
              "a default field of view was used; pass --intrinsics or --transforms for metric shape")
    if info.refine_loss:
        print(f"refinement loss {info.refine_loss[0]:.4f} -> {info.refine_loss[-1]:.4f}")
    print(f"wrote {args.out}/gaussians.ply, cameras.json, depth and confidence maps, preview.png")
    return 0
