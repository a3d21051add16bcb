"""The display side of Gaussians (the add-on's import), against reference formulas and the PLY's own layout."""
import numpy as np
import pytest

from cipher.cipher_addon.core.base.errors import InputError
from cipher.cipher_addon.core.io import ply
from cipher.cipher_addon.core.io.gaussians import Gaussians
from cipher.cipher_addon.core.io.gaussians_ply import write_gaussians
from cipher.cipher_addon.core.splats.display import (imported_indices, point_attributes, quaternion_to_euler_xyz,
                                                     select_gaussians, srgb_to_linear)


def gaussians(n=40, degree=2, features=0, extra=None, seed=0):
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(n, 4))
    return Gaussians(means=rng.normal(size=(n, 3)).astype(np.float32),
                     scales=rng.uniform(0.01, 0.1, (n, 3)).astype(np.float32),
                     rotations=(q / np.linalg.norm(q, axis=1, keepdims=True)).astype(np.float32),
                     opacities=rng.uniform(0.0, 1.0, n).astype(np.float32),
                     sh=rng.normal(size=(n, (degree + 1) ** 2, 3)).astype(np.float32) * 0.5,
                     features=rng.normal(size=(n, features)).astype(np.float32) if features else None,
                     extra=extra or {})


def rotation(q):
    """(N, 4) unit quaternions (w, x, y, z) -> (N, 3, 3) rotation matrices (the textbook formula)."""
    w, x, y, z = np.asarray(q, np.float64).T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)], 1)


def euler_xyz_matrix(e):
    """(N, 3) XYZ Euler angles -> (N, 3, 3) Rz @ Ry @ Rx."""
    def axis(angle, i):
        c, s = np.cos(angle), np.sin(angle)
        m = np.zeros((len(angle), 3, 3))
        j, k = [a for a in range(3) if a != i]
        m[:, i, i] = 1
        m[:, j, j], m[:, k, k] = c, c
        m[:, j, k], m[:, k, j] = (-s, s) if i != 1 else (s, -s)
        return m
    e = np.asarray(e, np.float64)
    return axis(e[:, 2], 2) @ axis(e[:, 1], 1) @ axis(e[:, 0], 0)


# ---------------------------------------------------------------------------------------------- selection
def test_the_opacity_threshold_keeps_exactly_the_gaussians_at_or_above_it():
    opacities = np.array([0.1, 0.5, 0.49, 0.9, 0.5, 0.0], np.float32)
    np.testing.assert_array_equal(select_gaussians(opacities, 0.5), [1, 3, 4])
    np.testing.assert_array_equal(select_gaussians(opacities), np.arange(6))
    assert len(select_gaussians(opacities, 1.0)) == 0 and len(select_gaussians(opacities, 1.0, 0.5)) == 0


def test_density_is_a_fixed_sorted_subsample_of_the_kept_ones():
    opacities = np.random.default_rng(1).uniform(size=1000).astype(np.float32)
    kept = select_gaussians(opacities, 0.3)
    for density, expected in ((0.25, round(0.25 * len(kept))), (0.0001, 1), (1.0, len(kept))):
        pick = select_gaussians(opacities, 0.3, density)
        assert len(pick) == expected and np.all(np.diff(pick) > 0) and np.isin(pick, kept).all()
        np.testing.assert_array_equal(pick, select_gaussians(opacities, 0.3, density))  # the same every time


# ------------------------------------------------------------------------------------------------ colours
def test_srgb_to_linear_is_the_iec_curve_and_inverts_the_srgb_encoding():
    assert srgb_to_linear(np.array([0.0, 1.0])).tolist() == [0.0, 1.0]
    assert srgb_to_linear(np.float32(0.5)) == pytest.approx(0.21404114, abs=1e-7)
    assert srgb_to_linear(np.float32(0.04045)) == pytest.approx(0.04045 / 12.92, abs=1e-9)
    linear = np.linspace(0, 1, 1001)
    encoded = np.where(linear <= 0.0031308, 12.92 * linear, 1.055 * linear ** (1 / 2.4) - 0.055)
    out = srgb_to_linear(encoded)
    assert out.dtype == np.float32 and np.all(np.diff(out) >= 0)
    np.testing.assert_allclose(out, linear, atol=1e-6)
    assert srgb_to_linear(np.zeros((4, 2, 3))).shape == (4, 2, 3)


# ---------------------------------------------------------------------------------------------- rotations
def test_euler_angles_give_the_quaternions_rotation():
    q = np.random.default_rng(2).normal(size=(500, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    e = quaternion_to_euler_xyz(q.astype(np.float32))
    assert e.shape == (500, 3) and e.dtype == np.float32
    np.testing.assert_allclose(euler_xyz_matrix(e), rotation(q), atol=2e-6)
    np.testing.assert_allclose(quaternion_to_euler_xyz(np.array([[1.0, 0, 0, 0]])), [[0, 0, 0]], atol=0)
    half = np.sqrt(0.5)
    np.testing.assert_allclose(quaternion_to_euler_xyz(np.array([[half, 0, 0, half]])), [[0, 0, np.pi / 2]],
                               atol=1e-6)  # 90 degrees about z


# --------------------------------------------------------------------------------------------- attributes
def test_point_attributes_hold_the_gaussians_display_values():
    g = gaussians()
    index = np.array([3, 0, 17])
    attrs = {name: (kind, values) for name, kind, values in point_attributes(g, index)}
    assert list(attrs) == ["colour", "opacity", "scale", "rotation"]
    kind, colour = attrs["colour"]
    c = np.clip(0.5 + 0.5 / np.sqrt(np.pi) * g.sh[index, 0].astype(np.float64), 0, 1)  # the 3DGS base colour
    expected = np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
    assert kind == "FLOAT_COLOR" and colour.shape == (3, 4)
    np.testing.assert_allclose(colour[:, :3], expected, atol=1e-6)
    np.testing.assert_array_equal(colour[:, 3], 1.0)
    assert attrs["opacity"][0] == "FLOAT" and np.array_equal(attrs["opacity"][1], g.opacities[index])
    assert attrs["scale"][0] == "FLOAT_VECTOR" and np.array_equal(attrs["scale"][1], g.scales[index])
    assert attrs["rotation"][0] == "QUATERNION" and np.array_equal(attrs["rotation"][1], g.rotations[index])
    assert all(v.dtype == np.float32 and v.flags["C_CONTIGUOUS"] for _, v in attrs.values())
    kind, euler = {n: (k, v) for n, k, v in point_attributes(g, index, quaternions=False)}["rotation"]
    assert kind == "FLOAT_VECTOR"
    np.testing.assert_allclose(euler_xyz_matrix(euler), rotation(g.rotations[index]), atol=2e-6)


def test_shown_colours_replace_the_colour_and_the_base_colour_is_kept():
    g = gaussians()
    index = np.arange(10)
    shown = np.random.default_rng(3).uniform(size=(10, 3)).astype(np.float32)
    plain = {n: v for n, _, v in point_attributes(g, index)}
    attrs = {n: (k, v) for n, k, v in point_attributes(g, index, shown=shown)}
    np.testing.assert_array_equal(attrs["colour"][1][:, :3], srgb_to_linear(shown))
    np.testing.assert_array_equal(attrs["colour"][1][:, 3], 1.0)
    assert attrs["colour_rgb"][0] == "FLOAT_COLOR" and np.array_equal(attrs["colour_rgb"][1], plain["colour"])


def test_kept_sh_coefficients_are_the_files_fields(tmp_path):
    g = gaussians(degree=3)
    write_gaussians(tmp_path / "g.ply", g)
    file = ply.read_vertices(tmp_path / "g.ply")[0]
    index = np.array([5, 2, 30])
    attrs = {n: v for n, _, v in point_attributes(g, index, keep_sh=True)}
    sh_names = [n for n in attrs if n.startswith(("f_dc_", "f_rest_"))]
    assert sh_names == [f"f_dc_{c}" for c in range(3)] + [f"f_rest_{k}" for k in range(45)]
    for name in sh_names:
        np.testing.assert_array_equal(attrs[name], file[name][index], err_msg=name)


def test_features_and_extra_fields_become_attributes_under_free_names():
    extra = {"confidence": np.arange(40, dtype=np.uint8), "scale": np.ones(40), ".hidden": np.zeros(40),
             "feature_x": np.zeros(40), "ply_a": np.zeros(40)}
    g = gaussians(features=2, extra=extra)
    index = np.array([1, 39])
    attrs = point_attributes(g, index)
    names = [n for n, _, _ in attrs]
    assert names[4:] == ["feature_0", "feature_1", "confidence", "ply_scale", "ply_.hidden", "ply_feature_x",
                         "ply_ply_a"]
    assert len(set(names)) == len(names) and all(kind == "FLOAT" for _, kind, _ in attrs[4:])
    values = {n: v for n, _, v in attrs}
    np.testing.assert_array_equal(values["confidence"], [1, 39])
    np.testing.assert_array_equal(values["feature_1"], g.features[index, 1])


# ------------------------------------------------------------------------------------------- back to file
def test_imported_indices_find_each_shown_point_in_the_file():
    rng = np.random.default_rng(4)
    means = rng.normal(size=(500, 3)).astype(np.float32)
    pick = rng.permutation(500)[:120]
    np.testing.assert_array_equal(imported_indices(means[pick], means), pick)
    np.testing.assert_array_equal(imported_indices(means[select_gaussians(np.ones(500), density=0.3)], means),
                                  select_gaussians(np.ones(500), density=0.3))
    twice = np.concatenate([means, means[:10]])  # equal means: the first one
    np.testing.assert_array_equal(imported_indices(means[[3, 499]], twice), [3, 499])
    np.testing.assert_array_equal(imported_indices(twice[[502]], twice), [2])
    assert imported_indices(np.zeros((0, 3)), means).shape == (0,)


def test_a_point_missing_from_the_file_is_an_input_error():
    means = np.random.default_rng(5).normal(size=(50, 3)).astype(np.float32)
    moved = means[:5].copy()
    moved[2, 0] = np.nextafter(moved[2, 0], np.float32(np.inf))  # one float32 step off
    with pytest.raises(InputError, match="1 points of the Gaussians object are not in gaussians.ply"):
        imported_indices(moved, means)
