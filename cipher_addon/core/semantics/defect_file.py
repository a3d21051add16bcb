"""``defects.json``, the defect list of a semantic run: its writer and its reader (json only; no bpy).

Format ``cipher-defects-1`` (``write_defects``): one object ``{"format", "conventions", **meta, "defects": [...]}``,
one row per defect of ``fusion.defects`` without its member indices (``type``, ``distance_along_axis``,
``clock_hours``, ``extent_along_axis``, ``extent_around``, ``confidence``, ``gaussians``, ``centroid`` (3 floats,
the reconstruction's world), ``units``, ...); ``meta`` holds the file's ``units`` (``"m"`` or ``"baseline"``) and
``scale_m_per_unit`` (metres per reconstruction unit, or null) among others.

The reader (``read_defects``) also takes a bare list of such rows, and fills a missing number with NaN (the
extents and the count with 0); ``find_defects_json`` looks in a run or reconstruction folder and its parent.
``display_size`` is the radius of the sphere the add-on shows for a defect.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

from ..base import atomic
from ..base.errors import InputError

FORMAT = "cipher-defects-1"
DEFECTS_JSON = "defects.json"
MIN_SIZE = 0.02
"""Smallest displayed radius of a defect's sphere, reconstruction units."""


def write_defects(path: str | Path, found: list[dict], meta: dict | None = None) -> Path:
    """``defects.json`` (atomically): ``{"format", "conventions", **meta, "defects": [...]}`` without the member
    index arrays -> its path."""
    rows = [{k: v for k, v in e.items() if k != "members"} for e in found]
    doc = {"format": FORMAT,
           "conventions": "distance along the culvert axis from camera A's centre to the defect's centroid; clock "
                          "position looking along the direction of travel, 12 = camera A's up, 3 = right; extents "
                          "are 2nd-98th percentile spans of the defect's Gaussians; units: m when the scale is "
                          "known, else baselines (the distance between the two cameras); centroid in the "
                          "reconstruction's world",
           **(meta or {}), "defects": rows}
    return atomic.write_json(path, doc)


def find_defects_json(folder: Path) -> Path:
    """``defects.json`` in ``folder`` or its parent; ``InputError`` when neither has one."""
    for candidate in (folder / DEFECTS_JSON, folder.parent / DEFECTS_JSON):
        if candidate.is_file():
            return candidate
    raise InputError(f"No {DEFECTS_JSON} in {folder} or its parent (run `cipher run` with semantics)")


def _number(d: dict, key: str, where: str, default: float = math.nan) -> float:
    value = d.get(key)
    if value is None:
        return default
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise InputError(f"{where}: {key} must be a finite number, got {value!r}")
    return float(value)


def read_defects(path: Path) -> tuple[list[dict], dict]:
    """The defects of a ``defects.json`` -> ([{type, distance, clock, confidence, extent_along, extent_around,
    gaussians, centroid (3 floats), units}], the file's other top-level fields); ``InputError`` naming what is
    wrong when the file is not such a list. A missing number is NaN (shown as ``?``)."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(f"Cannot read {path}: {e}") from e
    except json.JSONDecodeError as e:
        raise InputError(f"{path} is not valid JSON: {e}") from e
    meta = {}
    if isinstance(doc, dict):
        rows = doc.get("defects")
        meta = {k: v for k, v in doc.items() if k != "defects"}
    else:
        rows = doc
    if not isinstance(rows, list):
        raise InputError(f"{path}: expected a list of defects (a 'defects' list), got {type(rows).__name__}")
    units = meta.get("units") if isinstance(meta.get("units"), str) else ""
    out = []
    for k, d in enumerate(rows):
        where = f"{path.name}: defect {k}"
        if not isinstance(d, dict):
            raise InputError(f"{where} is not an object")
        kind = d.get("type")
        if not isinstance(kind, str) or not kind:
            raise InputError(f"{where} has no type")
        c = d.get("centroid")
        if (not isinstance(c, (list, tuple)) or len(c) != 3
                or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in c)):
            raise InputError(f"{where}: centroid must be 3 finite numbers, got {c!r}")
        row_units = d.get("units", units)
        out.append({"type": kind, "distance": _number(d, "distance_along_axis", where),
                    "clock": _number(d, "clock_hours", where), "confidence": _number(d, "confidence", where),
                    "extent_along": _number(d, "extent_along_axis", where, 0.0),
                    "extent_around": _number(d, "extent_around", where, 0.0),
                    "gaussians": int(_number(d, "gaussians", where, 0.0)),
                    "centroid": tuple(float(v) for v in c),
                    "units": row_units if isinstance(row_units, str) else ""})
    return out, meta


def display_size(d: dict, meta: dict) -> float:
    """Radius of a defect's sphere in reconstruction units: half its larger extent (metric extents divided by
    the file's ``scale_m_per_unit``), at least ``MIN_SIZE``."""
    extent = max(d["extent_along"], d["extent_around"], 0.0)
    scale = meta.get("scale_m_per_unit")
    if d["units"] == "m" and isinstance(scale, (int, float)) and scale > 0:
        extent /= scale
    return max(extent / 2, MIN_SIZE)
