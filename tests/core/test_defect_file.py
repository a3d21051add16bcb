"""``defects.json``: the writer and the reader are inverses, and a malformed file is one ``InputError`` naming the
problem (core/semantics/defect_file.py; the add-on's loading of it is in tests/blender/test_defects.py)."""
import json
import math

import numpy as np
import pytest

from cipher.cipher_addon.core.base.errors import InputError
from cipher.cipher_addon.core.semantics import defect_file as D

FOUND = [  # rows as fusion.defects gives them (``members``: the indices of the defect's Gaussians)
    {"type": "corrosion", "label": 3, "distance_along_axis": 1.25, "clock_hours": 3.5, "clock_deg": 105.0,
     "extent_along_axis": 0.4, "extent_around": 0.2, "extent_around_deg": 12.0, "units": "m", "confidence": 0.91,
     "gaussians": 120, "verified_gaussians": 80, "centroid": [0.5, 1.0, -0.25], "axis": "fitted pipe",
     "members": np.arange(120)},
    {"type": "pole", "label": 4, "distance_along_axis": 2.5, "clock_hours": 12.0, "clock_deg": 0.0,
     "extent_along_axis": 0.01, "extent_around": 0.005, "extent_around_deg": 1.0, "units": "m", "confidence": 0.75,
     "gaussians": 40, "verified_gaussians": 0, "centroid": [-0.3, 2.0, 0.4], "axis": "fitted pipe",
     "members": np.arange(120, 160)},
]
META = {"units": "m", "scale_m_per_unit": 0.5, "segmenter": "shipped", "frames": [3, 17]}


def test_written_defects_read_back(tmp_path):
    path = D.write_defects(tmp_path / D.DEFECTS_JSON, FOUND, META)
    doc = json.loads(path.read_text())
    assert doc["format"] == D.FORMAT and all("members" not in row for row in doc["defects"])

    (tmp_path / "recon").mkdir()
    assert D.find_defects_json(tmp_path) == D.find_defects_json(tmp_path / "recon") == path  # here or the parent
    rows, meta = D.read_defects(path)
    assert [r["type"] for r in rows] == ["corrosion", "pole"]
    for r, e in zip(rows, FOUND):
        assert (r["distance"], r["clock"], r["confidence"]) == (e["distance_along_axis"], e["clock_hours"],
                                                               e["confidence"])
        assert (r["extent_along"], r["extent_around"], r["gaussians"]) == (e["extent_along_axis"],
                                                                          e["extent_around"], e["gaussians"])
        assert r["centroid"] == tuple(e["centroid"]) and r["units"] == "m"
    assert {k: meta[k] for k in META} == META and meta["format"] == D.FORMAT and "conventions" in meta
    # the sphere: half the larger extent, metres -> reconstruction units; a tiny defect gets the smallest size
    assert D.display_size(rows[0], meta) == pytest.approx(0.4 / 0.5 / 2)
    assert D.display_size(rows[1], meta) == D.MIN_SIZE


def test_a_bare_list_without_numbers_reads_as_unknowns(tmp_path):
    path = tmp_path / "defects.json"
    path.write_text(json.dumps([{"type": "debris", "centroid": [0, 1, 2], "extent_along_axis": 0.3}]))
    (row,), meta = D.read_defects(path)
    assert meta == {} and row["units"] == "" and row["centroid"] == (0.0, 1.0, 2.0)
    assert all(math.isnan(row[k]) for k in ("distance", "clock", "confidence"))
    assert (row["extent_around"], row["gaussians"]) == (0.0, 0)
    assert D.display_size(row, meta) == pytest.approx(0.15)  # baseline units: not rescaled


@pytest.mark.parametrize("content, message", [
    (b"{not json", "not valid JSON"),
    (b"\xff\xfe not text", "Cannot read"),
    (json.dumps({"defects": {"type": "pole"}}).encode(), "expected a list of defects"),
    (json.dumps([1, 2]).encode(), "defect 0 is not an object"),
    (json.dumps([{"centroid": [0, 1, 2]}]).encode(), "defect 0 has no type"),
    (json.dumps({"defects": [{"type": "pole", "centroid": [0, 1, 2]}, {"type": "pole", "centroid": [0, 1]}]}).encode(),
     "defect 1: centroid must be 3 finite numbers"),
    (json.dumps([{"type": "pole", "centroid": [0, True, 2]}]).encode(), "centroid must be 3 finite numbers"),
    (json.dumps([{"type": "pole", "centroid": [0, 1, 2], "confidence": "high"}]).encode(), "confidence must be"),
    (json.dumps([{"type": "pole", "centroid": [0, 1, 2], "gaussians": False}]).encode(), "gaussians must be"),
    (b'[{"type": "pole", "centroid": [0, 1, 2], "clock_hours": NaN}]', "clock_hours must be a finite number"),
])
def test_a_malformed_file_is_an_input_error_naming_the_problem(tmp_path, content, message):
    path = tmp_path / "defects.json"
    path.write_bytes(content)
    with pytest.raises(InputError, match=message):
        D.read_defects(path)


def test_no_defects_file_in_the_folder_or_its_parent(tmp_path):
    (tmp_path / "a" / "b").mkdir(parents=True)
    (tmp_path / "defects.json").write_text("[]")  # two levels up: not looked at
    with pytest.raises(InputError, match="No defects.json in .*b or its parent"):
        D.find_defects_json(tmp_path / "a" / "b")
