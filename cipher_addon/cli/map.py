"""`cipher map`: the whole culvert from one video, a chain of informative pairs joined into one map."""
from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

from ..core.base.fields import field_docs, field_types
from ..core.base.progress import ProgressBar
from .options import METAVARS, add_config_arguments, config_from_args

NOMINAL = ("diameter", "width", "height")
"""The map settings given as plain flags (``--diameter``), the others as ``--map-...``."""


def _map_settings():
    from ..core.mapping.config import MapConfig

    return [f for f in dataclasses.fields(MapConfig) if not dataclasses.is_dataclass(field_types(MapConfig)[f.name])]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from ..core.mapping.config import MapConfig

    parser.add_argument("input", type=Path, help="video file, image folder, or dataset folder from cipher synth")
    parser.add_argument("--out", type=Path, required=True, help="output folder")
    docs, types = field_docs(MapConfig), field_types(MapConfig)
    group = parser.add_argument_group("map settings")
    for f in _map_settings():
        flag = f"--{f.name}" if f.name in NOMINAL else f"--map-{f.name.replace('_', '-')}"
        group.add_argument(flag, dest=f"map.{f.name}", type=types[f.name], default=None,
                           metavar=METAVARS[types[f.name]],
                           help=f"{docs[f.name]} (default {f.default})".replace("%", "%%"))
    add_config_arguments(parser, ("selection", "reconstruction", "dense"))
    parser.add_argument("--overwrite", action="store_true")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from ..core.mapping.config import MapConfig
    from ..core.mapping.job import run_map

    settings = config_from_args(args)
    cfg = MapConfig(selection=settings.selection, reconstruction=settings.reconstruction,
                    **{f.name: getattr(args, f"map.{f.name}") for f in _map_settings()
                       if getattr(args, f"map.{f.name}") is not None})
    result = run_map(args.input, args.out, cfg, overwrite=args.overwrite,
                     progress=None if args.quiet else ProgressBar())
    r = result.record
    ba = r["bundle_adjustment"]
    print(f"{len(r['pairs'])} pairs, {len(r['frames'])} frames, {r['gaussians']} Gaussians; unit: {r['unit']}")
    if "reprojection_px_after" in ba:
        print(f"bundle adjustment: {ba['tracks_built']} tracks, reprojection median "
              f"{ba['reprojection_px_before']['median']:.2f} px -> {ba['reprojection_px_after']['median']:.2f} px")
    ev = r.get("evaluation")
    if ev:
        scale = f", scale error {ev['scale_error_pct']:.2f} %" if "scale_error_pct" in ev else ""
        print(f"against the truth: trajectory error {ev['trajectory_error_pct_of_path']:.2f} % of the "
              f"{ev['path_length_m']:.1f} m path ({ev['trajectory_rmse_m']:.3f} m RMS), drift "
              f"{ev['drift_m_per_10m']:.3f} m per 10 m{scale}")
    inventory = r["defects"]
    if "unavailable" in inventory:
        print(f"no defect list: {inventory['unavailable']}")
    else:
        print(f"defects: {inventory['merged']} ({inventory['per_pair']} seen by the pairs, merged), distances in "
              f"{'metres' if r['metres_per_unit'] else r['unit']}; wall: {result.out / 'wall.png'}")
    truth = inventory.get("against_truth", {})
    if "matched" in truth:
        print(f"defects against the truth: {truth['matched']} of {truth['true']} found ({truth['found']} listed), "
              f"median error {_value(truth['axis_error_m_median'], 'm')} along the axis, "
              f"{_value(truth['clock_error_h_median'], 'h')} around")
    for what, why in r.get("unavailable", {}).items():
        print(f"not measured: {what}: {why}")
    for warning in result.warnings:
        print(f"warning: {warning}")
    print(f"map: {result.out / 'map.ply'}; report: {result.out / 'report.html'}")
    return 0


def _value(v: float | None, unit: str) -> str:
    return "n/a" if v is None else f"{v:.2f} {unit}"
