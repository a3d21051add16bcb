"""Rendered ground truth against the exact geometry it was rendered from."""
import cv2
import numpy as np
import pytest

from cipher.cipher_addon.core.io import ply
from cipher.cipher_addon.core.base.conventions import project
from cipher.cipher_addon.core.io.cameras import video_lens
from cipher.synth.config import SceneConfig, with_overrides
from cipher.synth.dataset import generate, plan
from cipher.cipher_addon.core.base.labels import LABEL_ID

from dataset_helpers import frame_truth, load, surface_points

SCENES = {
    "circular": dict(shape="circular", diameter=1.5, material="concrete", invert="sediment", trajectory="dolly",
                     corrosion_patches=2, poles=2, dents=1, debris=2, seed=11),
    "box": dict(shape="box", width=2.0, height=1.4, material="steel", invert="water", trajectory="tilt",
                corrosion_patches=1, poles=1, dents=1, debris=1, seed=5),
}


@pytest.fixture(scope="module", params=list(SCENES))
def dataset(request, tmp_path_factory):
    config = with_overrides(SceneConfig(), dict(SCENES[request.param], engine="workbench", frames=5,
                                                resolution="192x108", degrade="clean"))
    out = tmp_path_factory.mktemp(request.param)
    generate(config, out)
    return out


def test_every_depth_pixel_lies_on_the_true_surface(dataset):
    tf, _, culvert, K = load(dataset)
    labels_seen = set()
    for frame in tf["frames"]:
        pts, labels, instances, uv = surface_points(dataset, frame, K)
        assert len(pts) > 0.5 * tf["w"] * tf["h"]
        err = culvert.surface_distance(pts, labels, instances)
        assert not np.isnan(err).any()
        depth = np.linalg.norm(pts - np.array(frame["transform_matrix"])[:3, 3], axis=1)
        # Millimetres near the camera; far away, grazing views amplify the depth buffer's quantisation.
        # Workbench's software rasteriser rarely gets one pixel's depth wrong (ray casts into the same
        # meshes disagree with it there, about 1 pixel in 20000): allow 1 in 5000.
        bound = 3e-3 + 2e-3 * depth
        assert np.median(err) < 5e-4 and np.percentile(err, 99.9) < 2e-3, (np.median(err), err.max())
        assert np.mean(err > bound) < 2e-4, np.sort(err - bound)[-5:]
        labels_seen |= set(np.unique(labels).tolist())
    assert {LABEL_ID["wall"], LABEL_ID["pole"]} <= labels_seen


def test_depth_reprojected_into_another_frame_agrees(dataset):
    tf, _, _, K = load(dataset)
    a, b = tf["frames"][0], tf["frames"][-1]
    pts, _, _, _ = surface_points(dataset, a, K)
    depth_b, _, _ = frame_truth(dataset, b)
    uv, z = project(pts, K, np.array(b["transform_matrix"]))
    u, v = np.rint(uv).T.astype(int) if len(uv) else (np.array([]), np.array([]))
    inside = (z > 0) & (u >= 0) & (u < tf["w"]) & (v >= 0) & (v < tf["h"])
    seen = depth_b[v[inside], u[inside]]
    rel = np.abs(seen - z[inside]) / z[inside]
    rel = rel[seen > 0]
    assert len(rel) > 0.3 * len(pts)
    # Rounding to the nearest pixel moves along slanted walls; occlusions make a few outliers.
    assert np.median(rel) < 0.01 and np.mean(rel < 0.05) > 0.95


def test_labels_agree_with_geometry(dataset):
    tf, _, culvert, K = load(dataset)
    found_pole = False
    for frame in tf["frames"]:
        pts, labels, instances, _ = surface_points(dataset, frame, K)
        pole = labels == LABEL_ID["pole"]
        if pole.any():
            found_pole = True
            # Pole pixels sit at the pole's depth, well inside the culvert, off the wall.
            assert culvert.surface_distance(pts[pole], labels[pole], instances[pole]).max() < 3e-3
            s, signed = culvert.profile.closest(pts[pole][:, [0, 2]])
            assert np.median(signed - culvert.wall_offset(s, pts[pole][:, 1])) < -0.02
            assert set(instances[pole]) <= {d.instance for d in culvert.of_kind("pole")}
        rust = labels == LABEL_ID["corrosion"]
        if rust.any():
            s, _ = culvert.profile.closest(pts[rust][:, [0, 2]])
            assert np.median(culvert.corrosion_weight(s, pts[rust][:, 1])) > 0.5
        floor = np.isin(labels, [LABEL_ID["sediment"], LABEL_ID["water"]])
        if floor.any():
            assert np.abs(pts[floor][:, 2] - culvert.floor_height).max() < 0.02  # bumps: 4 x 4 mm
    assert found_pole


def test_gt_points_land_on_matching_labels(dataset):
    tf, _, _, K = load(dataset)
    gt = ply.read_points(dataset / "gt_points.ply")
    pts = np.stack([gt["x"], gt["y"], gt["z"]], 1).astype(float)
    frame = tf["frames"][0]
    depth, labels, _ = frame_truth(dataset, frame)
    uv, z = project(pts, K, np.array(frame["transform_matrix"]))
    u, v = np.rint(uv).T.astype(int)
    inside = (z > 0.05) & (u >= 0) & (u < tf["w"]) & (v >= 0) & (v < tf["h"])
    u, v, z, lab = u[inside], v[inside], z[inside], gt["label"][inside]
    visible = np.abs(depth[v, u] - z) < 0.005 * z + 0.003
    assert visible.sum() > 1000
    assert np.mean(labels[v[visible], u[visible]] == lab[visible]) > 0.97


def test_the_records_and_the_video_describe_the_dataset(dataset):
    """The records say what was asked and what is there. That the frames were rendered with the recorded K and
    poses is proven against the geometry by the tests above (every depth pixel lies on the true surface,
    reprojects into another frame, and the true points land on their labels), not by comparing with the plan."""
    tf, scene, culvert, K = load(dataset)
    # The camera asked for: a focal length on a 36 mm wide sensor, square pixels, centred (pixel-centre origin).
    focal_mm, w, h = scene["config"]["camera"]["focal_mm"], tf["w"], tf["h"]
    np.testing.assert_allclose(K, [[focal_mm / 36 * w, 0, (w - 1) / 2], [0, focal_mm / 36 * w, (h - 1) / 2],
                                   [0, 0, 1]], rtol=1e-9)
    assert tf["camera_model"] == "PINHOLE" and tf["depth_unit_scale_factor"] == 1.0
    assert [f["file_path"] for f in tf["frames"]] == sorted(f["file_path"] for f in tf["frames"])
    assert scene["labels"]["4"] == "pole"
    for rec in scene["defects"]:
        assert 0 <= rec["clock_deg"] < 360 and 0 < rec["distance_along_axis_m"] < culvert.length
    cap = cv2.VideoCapture(str(dataset / "video.mp4"))
    decoded = []
    while (frame := cap.read())[0]:
        decoded.append(frame[1])
    assert len(decoded) == len(tf["frames"]) and decoded[0].shape == (tf["h"], tf["w"], 3)
    # The clean preset has no lens distortion: the video is the images, up to compression.
    first = cv2.imread(str(dataset / tf["frames"][0]["file_path"]))
    assert np.abs(decoded[0].astype(int) - first).mean() < 4


def test_the_video_is_the_images_seen_through_the_recorded_lens(tmp_path):
    config = with_overrides(SceneConfig(), dict(engine="workbench", frames=3, resolution="192x108", seed=2,
                                                degrade="harsh"))
    generate(config, tmp_path)
    tf, _, _, K = load(tmp_path)
    v = tf["video"]
    assert v["camera_model"] == "OPENCV" and v["fl_x"] > tf["fl_x"]
    Kv, dist = video_lens(tmp_path / "transforms.json")
    frame = tf["frames"][1]
    cap = cv2.VideoCapture(str(tmp_path / "video.mp4"))
    cap.read()
    # Compare the pictures' shapes, not their noise and compression: blur both a little.
    video = cv2.GaussianBlur(cap.read()[1], (0, 0), 1.5).astype(float)
    image = cv2.GaussianBlur(cv2.imread(str(tmp_path / frame["file_path"])), (0, 0), 1.5).astype(float)
    # Rays through a grid of pinhole pixels, projected through the recorded video lens with OpenCV.
    vv, uu = np.mgrid[4:tf["h"] - 4:3, 4:tf["w"] - 4:3]
    rays = np.stack([(uu.ravel() - K[0, 2]) / K[0, 0], (vv.ravel() - K[1, 2]) / K[1, 1], np.ones(uu.size)], 1)
    proj = cv2.projectPoints(rays, np.zeros(3), np.zeros(3), Kv, dist)[0][:, 0]
    inside = (proj[:, 0] >= 0) & (proj[:, 0] <= tf["w"] - 1) & (proj[:, 1] >= 0) & (proj[:, 1] <= tf["h"] - 1)
    assert inside.mean() > 0.7
    pu, pv = np.rint(proj[inside]).astype(int).T
    diff = np.abs(video[pv, pu] - image[vv.ravel()[inside], uu.ravel()[inside]]).mean()
    shuffled = np.abs(video[pv, pu] - image[vv.ravel()[inside][::-1], uu.ravel()[inside][::-1]]).mean()
    assert diff < 0.5 * shuffled and diff < 12
    # No black corners: every video pixel sees the render.
    assert video[:3, :3].mean() > 8 and video[-3:, -3:].mean() > 8


@pytest.mark.parametrize("name", list(SCENES))
def test_blender_draws_exactly_the_walls_triangles(name, tmp_path):
    """The wall is stored with quads where triangle pairs allow; Blender must split them back into the very
    triangles of the geometry (else the truth would be rendered from another surface)."""
    from cipher.synth.blender_scene import CulvertScene

    resolved, culvert, K, _ = plan(with_overrides(SceneConfig(), dict(SCENES[name], frames=2,
                                                                        resolution="64x36")))
    mesh = CulvertScene(resolved, culvert, K, tmp_path).collection.all_objects["wall"].data
    _, faces, labels, *_ = culvert.wall_mesh()
    mesh.calc_loop_triangles()
    drawn = np.empty(3 * len(mesh.loop_triangles), np.int32)
    mesh.loop_triangles.foreach_get("vertices", drawn)
    assert len(mesh.polygons) < 0.6 * len(faces)
    assert np.array_equal(np.unique(np.sort(drawn.reshape(-1, 3), axis=1), axis=0),
                          np.unique(np.sort(faces, axis=1), axis=0))
    code = np.empty(4 * len(mesh.loops), np.float32)
    mesh.color_attributes["cipher_label"].data.foreach_get("color", code)
    assert np.array_equal(np.unique(np.rint(code[::4] * 255)), np.unique(labels))
