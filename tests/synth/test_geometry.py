"""The exact geometry's own consistency, checked by independent computations."""
import dataclasses

import numpy as np
import pytest

from cipher.cipher_addon.core.base import conventions
from cipher.synth.config import SceneConfig, with_overrides
from cipher.synth.dataset import plan
from cipher.synth.geometry import BoxProfile, CircularProfile, quads_from_pairs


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


def test_wall_functions_match_a_brute_force_evaluation():
    """The fast wall functions (corrosion evaluated only near each patch, the nearest joint by bisection) give
    what evaluating every term at every point gives."""
    _, culvert, _, _ = plan(with_overrides(SceneConfig(), {"seed": 7, "corrosion_patches": 3, "dents": 1}))
    P, cv = culvert.profile.perimeter, culvert.config.culvert
    rng = np.random.default_rng(0)
    s, y = rng.uniform(0, P, 200_000), rng.uniform(-0.5, culvert.length + 0.5, 200_000)
    corroded = [d for d in culvert.defects if d.kind == "corrosion"]
    for d in corroded:  # also many points on and around each patch
        s = np.append(s, (d.s + rng.normal(0, 1.5 * d.size_s, 20_000)) % P)
        y = np.append(y, d.y + rng.normal(0, 1.5 * d.size_y, 20_000))
    dy = np.abs(y[:, None] - culvert.joints).min(axis=1)
    joint = np.where(dy < cv.joint_width / 2, 0.5 * (1 + np.cos(2 * np.pi * dy / cv.joint_width)), 0.0)
    assert np.array_equal(culvert.joint_weight(y), joint)
    h, weight = cv.joint_depth * joint, np.zeros_like(s)
    if culvert.corrugated:
        h += cv.corrugation_depth / 2 * np.sin(2 * np.pi * y / cv.corrugation_pitch)
    for d in corroded:
        u, v = ((s - d.s + P / 2) % P - P / 2) / d.size_s, (y - d.y) / d.size_y
        ang = np.arctan2(v, u)
        r = np.hypot(u, v) / (1 + sum(a * np.sin((k + 2) * ang + ph) for k, (a, ph) in enumerate(d.shape)))
        t = np.clip((r - 1.0) / (0.7 - 1.0), 0, 1)
        mask = t * t * (3 - 2 * t)
        pits = sum(w * np.exp(-(((s - ps + P / 2) % P - P / 2) ** 2 + (y - py) ** 2) / (2 * sigma ** 2))
                   for ps, py, sigma, w in d.pits)
        h += d.depth * mask * (0.35 + 0.65 * np.minimum(pits, 1.0))
        weight = np.maximum(weight, mask)
        rusty = mask > 0.5
    for d in culvert.defects:
        if d.kind == "deformation":
            h -= d.depth * culvert._dent(d, s, y)
    assert weight.max() > 0.99 and np.mean(weight > 0) > 0.02
    assert np.abs(culvert.wall_offset(s, y) - h).max() < 1e-15
    assert np.abs(culvert.corrosion_weight(s, y) - weight).max() < 1e-15
    labels, instances = culvert.wall_labels(s, y)
    assert np.array_equal(instances[rusty], np.full(rusty.sum(), corroded[-1].instance))  # the last patch wins


def _seam_crossing(culvert):
    """The culvert with its first corrosion patch moved across the arc-length seam (s = 0, the crown)."""
    k = next(k for k, d in enumerate(culvert.defects) if d.kind == "corrosion")
    culvert.defects[k] = dataclasses.replace(culvert.defects[k], s=0.01)
    return culvert


@pytest.mark.parametrize("overrides", [{"seed": 1}, {"seed": 2, "dents": 2}, {"seed": 3, "shape": "box"}])
def test_wall_mesh_is_a_watertight_tube_without_t_junctions(overrides):
    """Every edge is shared by exactly two faces running it in opposite directions (so no vertex lies on
    another face's edge), except along the two end rings; the faces cover the (s, y) domain exactly once."""
    _, culvert, _, _ = plan(with_overrides(SceneConfig(), {**overrides, "corrosion_patches": 3}))
    culvert = _seam_crossing(culvert)
    verts, faces, *_ = culvert.wall_mesh()
    directed = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    key = directed[:, 0] * len(verts) + directed[:, 1]
    reverse = directed[:, 1] * len(verts) + directed[:, 0]
    assert len(np.unique(key)) == len(key)  # no directed edge twice
    unmatched = directed[~np.isin(key, reverse)]
    y = verts[:, 1]
    at_end = (np.isclose(y[unmatched], 0).all(axis=1) | np.isclose(y[unmatched], culvert.length).all(axis=1))
    assert at_end.all() and len(unmatched) > 0
    # Unrolled to (s, y), every face winds clockwise and together they tile P x L.
    s, _ = culvert.profile.closest(verts[:, [0, 2]])
    P = culvert.profile.perimeter
    fs, fy = s[faces], y[faces]
    fs = np.where(fs - fs[:, :1] > P / 2, fs - P, np.where(fs - fs[:, :1] < -P / 2, fs + P, fs))
    area = 0.5 * ((fs[:, 1] - fs[:, 0]) * (fy[:, 2] - fy[:, 0]) - (fs[:, 2] - fs[:, 0]) * (fy[:, 1] - fy[:, 0]))
    assert (area < 0).all()
    assert -area.sum() == pytest.approx(P * culvert.length, rel=1e-9)


def test_fine_detail_adds_rows_only_where_it_is():
    """A corrosion patch's fine rows exist only in the columns it touches: the mesh is much smaller than full
    rings at the patch's row spacing would make it."""
    _, culvert, _, _ = plan(with_overrides(SceneConfig(), {"seed": 1, "corrosion_patches": 3, "dents": 0}))
    arcs, rows, edges, common, zones = culvert._wall_samples()
    verts, *_ = culvert.wall_mesh()
    full_rings = len(rows) * len(edges)
    assert len(verts) < 0.75 * full_rings
    assert len(verts) > common.sum() * len(edges)  # the common rows are complete rings, the patches add more


def _split(flat, sizes):
    """Polygons -> their triangles as Blender splits convex ones: fans from the first corner, sorted rows."""
    tris, start = [], 0
    for n in sizes:
        poly = flat[start:start + n]
        tris += [sorted((poly[0], poly[k], poly[k + 1])) for k in range(1, n - 1)]
        start += n
    return sorted(map(tuple, tris))


def test_quads_from_pairs_keeps_the_triangles_and_their_labels():
    _, culvert, _, _ = plan(with_overrides(SceneConfig(), {"seed": 2, "corrosion_patches": 2, "dents": 1}))
    _, faces, labels, inst, _ = culvert.wall_mesh()
    keys = labels * 65536 + inst
    flat, sizes, source = quads_from_pairs(faces, keys)
    assert _split(flat, sizes) == sorted(map(tuple, np.sort(faces, axis=1)))
    assert (sizes == 4).sum() > 0.4 * len(faces)  # most of the wall is plain cells: two triangles each
    index = {tuple(t): k for k, t in enumerate(np.sort(faces, axis=1))}
    start = np.cumsum(sizes) - sizes
    for k in np.flatnonzero(sizes == 4):  # a quad's two triangles had one label; it keeps it
        quad = flat[start[k]:start[k] + 4]
        halves = [index[tuple(sorted(quad[c]))] for c in ([0, 1, 2], [0, 2, 3])]
        assert keys[halves[0]] == keys[halves[1]] == keys[source[k]]


def test_quads_from_pairs_leaves_mixed_labels_and_chains_as_triangles():
    faces = np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7], [8, 9, 10], [8, 10, 11], [8, 11, 12]])
    keys = np.array([1, 1, 1, 2, 3, 3, 3])
    flat, sizes, source = quads_from_pairs(faces, keys)
    assert list(sizes) == [4, 3, 3, 3, 3, 3] and list(flat[:4]) == [0, 1, 2, 3]
    assert sorted(source) == [0, 2, 3, 4, 5, 6]


def test_floor_mesh_stays_within_a_fraction_of_a_millimetre():
    _, culvert, _, _ = plan(with_overrides(SceneConfig(), {"seed": 3, "invert": "sediment"}))
    verts, quads = culvert.floor_mesh()
    a, b, c = (verts[quads[:, k]] for k in range(3))
    for wb, wc in ((0.5, 0.25), (0.75, 0.5), (0.5, 0.5)):  # points inside the quads' first triangle
        p = a + wb * (b - a) + wc * (c - b)
        assert np.abs(p[:, 2] - culvert.floor_z(p[:, 0], p[:, 1])).max() < 3e-4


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
