"""The CCTV camera (``degrade="cctv"``) on generated footage: a pan that sweeps from one wall through the pipe's
far end to the other wall, rendered with each knob on and, as its control, off (the OSD, interlacing, the AGC's
lag): the OSD's mask and counter, combing, the stretched pixels' intrinsics, exposure pumping, resuming."""
import dataclasses
import json
import shutil

import cv2
import numpy as np
import pytest

from cipher.cipher_addon.core.base.conventions import blender_intrinsics, project, unproject
from cipher.cipher_addon.core.base.errors import ConfigError
from cipher.cipher_addon.core.io import ply
from cipher.cipher_addon.core.io.cameras import read_cameras
from cipher.synth import degrade, osd
from cipher.synth.config import SceneConfig, validate, with_overrides
from cipher.synth.dataset import generate
from cipher.synth.geometry import Culvert

SWEEP = dict(resolution="256x144", trajectory="pan", pan_deg=180.0, frames=10, seed=4, diameter=1.5,
             degrade="cctv", engine="workbench")
"""A 180-degree pan (20 degrees a frame) of the cctv camera: wall, far end, wall."""
CONTROLS = {"osd_off": {"osd": "off"}, "progressive": {"interlace": False}, "instant_ae": {"ae_lag_s": 0.0}}


def _generate(out, camera_model=None):
    generate(dataclasses.replace(with_overrides(SceneConfig(), SWEEP), camera_model=camera_model), out)
    return out


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    return _generate(tmp_path_factory.mktemp("cctv"))


@pytest.fixture(scope="module")
def control(tmp_path_factory):
    made = {}

    def get(name):
        if name not in made:
            made[name] = _generate(tmp_path_factory.mktemp(name), CONTROLS[name])
        return made[name]
    return get


def images(path):
    return [cv2.imread(str(p), cv2.IMREAD_COLOR)[..., ::-1] for p in sorted((path / "images").glob("*.png"))]


def transforms(path):
    return json.loads((path / "transforms.json").read_text())


# --- non-square pixels ---------------------------------------------------------------------------------------

def test_frames_are_4_3_pictures_stretched_to_16_9(sweep):
    tf = transforms(sweep)
    assert (tf["w"], tf["h"]) == (256, 144) and tf["fl_x"] / tf["fl_y"] == pytest.approx(4 / 3)
    assert tf["video"]["fl_x"] == tf["fl_x"] and tf["video"]["fl_y"] == tf["fl_y"]
    cam = read_cameras(sweep / "transforms.json")[0]
    assert np.load(sweep / "depth" / "frame_00000.npy").shape == (144, 256) == images(sweep)[0].shape[:2]
    assert cam.fl_x != cam.fl_y


def test_true_points_land_on_their_depth_and_labels_with_the_files_intrinsics(sweep):
    """The true surface's samples (gt_points.ply), projected with the file's K (fx = 4/3 fy) and poses, land on
    pixels whose depth and label are theirs; with square pixels (fy = fx) they would not."""
    gt = ply.read_points(sweep / "gt_points.ply")
    pts = np.stack([gt["x"], gt["y"], gt["z"]], 1).astype(float)
    cams = read_cameras(sweep / "transforms.json")
    square = cams[0].K.copy()
    square[1, 1] = square[0, 0]
    for i in (0, 4, 9):
        depth = np.load(sweep / "depth" / f"frame_{i:05d}.npy")
        labels = cv2.imread(str(sweep / "masks" / f"frame_{i:05d}.png"), cv2.IMREAD_UNCHANGED)
        hits = {}
        for name, K in (("file", cams[i].K), ("square", square)):
            uv, z = project(pts, K, cams[i].c2w)
            u, v = np.rint(uv).T.astype(int)
            inside = (z > 0.05) & (u >= 0) & (u < 256) & (v >= 0) & (v < 144)
            u, v, z, lab = u[inside], v[inside], z[inside], gt["label"][inside]
            on_surface = np.abs(depth[v, u] - z) < 0.005 * z + 0.003
            hits[name] = (on_surface & (labels[v, u] == lab)).sum()
            if name == "file":
                assert on_surface.sum() > 1000 and hits[name] > 0.97 * on_surface.sum()
        assert hits["square"] < 0.5 * hits["file"]


def test_every_delivered_depth_lies_on_the_true_surface_along_its_ray_of_the_files_intrinsics(sweep):
    """Each delivered pixel's depth, unprojected along its ray through transforms.json's fl_x, fl_y (fx = 4/3 fy)
    with its pose, lands on the generator's exact surface of its label (sub-millimetre); with the pixel aspect 1 %
    off (fy 1 % larger), or the rays through square pixels, it would not."""
    culvert = Culvert(SceneConfig.from_dict(json.loads((sweep / "scene.json").read_text())["config"]))
    cams = read_cameras(sweep / "transforms.json")
    errors = {"file": [], "aspect 1 % off": [], "square": []}
    for i in (0, 3, 6, 9):
        depth = np.load(sweep / "depth" / f"frame_{i:05d}.npy")
        labels = cv2.imread(str(sweep / "masks" / f"frame_{i:05d}.png"), cv2.IMREAD_UNCHANGED)
        instances = cv2.imread(str(sweep / "instances" / f"frame_{i:05d}.png"), cv2.IMREAD_UNCHANGED)
        seen = depth.ravel() > 0
        for name, fy_over_fx in (("file", 3 / 4), ("aspect 1 % off", 1.01 * 3 / 4), ("square", 1.0)):
            K = cams[i].K.copy()
            K[1, 1] = K[0, 0] * fy_over_fx
            pts = unproject(depth, K, cams[i].c2w)[seen]
            errors[name].append(culvert.surface_distance(pts, labels.ravel()[seen], instances.ravel()[seen]))
    err = {name: np.concatenate(e) for name, e in errors.items()}
    assert err["file"].size > 50_000 and np.isnan(err["file"]).mean() < 0.01
    assert np.nanmedian(err["file"]) < 2e-4 and np.nanpercentile(err["file"], 99) < 2e-3, np.nanmedian(err["file"])
    assert np.nanmedian(err["aspect 1 % off"]) > 5 * np.nanmedian(err["file"])
    assert np.nanmedian(err["square"]) > 50 * np.nanmedian(err["file"])


def test_the_delivered_pixels_see_along_the_rays_of_the_render_pixels_they_take():
    """No render: the delivered K against the render's (Blender's pixel aspect, fy = fx * x / y): delivered
    pixel (u, v) and the render pixel it is sampled from, (3 u + 1, r v + (r - 1) / 2) with r = SENSOR_ROWS, have
    the same ray; a sensor pixel is the mean of the render over its area and sees along its centre's ray, and
    the stretch puts delivered u on sensor 3 u / 4 - 1/8 (the same ray)."""
    cfg = degrade.preset("cctv")
    r = degrade.SENSOR_ROWS
    size = degrade.render_grid(256, 144, cfg)
    (aspect_x, aspect_y) = degrade.render_pixel_aspect(cfg)
    K_render = blender_intrinsics(30.0, 36.0, *size)
    K_render[1, 1] *= aspect_x / aspect_y
    K = degrade.delivered_intrinsics(K_render, cfg)
    assert size == (768, 144 * r) and K[0, 0] / K[1, 1] == pytest.approx(4 / 3)
    np.testing.assert_allclose(K, [[30 / 36 * 256, 0, 127.5], [0, 30 / 36 * 192, 71.5], [0, 0, 1]])
    vv, uu = np.mgrid[0:144, 0:256].astype(float)
    rays = np.linalg.inv(K) @ np.stack([uu.ravel(), vv.ravel(), np.ones(uu.size)])
    taken = np.linalg.inv(K_render) @ np.stack([3 * uu.ravel() + 1, r * vv.ravel() + (r - 1) / 2, np.ones(uu.size)])
    np.testing.assert_allclose(rays, taken, atol=1e-12)
    K_sensor = degrade.sensor_intrinsics(K_render)
    assert K_sensor[0, 0] == pytest.approx(K_sensor[1, 1])
    sv, su = np.mgrid[0:144, 0:192].astype(float)
    np.testing.assert_allclose(np.linalg.inv(K_sensor) @ np.stack([su.ravel(), sv.ravel(), np.ones(su.size)]),
                               np.linalg.inv(K_render) @ np.stack([4 * su.ravel() + 1.5, r * sv.ravel() + (r - 1) / 2,
                                                                   np.ones(su.size)]), atol=1e-12)
    np.testing.assert_allclose(rays, np.linalg.inv(K_sensor) @ np.stack([3 * uu.ravel() / 4 - 1 / 8, vv.ravel(),
                                                                          np.ones(uu.size)]), atol=1e-12)
    ramp = np.broadcast_to((np.arange(768.0)[None, :] + 1000 * np.arange(144.0 * r)[:, None])[..., None],
                           (144 * r, 768, 3)).astype(np.float64)
    sensor = degrade.sensor_pixels(ramp)
    assert sensor.shape == (144, 192, 3)
    centre = np.arange(192)[None, :] * 4 + 1.5 + 1000 * (np.arange(144)[:, None] * r + (r - 1) / 2)
    np.testing.assert_allclose(sensor[..., 0], centre, rtol=1e-6)
    row = np.tile(np.arange(192, dtype=np.uint8)[None, :, None], (144, 1, 3))
    delivered = degrade.deliver(row, dataclasses.replace(cfg, chroma_blur_px=0.0, osd="off"))
    inner = slice(2, 250)
    np.testing.assert_allclose(delivered[0, inner, 0], np.rint(3 * np.arange(256) / 4 - 1 / 8)[inner], atol=0.51)


def test_an_anamorphic_camera_needs_a_16_9_frame():
    with pytest.raises(ConfigError, match="camera.resolution must be 16:9"):
        validate(with_overrides(SceneConfig(), dict(SWEEP, resolution="320x240")))


# --- OSD -----------------------------------------------------------------------------------------------------

def test_the_osd_mask_is_exactly_where_the_text_changed_the_frame(sweep, control):
    plain = control("osd_off")
    assert not (plain / "osd").exists() and "osd_mask_path" not in transforms(plain)["frames"][0]
    for frame, a, b in zip(transforms(sweep)["frames"], images(sweep), images(plain)):
        mask = cv2.imread(str(sweep / frame["osd_mask_path"]), cv2.IMREAD_GRAYSCALE)
        assert set(np.unique(mask)) == {0, 255}
        assert np.array_equal(mask > 0, (a != b).any(axis=2))
        assert 0.01 < (mask > 0).mean() < 0.2


def _read_counter(image, clean, frame, cfg):
    """The counter's value (feet) that best explains the delivered ``image``: every reading within 2 ft of the
    recorded one burnt into the same frame without its OSD (``clean``, brought back to the sensor's width) and
    delivered, compared with ``image`` over its top-left quarter (least absolute difference)."""
    h, w = image.shape[:2]
    top_left = (slice(0, h // 4), slice(0, w // 2))
    sensor = cv2.resize(clean, (round(w / degrade.STRETCH), h), interpolation=cv2.INTER_AREA)
    recorded = float(frame["osd_text"][0].rstrip("'"))
    scores = {}
    for feet in np.round(recorded + np.arange(-20, 21) / 10, 1):
        lines = [osd.counter_text(feet / osd.FEET_PER_METRE, "ft"), *frame["osd_text"][1:]]
        burnt = degrade.deliver(sensor, cfg, lines)[top_left].astype(float)
        scores[feet] = np.abs(burnt - image[top_left]).sum()
    return min(scores, key=scores.get)


def test_the_counter_reads_the_cameras_true_distance_along_the_axis(sweep, control):
    cfg = degrade.preset("cctv")
    for frame, image, clean in zip(transforms(sweep)["frames"], images(sweep), images(control("osd_off"))):
        true_ft = frame["transform_matrix"][1][3] / 0.3048
        assert abs(_read_counter(image, clean, frame, cfg) - true_ft) <= 0.05 + 1e-9
        assert frame["osd_text"][1] == "06/24/26 09:30:%02d" % int(frame["time"])


def test_an_osd_needs_a_lens_without_distortion():
    with pytest.raises(ConfigError, match="degrade.osd"):
        degrade.preset("cctv", k1=-0.1)


# --- interlacing ---------------------------------------------------------------------------------------------

def _comb(image):
    """Mean absolute difference between neighbouring rows (of opposite fields), below the OSD's top line and
    above its bottom one, over the mean difference two rows apart (the same field)."""
    grey = image.astype(float).mean(axis=2)[30:-30]
    return np.abs(grey[1:] - grey[:-1]).mean() / np.abs(grey[2:] - grey[:-2]).mean()


def test_interlaced_fields_comb_under_motion(sweep, control):
    interlaced = [_comb(im) for im in images(sweep)]
    progressive = [_comb(im) for im in images(control("progressive"))]
    assert np.median(progressive) < 1.0                        # neighbours look alike more than rows apart
    assert np.median(interlaced) > 1.5 * np.median(progressive)
    assert min(interlaced) > max(progressive)


# --- exposure ------------------------------------------------------------------------------------------------

def test_the_lagging_agc_pumps_as_the_view_brightens_and_darkens(sweep, control):
    """With the lag each frame's exposure error (metered / target) follows how much brighter the scene is than
    over the lag before it (the wall clips as the head comes to it, the far end goes black after the wall);
    without the lag the delivered frames stay near one brightness."""
    cfg = degrade.preset("cctv")
    states = [json.loads(p.read_text()) for p in sorted((sweep / "camera").glob("*.json"))]
    gains = np.array([s["gain"] for s in states])
    metered = np.array([s["metered"] for s in states])
    for k in range(1, len(states)):                           # the documented loop, from the recorded states
        assert gains[k] == pytest.approx(degrade.next_gain(gains[k - 1], metered[k - 1], cfg, 10.0))
    scene = np.log(metered / (gains * np.array([s["flicker"] for s in states])))
    lag = round(10.0 * cfg.ae_lag_s)                          # frames
    brightening = [scene[k] - scene[max(0, k - lag):k].mean() for k in range(1, len(states))]
    assert np.corrcoef(np.log(metered / cfg.ae_target)[1:], brightening)[0, 1] > 0.8
    assert metered.max() / metered.min() > 4
    instant = [degrade.exposure_meter(im, cfg) for im in images(control("instant_ae"))]
    assert max(instant) / min(instant) < 2


# --- resuming ------------------------------------------------------------------------------------------------

def test_a_resumed_dataset_carries_the_agc_on_to_the_same_frames(sweep, tmp_path):
    copy = tmp_path / "copy"
    shutil.copytree(sweep, copy)
    (copy / "transforms.json").unlink()
    for i in (6, 7, 8, 9):
        for folder, suffix in (("images", ".png"), ("camera", ".json"), ("osd", ".png")):
            (copy / folder / f"frame_{i:05d}{suffix}").unlink()
    generate(with_overrides(SceneConfig(), SWEEP), copy)
    for folder in ("images", "camera", "osd"):
        for p in sorted((sweep / folder).iterdir()):
            assert p.read_bytes() == (copy / folder / p.name).read_bytes(), p
