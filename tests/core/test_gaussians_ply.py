"""3DGS PLY reading and writing, checked against a real splat file parsed independently, hand-built layouts, files
in the wild and malformed files."""
import os
import re
from pathlib import Path

import numpy as np
import pytest

from cipher.cipher_addon.core.base import atomic
from cipher.cipher_addon.core.io import ply
from cipher.cipher_addon.core.base.errors import InputError
from cipher.cipher_addon.core.io.gaussians import SH_C0, Gaussians
from cipher.cipher_addon.core.io.gaussians_ply import read_gaussians, write_gaussians

DONUT = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "real" / "gaussians_sh0" / "donut_fused.ply"
STANDARD_SH0 = ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2", "opacity",
                "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"]


def raw_parse(path):
    """Minimal independent parse of a binary little-endian float/uchar-only PLY: (vertex count, property names,
    structured array of the raw file values)."""
    blob = Path(path).read_bytes()
    end = blob.index(b"end_header\n") + len(b"end_header\n")
    lines = blob[:end].decode().splitlines()
    assert lines[0] == "ply" and lines[1] == "format binary_little_endian 1.0"
    count = int(next(ln.split()[2] for ln in lines if ln.startswith("element vertex")))
    types = {"float": "<f4", "uchar": "u1", "double": "<f8", "ushort": "<u2", "int": "<i4"}
    props = [(ln.split()[2], types[ln.split()[1]]) for ln in lines if ln.startswith("property")]
    return count, [p for p, _ in props], np.frombuffer(blob[end:], dtype=np.dtype(props), count=count)


def random_gaussians(n=50, degree=2, features=5, seed=0):
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(n, 4))
    return Gaussians(
        means=rng.normal(size=(n, 3)).astype(np.float32),
        scales=np.exp(rng.uniform(-6, 0, (n, 3))).astype(np.float32),
        rotations=(q / np.linalg.norm(q, axis=1, keepdims=True)).astype(np.float32),
        opacities=rng.uniform(0.01, 0.99, n).astype(np.float32),
        sh=rng.normal(size=(n, (degree + 1) ** 2, 3)).astype(np.float32),
        features=rng.normal(size=(n, features)).astype(np.float32) if features else None,
    )


def assert_same(a: Gaussians, b: Gaussians, maxulp=2):
    """Bit-identical where no conversion happens; float32 rounding where logit/log/normalisation do."""
    for name in ("means", "sh"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    for name in ("opacities", "scales", "rotations"):
        assert getattr(a, name).dtype == getattr(b, name).dtype == np.float32, name
    np.testing.assert_array_max_ulp(a.rotations, b.rotations, maxulp=maxulp)
    # The file stores logit(o) and log(s) as float32: rounding those by at most one unit in the last place
    # (2^-23 relative) moves o by o(1-o)|logit o| 2^-23 and s by s|log s| 2^-23, then o and s round to float32.
    o, s = a.opacities.astype(np.float64), a.scales.astype(np.float64)
    tol_o = o * (1 - o) * np.abs(np.log(o / (1 - o))) * 2.0 ** -23 + maxulp * np.spacing(a.opacities)
    tol_s = s * np.abs(np.log(s)) * 2.0 ** -23 + maxulp * np.spacing(a.scales)
    assert np.all(np.abs(b.opacities - o) <= tol_o), "opacities"
    assert np.all(np.abs(b.scales - s) <= tol_s), "scales"
    if a.features is None:
        assert b.features is None
    else:
        np.testing.assert_array_equal(a.features, b.features)
    assert sorted(a.extra) == sorted(b.extra)  # normals come back first, from their standard place
    for name in a.extra:
        assert a.extra[name].dtype == b.extra[name].dtype, name
        np.testing.assert_array_equal(a.extra[name], b.extra[name], err_msg=name)


def header_ply(props, n, fmt="binary_little_endian", extra_lines=()):
    lines = ["ply", f"format {fmt} 1.0", *extra_lines, f"element vertex {n}"]
    lines += [f"property {t} {p}" for p, t in props]
    return ("\n".join(lines + ["end_header"]) + "\n").encode()


def table(props, rows, order="<"):
    codes = {"float": "f4", "float32": "f4", "double": "f8", "uchar": "u1", "uint8": "u1", "int": "i4"}
    dtype = np.dtype([(p, order + codes[t]) for p, t in props])
    out = np.empty(len(rows), dtype)
    for i, r in enumerate(rows):
        out[i] = tuple(r)
    return out.tobytes()


GAUSS_PROPS = [("x", "float"), ("y", "float"), ("z", "float"), ("f_dc_0", "float"), ("f_dc_1", "float"),
               ("f_dc_2", "float"), ("opacity", "float"), ("scale_0", "float"), ("scale_1", "float"),
               ("scale_2", "float"), ("rot_0", "float"), ("rot_1", "float"), ("rot_2", "float"), ("rot_3", "float")]
GAUSS_ROWS = [[1, 2, 3, 0.1, 0.2, 0.3, 0.0, 0.0, np.log(2), -1.0, 2, 0, 0, 0],
              [-1, 0, 0.5, -0.1, 0, 0.5, 2.0, -3.0, -3.0, -3.0, 0, 0, 0.6, 0.8]]


def check_gauss_rows(g):
    """What GAUSS_ROWS mean, worked out by hand."""
    assert len(g) == 2 and g.sh_degree == 0 and g.features is None
    np.testing.assert_allclose(g.means, [[1, 2, 3], [-1, 0, 0.5]], rtol=1e-7)
    np.testing.assert_allclose(g.opacities, [0.5, 1 / (1 + np.exp(-2.0))], rtol=1e-6)
    np.testing.assert_allclose(g.scales, [[1, 2, np.exp(-1)], [np.exp(-3)] * 3], rtol=1e-6)
    np.testing.assert_allclose(g.rotations, [[1, 0, 0, 0], [0, 0, 0.6, 0.8]], rtol=1e-6, atol=1e-7)


# ---------------------------------------------------------------------------------------------- the real file


@pytest.fixture(scope="module")
def donut():
    assert DONUT.exists(), f"the real splat file is missing: {DONUT}"
    return read_gaussians(DONUT)


def test_real_file_values_match_an_independent_parse(donut):
    count, names, raw = raw_parse(DONUT)
    assert count == 45624 == len(donut)
    assert names == [p for p in STANDARD_SH0 if not p.startswith("n")]  # SH degree 0, no normals
    assert donut.sh_degree == 0 and donut.features is None and donut.extra == {}
    assert np.all((donut.opacities > 0) & (donut.opacities < 1))
    assert np.all(donut.scales > 0)
    np.testing.assert_allclose(np.linalg.norm(donut.rotations, axis=1), 1.0, atol=1e-6)
    np.testing.assert_array_equal(donut.means, np.stack([raw["x"], raw["y"], raw["z"]], 1))
    np.testing.assert_array_equal(donut.sh[:, 0], np.stack([raw[f"f_dc_{c}"] for c in range(3)], 1))
    np.testing.assert_allclose(donut.opacities, 1 / (1 + np.exp(-raw["opacity"].astype(np.float64))), rtol=1e-6)
    np.testing.assert_allclose(donut.scales, np.exp(np.stack([raw[f"scale_{i}"] for i in range(3)], 1)
                                                    .astype(np.float64)), rtol=1e-6)
    q = np.stack([raw[f"rot_{i}"] for i in range(4)], 1).astype(np.float64)
    np.testing.assert_allclose(donut.rotations, q / np.linalg.norm(q, axis=1, keepdims=True), rtol=1e-5, atol=1e-7)


def test_real_file_round_trip(donut, tmp_path):
    out = tmp_path / "donut.ply"
    write_gaussians(out, donut)
    again = read_gaussians(out)
    assert_same(donut, again, maxulp=1)
    count, names, raw = raw_parse(out)
    assert count == 45624 and names == STANDARD_SH0
    assert out.stat().st_size == len(out.read_bytes().split(b"end_header\n")[0]) + 11 + 45624 * 17 * 4
    assert np.all(raw["nx"] == 0) and np.all(raw["nz"] == 0)
    # the stored values themselves survive: the logits and log-scales written equal the original ones to rounding
    _, _, orig = raw_parse(DONUT)
    np.testing.assert_allclose(raw["opacity"], orig["opacity"], rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(raw["scale_1"], orig["scale_1"], rtol=1e-6)
    # a second round trip drifts no further than float32 rounding either
    write_gaussians(tmp_path / "again.ply", again)
    assert_same(donut, read_gaussians(tmp_path / "again.ply"), maxulp=2)


# ---------------------------------------------------------------------------------------------- round trips, layout


def test_random_sh2_with_features_and_extras_round_trip(tmp_path):
    g = random_gaussians(n=200, degree=2, features=7)
    g.extra = {"label": np.arange(200).astype(np.uint8), "weight": np.linspace(0, 1, 200),
               "nx": np.full(200, 0.5, np.float32), "ny": np.zeros(200, np.float32),
               "nz": np.ones(200, np.float32)}
    write_gaussians(tmp_path / "g.ply", g)
    back = read_gaussians(tmp_path / "g.ply")
    assert back.sh.shape == (200, 9, 3) and back.features.shape == (200, 7)
    assert_same(g, back)
    _, names, raw = raw_parse(tmp_path / "g.ply")
    assert names == (["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"]
                     + [f"f_rest_{i}" for i in range(24)] + ["opacity", "scale_0", "scale_1", "scale_2",
                     "rot_0", "rot_1", "rot_2", "rot_3"] + [f"semantic_{j}" for j in range(7)] + ["label", "weight"])
    assert raw.dtype["label"] == np.uint8 and raw.dtype["weight"] == np.float64
    np.testing.assert_array_equal(raw["nx"], 0.5)  # the normals go in their standard place


def test_f_rest_is_channel_major(tmp_path):
    n, k = 3, 9
    g = random_gaussians(n=n, degree=2, features=0)
    for c in range(3):
        for j in range(k):
            g.sh[:, j, c] = 100 * c + j + 1000 * np.arange(n)
    write_gaussians(tmp_path / "g.ply", g)
    _, names, raw = raw_parse(tmp_path / "g.ply")
    expected_rest = [1, 2, 3, 4, 5, 6, 7, 8, 101, 102, 103, 104, 105, 106, 107, 108,
                     201, 202, 203, 204, 205, 206, 207, 208]
    for i in range(n):
        assert [raw[f"f_rest_{m}"][i] for m in range(24)] == [v + 1000 * i for v in expected_rest]
        assert [raw[f"f_dc_{c}"][i] for c in range(3)] == [0 + 1000 * i, 100 + 1000 * i, 200 + 1000 * i]
    np.testing.assert_array_equal(read_gaussians(tmp_path / "g.ply").sh, g.sh)


def test_stored_conventions_logit_log_quaternion(tmp_path):
    g = random_gaussians(n=2, degree=0, features=0)
    g.opacities[:] = [0.5, 0.25]
    g.scales[:] = [[1, np.e, 0.5], [2, 3, 4]]
    g.rotations[:] = [[1, 0, 0, 0], [0, 0.6, 0, 0.8]]
    write_gaussians(tmp_path / "g.ply", g)
    _, _, raw = raw_parse(tmp_path / "g.ply")
    np.testing.assert_allclose(raw["opacity"], [0.0, np.log(0.25 / 0.75)], atol=1e-6)
    np.testing.assert_allclose(raw["scale_1"], [1.0, np.log(3)], rtol=1e-6)
    np.testing.assert_allclose(raw["scale_2"], [np.log(0.5), np.log(4)], rtol=1e-6)
    assert [raw[f"rot_{i}"][1] for i in range(4)] == [0, np.float32(0.6), 0, np.float32(0.8)]


def test_opacity_0_and_1_and_zero_scales_stay_finite(tmp_path):
    g = random_gaussians(n=3, degree=0, features=0)
    g.opacities[:] = [0.0, 1.0, 0.5]
    g.scales[0] = 0.0
    write_gaussians(tmp_path / "g.ply", g)
    _, _, raw = raw_parse(tmp_path / "g.ply")
    assert np.all(np.isfinite(raw["opacity"])) and np.all(np.isfinite(raw["scale_0"]))
    assert raw["opacity"][0] < -15 and raw["opacity"][1] > 15
    back = read_gaussians(tmp_path / "g.ply")
    assert back.opacities[0] < 1e-6 and back.opacities[1] > 1 - 1e-6 and back.opacities[2] == 0.5
    assert np.all(back.scales[0] > 0) and np.all(back.scales[0] < 1e-9)


def test_empty_and_invalid_gaussians(tmp_path):
    g = random_gaussians(n=0, degree=1, features=3)
    write_gaussians(tmp_path / "empty.ply", g)
    back = read_gaussians(tmp_path / "empty.ply")
    assert len(back) == 0 and back.sh.shape == (0, 4, 3) and back.features.shape == (0, 3)
    bad = random_gaussians(n=4)
    bad.scales[0, 0] = -1
    with pytest.raises(ValueError, match="scales"):
        write_gaussians(tmp_path / "bad.ply", bad)
    bad = random_gaussians(n=4)
    bad.extra = {"f_rest_3": np.zeros(4, np.float32)}
    with pytest.raises(ValueError, match="clashes"):
        write_gaussians(tmp_path / "bad.ply", bad)
    bad.extra = {"two words": np.zeros(4, np.float32)}
    with pytest.raises(ValueError, match="PLY property name"):
        write_gaussians(tmp_path / "bad.ply", bad)
    assert not (tmp_path / "bad.ply").exists()


# ---------------------------------------------------------------------------------------------- files in the wild


def test_wild_binary_rgb_colours_extra_fields_comments_doubles_and_a_face_element(tmp_path):
    props = ([(p, "double" if p in ("x", "opacity") else "float32") for p, _ in GAUSS_PROPS if not p.startswith("f_dc")]
             + [("red", "uchar"), ("green", "uchar"), ("blue", "uchar"), ("confidence", "float"), ("id", "int")])
    rows = [[*r[:3], *r[6:], 255, 0, 51, 0.75, 7] for r in GAUSS_ROWS]
    head = header_ply(props, 2, extra_lines=["comment made by some tool", "obj_info whatever"])
    head = head.replace(b"end_header\n", b"element face 1\nproperty list uchar int vertex_indices\nend_header\n")
    path = tmp_path / "wild.ply"
    path.write_bytes(head + table(props, rows) + bytes([3]) + np.array([0, 1, 0], "<i4").tobytes())
    g = read_gaussians(path)
    check_gauss_rows(g)
    np.testing.assert_allclose(g.colours, [[1, 0, 0.2]] * 2, atol=1e-6)
    np.testing.assert_allclose(g.sh[0, 0], [0.5 / SH_C0, -0.5 / SH_C0, (0.2 - 0.5) / SH_C0], rtol=1e-6)
    assert list(g.extra) == ["confidence", "id"]  # rgb was turned into the DC term, unknown fields kept
    assert g.extra["id"].dtype == np.int32 and list(g.extra["id"]) == [7, 7]
    write_gaussians(tmp_path / "out.ply", g)
    assert raw_parse(tmp_path / "out.ply")[1][-2:] == ["confidence", "id"]
    assert_same(g, read_gaussians(tmp_path / "out.ply"))


def test_wild_rgb_next_to_f_dc_is_kept_as_extra(tmp_path):
    props = GAUSS_PROPS + [("red", "uchar"), ("green", "uchar"), ("blue", "uchar")]
    path = tmp_path / "both.ply"
    path.write_bytes(header_ply(props, 2) + table(props, [r + [1, 2, 3] for r in GAUSS_ROWS]))
    g = read_gaussians(path)
    np.testing.assert_allclose(g.sh[:, 0], [[0.1, 0.2, 0.3], [-0.1, 0, 0.5]], rtol=1e-6)
    assert list(g.extra) == ["red", "green", "blue"] and list(g.extra["blue"]) == [3, 3]


def test_wild_ascii_big_endian_reordered_and_element_before_vertices(tmp_path):
    props = GAUSS_PROPS[::-1]  # any property order
    text = "\n".join(" ".join(repr(float(v)) for v in r[::-1]) for r in GAUSS_ROWS)
    (tmp_path / "a.ply").write_bytes(header_ply(props, 2, fmt="ascii") + text.encode() + b"\n")
    check_gauss_rows(read_gaussians(tmp_path / "a.ply"))
    (tmp_path / "b.ply").write_bytes(header_ply(GAUSS_PROPS, 2, fmt="binary_big_endian")
                                     + table(GAUSS_PROPS, GAUSS_ROWS, order=">"))
    check_gauss_rows(read_gaussians(tmp_path / "b.ply"))
    head = b"ply\nformat binary_little_endian 1.0\nelement camera 2\nproperty float fx\nproperty uchar k\n"
    head += header_ply(GAUSS_PROPS, 2)[len(b"ply\nformat binary_little_endian 1.0\n"):]
    (tmp_path / "c.ply").write_bytes(head + b"\x00" * 10 + table(GAUSS_PROPS, GAUSS_ROWS))
    check_gauss_rows(read_gaussians(tmp_path / "c.ply"))


def test_zero_quaternion_reads_as_identity(tmp_path):
    rows = [r[:] for r in GAUSS_ROWS]
    rows[0][10:14] = [0, 0, 0, 0]
    (tmp_path / "q.ply").write_bytes(header_ply(GAUSS_PROPS, 2) + table(GAUSS_PROPS, rows))
    assert list(read_gaussians(tmp_path / "q.ply").rotations[0]) == [1, 0, 0, 0]


def test_point_files_still_round_trip(tmp_path):
    pts = np.random.default_rng(1).normal(size=(10, 3)).astype(np.float32)
    ply.write_points(tmp_path / "p.ply", pts, -pts, label=np.arange(10, dtype=np.uint8),
                     instance=np.arange(10, dtype=np.uint16) * 300)
    back = ply.read_points(tmp_path / "p.ply")
    assert list(back) == ["x", "y", "z", "nx", "ny", "nz", "label", "instance"]
    np.testing.assert_array_equal(np.stack([back["x"], back["y"], back["z"]], 1), pts)
    assert back["instance"].dtype == np.uint16 and back["instance"][9] == 2700
    with pytest.raises(InputError, match="missing vertex properties opacity"):
        read_gaussians(tmp_path / "p.ply")  # a point cloud is not a splat file


# ---------------------------------------------------------------------------------------------- malformed input


def good_bytes():
    return header_ply(GAUSS_PROPS, 2) + table(GAUSS_PROPS, GAUSS_ROWS)


MALFORMED = {
    "truncated": (good_bytes()[:-5], r"truncated PLY: 2 vertex rows need 112 bytes of data, the file holds 107"),
    "header only": (header_ply(GAUSS_PROPS, 2), "truncated PLY"),
    "bad magic": (b"plx\n" + good_bytes()[4:], "not a PLY file"),
    "binary garbage": (bytes(range(256)) * 4, "not a PLY file"),
    "empty": (b"", "not a PLY file"),
    "missing x": (header_ply(GAUSS_PROPS[1:], 2) + table(GAUSS_PROPS[1:], [r[1:] for r in GAUSS_ROWS]),
                  "missing vertex properties x$"),
    "missing several": (header_ply(GAUSS_PROPS[:6], 1) + table(GAUSS_PROPS[:6], [GAUSS_ROWS[0][:6]]),
                        "missing vertex properties opacity scale_0 scale_1 scale_2 rot_0 rot_1 rot_2 rot_3"),
    "list property": (good_bytes().replace(b"end_header", b"property list uchar int vertex_indices\nend_header"),
                      "unsupported list property 'vertex_indices' in the PLY vertex element"),
    "wrong format": (good_bytes().replace(b"binary_little_endian", b"binary_middle_endian"),
                     "unsupported PLY format line 'format binary_middle_endian 1.0'"),
    "format without version": (good_bytes().replace(b"little_endian 1.0", b"little_endian"), "unsupported PLY format"),
    "no format": (good_bytes().replace(b"format binary_little_endian 1.0\n", b""), "no format line"),
    "no end_header": (good_bytes().split(b"end_header")[0], "no end_header"),
    "unknown type": (good_bytes().replace(b"property float y", b"property half y"), "unsupported PLY property"),
    "bad element count": (good_bytes().replace(b"vertex 2", b"vertex two"), "malformed PLY element line"),
    "no vertex element": (good_bytes().replace(b"element vertex", b"element points"), "no vertex element"),
    "duplicate property": (good_bytes().replace(b"property float y", b"property float x"), "'x' twice"),
    "bad f_rest count": (header_ply(GAUSS_PROPS + [(f"f_rest_{i}", "float") for i in range(4)], 1)
                         + table(GAUSS_PROPS + [(f"f_rest_{i}", "float") for i in range(4)],
                                 [GAUSS_ROWS[0] + [0] * 4]), "4 f_rest properties"),
    "f_rest gap": (header_ply(GAUSS_PROPS + [(f"f_rest_{i}", "float") for i in [0, 1, 3]], 1)
                   + table(GAUSS_PROPS + [(f"f_rest_{i}", "float") for i in [0, 1, 3]], [GAUSS_ROWS[0] + [0] * 3]),
                   "missing f_rest_2"),
    "list element before vertices": (b"ply\nformat binary_little_endian 1.0\nelement face 1\nproperty list uchar int"
                                     b" idx\n" + good_bytes()[len(b"ply\nformat binary_little_endian 1.0\n"):],
                                     "cannot skip PLY element 'face'"),
    "ascii short line": (header_ply(GAUSS_PROPS, 1, fmt="ascii") + b"1 2 3\n", "has 3 values, expected 14"),
    "ascii not a number": (header_ply(GAUSS_PROPS, 1, fmt="ascii") + b"1 2 3 x 0 0 0 0 0 0 1 0 0 0\n",
                           "not a number"),
    "ascii truncated": (header_ply(GAUSS_PROPS, 2, fmt="ascii") + b"1 2 3 0 0 0 0 0 0 0 1 0 0 0\n",
                        "2 vertex rows declared, 1 data lines"),
}


@pytest.mark.parametrize("case", list(MALFORMED))
def test_malformed_files_raise_input_error_naming_the_problem(tmp_path, case):
    blob, message = MALFORMED[case]
    path = tmp_path / "bad.ply"
    path.write_bytes(blob)
    with pytest.raises(InputError, match=re.escape(str(path)) + ": .*" + message) as info:
        read_gaussians(path)
    assert "\n" not in str(info.value)


def test_missing_file_and_folder(tmp_path):
    with pytest.raises(InputError, match="cannot read PLY"):
        read_gaussians(tmp_path / "nope.ply")
    with pytest.raises(InputError, match="cannot read PLY"):
        read_gaussians(tmp_path)


# ---------------------------------------------------------------------------------------------- atomic writing


def test_failed_writes_leave_the_target_untouched(tmp_path, monkeypatch):
    target = tmp_path / "scene.ply"
    target.write_bytes(b"previous contents")
    g = random_gaussians(n=20)

    def boom(fd):
        raise OSError("disk full")

    monkeypatch.setattr(atomic.os, "fsync", boom)  # fails after part of the data is in the temporary file
    with pytest.raises(OSError, match="disk full"):
        write_gaussians(target, g)
    monkeypatch.undo()
    assert target.read_bytes() == b"previous contents"
    assert sorted(os.listdir(tmp_path)) == ["scene.ply"]  # no temporary file left behind

    blocker = tmp_path / "a_file"
    blocker.write_bytes(b"x")
    with pytest.raises(OSError):
        write_gaussians(blocker / "scene.ply", g)  # a "folder" that is a file
    assert blocker.read_bytes() == b"x"

    bad = random_gaussians(n=20)
    bad.sh = bad.sh[:, :5]  # not (d+1)^2 coefficients
    with pytest.raises(ValueError, match="gaussians.sh"):
        write_gaussians(target, bad)
    assert target.read_bytes() == b"previous contents"
    assert sorted(os.listdir(tmp_path)) == ["a_file", "scene.ply"]

    write_gaussians(tmp_path / "new" / "scene.ply", g)  # a missing folder is created, as atomic.write_bytes does
    assert_same(g, read_gaussians(tmp_path / "new" / "scene.ply"))
