"""What an inspector reads of a map: the axis, the defect inventory (``inventory``), the unrolled wall
(``wall``) and the page that shows them (``report``). Writes ``defects.json``, ``defects/``, ``wall.png`` and
``report.html`` into the map's folder; returns the parts of ``map.json`` they add."""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from ..base import atomic
from ..geometry.align import Sim3
from ..io.gaussians import Gaussians
from .inventory import against_truth, describe, merge, pair_defects, write_inventory
from .report import WALL_PNG, marked_strip, write_report
from .wall import fit_axis, pair_axis_in_map, unroll

STRAIGHTNESS_WARNING = 0.1
"""the pairs' axes straying from the map's one straight axis by more than this fraction of the radius (RMS) is
said: the culvert bends, and the wall and the distances are developed around a straight line"""


def inspect_map(chain, to_map: list[Sim3], cameras: np.ndarray, gaussians: Gaussians, segmentation, cfg, out: Path,
                units: str, dataset=None, to_truth: Sim3 | None = None) -> tuple[dict, dict, list[str]]:
    """The axis, defects and wall of a map: ``chain`` (``chain.Chain``), each pair's similarity into the map (its
    unit included), the chosen cameras (N, 4, 4) c2w_gl in the map in frame order, the fused Gaussians, the chosen
    frames' ``inventory.segment_chosen`` (None: ``cfg.segmenter`` is off), the map's ``MapConfig``, ``units`` ('m'
    or 'baseline'); on a dataset (``io.dataset.DatasetFolder``) with ``to_truth`` (map -> truth) the defects are
    scored -> (the axis and wall record, the defects record, warnings)."""
    warnings, timings = [], {}
    pipes = [p.rec.info.pipe for p in chain.pairs]
    axis = fit_axis([pair_axis_in_map(p.rec.info.pipe_axis(), s) for p, s in zip(chain.pairs, to_map)], cameras,
                    pipes, [s.scale for s in to_map], gaussians.means.astype(float))
    if axis.straightness is not None and axis.straightness > STRAIGHTNESS_WARNING:
        warnings.append(f"the pairs' pipe axes stray {100 * axis.straightness:.0f} % of the radius from one "
                        "straight line: the culvert may bend; distances and the wall follow the straight line")
    along = axis.locate(cameras[:, :3, 3])[0]
    rows, groups, inventory = [], [], {}
    clock = time.perf_counter()
    if segmentation is None:
        inventory["unavailable"] = "map.segmenter is off"
    else:
        probs, source, timings["segmentation"] = segmentation
        if probs is None:
            inventory["unavailable"] = f"the frames could not be segmented: {source}"
            warnings.append(f"no defect list: {source}")
        else:
            found = [f for k, (p, s) in enumerate(zip(chain.pairs, to_map)) for f in pair_defects(k, p, probs, s)]
            groups = merge(found, axis, cfg.merge_gap * axis.radius)
            rows = [describe(g, axis, units) for g in groups]
            inventory.update(segmenter=source, per_pair=len(found), merged=len(rows))
    timings["defects"] = time.perf_counter() - clock
    if groups:
        write_inventory(rows, groups, chain.images, out, {"units": units, "frames": sorted(chain.images),
                                                        "segmenter": inventory["segmenter"]})
        inventory["defects"] = rows
    if dataset is not None and to_truth is not None and "unavailable" not in inventory:
        h, w = next(iter(chain.images.values())).shape[:2]
        inventory["against_truth"] = against_truth(rows, dataset, sorted(chain.images), (h, w), to_truth)
    clock = time.perf_counter()
    reach = axis.radius * 2                                                # the wall seen ahead of the last camera
    strip = unroll(axis, gaussians.means.astype(float), gaussians.colours, gaussians.opacities,
                   min(0.0, float(along.min())), float(along.max()) + reach)
    atomic.write_png(out / WALL_PNG, marked_strip(strip, rows, units))
    timings["wall"] = time.perf_counter() - clock
    wall = {"axis": {"origin": axis.origin.tolist(), "direction": axis.direction.tolist(), "up": axis.up.tolist(),
                     "shape": axis.shape, "radius": axis.radius, "half_right": axis.half_right,
                     "half_up": axis.half_up, "straightness": axis.straightness},
            "wall": {"file": WALL_PNG, "rows": int(strip.image.shape[0]), "columns": int(strip.image.shape[1]),
                     "pixel": strip.pixel, "start": strip.start, "covered": strip.covered},
            "timings_s": timings}
    return wall, inventory, warnings


def finish_report(out: Path, record: dict) -> Path:
    """``report.html`` of a map whose ``record`` (``map.json``) holds ``defects``."""
    return write_report(out, record, record["defects"].get("defects", []), out / WALL_PNG)
