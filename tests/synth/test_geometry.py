"""The exact geometry's own consistency, checked by independent computations."""
import numpy as np
import pytest

from cipher.cipher_addon.core import conventions
from cipher.synth.config import SceneConfig, with_overrides
from cipher.synth.dataset import plan
from cipher.synth.geometry import BoxProfile, CircularProfile


@pytest.mark.parametrize("profile", [CircularProfile(1.4), BoxProfile(2.0, 1.2, 0.15), BoxProfile(1.0, 1.0, 0.0)])
def test_profile_points_and_closest_are_inverse(profile):
    s = np.linspace(0, profile.perimeter, 997, endpoint=False)
    xz, n = profile.point(s)
    assert np.allclose(np.linalg.norm(n, axis=1), 1)
    step = np.linalg.norm(np.diff(xz, axis=0), axis=1)
    sharp = isinstance(profile, BoxProfile) and profile.c == 0  # chords cut its corners; closest is ambiguous
    if not sharp:  # arc length: consecutive points are as far apart as their parameters
        assert np.allclose(step, np.diff(s), rtol=1e-3)
    for offset in ((0.0,) if sharp else (-0.05, 0.0, 0.03)):
        s_back, dist = profile.closest(xz + offset * n)
        ds = (s_back - s + profile.perimeter / 2) % profile.perimeter - profile.perimeter / 2
        assert np.abs(ds).max() < 1e-6 and np.allclose(dist, offset, atol=1e-9)
    assert xz[:, 1].min() == pytest.approx(0.0, abs=1e-4)  # the invert is at z = 0
    assert xz[0, 0] == pytest.approx(0.0) and xz[0, 1] == pytest.approx(profile.rise)  # s = 0 at the crown


def test_wall_mesh_vertices_lie_on_the_wall_function():
    _, culvert, _, _ = plan(with_overrides(SceneConfig(), {"seed": 2, "corrosion_patches": 2, "dents": 1}))
    verts, faces, labels, inst, corrosion = culvert.wall_mesh()
    s, sd = culvert.profile.closest(verts[:, [0, 2]])
    assert np.abs(sd - culvert.wall_offset(s, verts[:, 1])).max() < 1e-9
    assert faces.max() < len(verts) and set(np.unique(labels)) >= {1, 3}
    assert (corrosion >= 0).all() and (corrosion <= 1).all() and corrosion.max() > 0.9


def test_mesh_between_vertices_stays_within_a_millimetre():
    _, culvert, _, _ = plan(with_overrides(SceneConfig(), {"seed": 4, "shape": "box", "material": "steel"}))
    verts, faces, *_ = culvert.wall_mesh()
    quads = verts[faces]
    centres = quads.mean(axis=1)  # bilinear patch centre
    s, sd = culvert.profile.closest(centres[:, [0, 2]])
    assert np.abs(sd - culvert.wall_offset(s, centres[:, 1])).max() < 1e-3


def test_camera_conventions_round_trip():
    rng = np.random.default_rng(0)
    K = conventions.intrinsics(200.0, 200.0, 127.5, 71.5)
    c2w = np.eye(4)
    c2w[:3, 3] = [0.1, 2.0, 0.7]
    pts = np.array([0.0, 5.0, 0.7]) + rng.normal(scale=0.5, size=(50, 3))
    uv, z = conventions.project(pts, K, c2w)
    assert np.allclose(conventions.unproject(z, K, c2w, uv), pts)
    # A Blender camera with identity rotation looks down -Z; a point ahead along its -z projects to the centre.
    ahead = (c2w @ [0, 0, -3.0, 1])[:3]
    uv0, z0 = conventions.project(ahead[None], K, c2w)
    assert np.allclose(uv0, [[127.5, 71.5]]) and np.isclose(z0[0], 3.0)
    assert np.allclose(conventions.w2c_cv_to_c2w_gl(conventions.c2w_gl_to_w2c_cv(c2w)), c2w)


def test_clock_positions():
    assert conventions.clock_deg_from_xz(0.0, 1.0) == 0.0  # crown
    assert conventions.clock_deg_from_xz(1.0, 0.0) == 90.0  # +X is 3 o'clock
    assert conventions.clock_hours(90.0) == 3.0 and conventions.clock_hours(0.0) == 12.0
