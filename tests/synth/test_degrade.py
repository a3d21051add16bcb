"""Tests of the camera realism model against independent computations (cv2 projection, analytic planes, the
noise model's variance), not against its own output."""
import cv2
import numpy as np
import pytest

from cipher.cipher_addon.core.base import conventions
from cipher.cipher_addon.core.base.errors import ConfigError
from cipher.synth import degrade

W, H = 160, 120
K = conventions.intrinsics(100.0, 100.0, W / 2 - 0.5, H / 2 - 0.5)


def bilinear(img, x, y):
    """float64 bilinear sample of (H, W) img at float coordinates."""
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = x - x0, y - y0
    return (img[y0, x0] * (1 - fx) * (1 - fy) + img[y0, x0 + 1] * fx * (1 - fy)
            + img[y0 + 1, x0] * (1 - fx) * fy + img[y0 + 1, x0 + 1] * fx * fy)


# --- distortion ----------------------------------------------------------------------------------------------

def test_no_distortion_gives_no_maps():
    assert degrade.distortion_maps(K, degrade.preset("clean"), W, H) is None


@pytest.mark.parametrize("name", ["realistic", "harsh"])
def test_maps_invert_cv2_projection(name):
    cfg = degrade.preset(name, p1=0.002, p2=-0.001)
    map_x, map_y = degrade.distortion_maps(K, cfg, W, H)
    rng = np.random.default_rng(0)
    pts = np.column_stack([rng.uniform(-0.9, 0.9, (500, 2)), np.ones(500)]) * rng.uniform(0.5, 5, (500, 1))
    distorted = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), K, cfg.dist_coeffs)[0][:, 0]
    pinhole = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), K, None)[0][:, 0]
    keep = (distorted[:, 0] >= 0) & (distorted[:, 0] < W - 1) & (distorted[:, 1] >= 0) & (distorted[:, 1] < H - 1)
    assert keep.sum() > 200
    u, v = distorted[keep].T
    got = np.column_stack([bilinear(map_x, u, v), bilinear(map_y, u, v)])
    assert np.abs(got - pinhole[keep]).max() < 0.05


def test_maps_mark_pixels_the_lens_cannot_reach_as_outside():
    cfg = degrade.preset("clean", k1=-0.5)  # r_d = r (1 - r^2 / 2) peaks at 0.54 < the corners' 1.0: fold-over
    map_x, map_y = degrade.distortion_maps(K, cfg, W, H)
    reached = map_x >= 0
    vv, uu = np.mgrid[0:H, 0:W]
    r_d = np.hypot((uu - K[0, 2]) / K[0, 0], (vv - K[1, 2]) / K[1, 1])
    peak = np.sqrt(2 / 3) * (1 - 1 / 3)
    assert reached[r_d < 0.95 * peak].all() and not reached[r_d > peak].any()
    rays = np.column_stack([(map_x[reached] - K[0, 2]) / K[0, 0], (map_y[reached] - K[1, 2]) / K[1, 1],
                            np.ones(reached.sum())])
    back = cv2.projectPoints(rays, np.zeros(3), np.zeros(3), K, cfg.dist_coeffs)[0][:, 0]
    vv, uu = np.nonzero(reached)
    assert np.abs(back - np.column_stack([uu, vv])).max() < 1e-2


# --- sensor and exposure -------------------------------------------------------------------------------------

@pytest.mark.parametrize("level", [0.02, 0.3])
def test_noise_variance_matches_the_model(level):
    cfg = degrade.preset("realistic", auto_exposure=False, full_well_e=1000.0, read_noise_e=5.0)
    gain = 4.0
    flat = np.full((200, 200, 3), level, np.float32)
    noisy = degrade.sensor_noise(flat, gain, cfg, np.random.default_rng(1)).astype(np.float64)
    model = (level * cfg.full_well_e + cfg.read_noise_e ** 2) / cfg.full_well_e ** 2 * gain ** 2
    assert noisy.var() == pytest.approx(model, rel=0.05)
    assert noisy.mean() == pytest.approx(level * gain, rel=0.01)


def test_clean_preset_is_noise_free_and_exact():
    flat = np.full((H, W, 3), 0.05, np.float32)
    cfg = degrade.preset("clean")
    out, info = degrade.apply_camera(flat, np.ones((H, W), np.float32), K, None, np.eye(4), None, cfg, 3, 0)
    assert info["gain"] == pytest.approx(0.18 / 0.05) and info["flicker"] == 1.0
    expected = round((1.055 * 0.18 ** (1 / 2.4) - 0.055) * 255)  # sRGB of mid grey
    assert (out == expected).all()
    again, _ = degrade.apply_camera(flat, np.ones((H, W), np.float32), K, None, np.eye(4), None, cfg, 4, 9)
    assert np.array_equal(out, again)


def test_auto_exposure_reaches_target_and_respects_the_gain_clip():
    rng = np.random.default_rng(2)
    cfg = degrade.preset("clean")
    depth = np.ones((H, W), np.float32)
    dark = rng.uniform(0.005, 0.025, (H, W, 3)).astype(np.float32)
    out, info = degrade.apply_camera(dark, depth, K, None, np.eye(4), None, cfg, 0, 0)
    srgb = out / 255.0
    linear = np.where(srgb <= 0.04045, srgb / 12.92, ((srgb + 0.055) / 1.055) ** 2.4)
    assert (linear @ degrade.LUMA).mean() == pytest.approx(cfg.ae_target, rel=0.03)
    assert info["gain"] * (dark @ degrade.LUMA).mean() == pytest.approx(cfg.ae_target, rel=1e-4)
    for scale, clip in [(1e-4, cfg.ae_max_gain), (100.0, cfg.ae_min_gain)]:
        _, info = degrade.apply_camera(dark * scale, depth, K, None, np.eye(4), None, cfg, 0, 0)
        assert info["gain"] == clip


def test_auto_exposure_ignores_the_black_border_of_distortion():
    cfg = degrade.preset("clean", k1=-0.3)
    maps = degrade.distortion_maps(K, cfg, W, H)
    valid = (maps[0] >= 0) & (maps[0] <= W - 1) & (maps[1] >= 0) & (maps[1] <= H - 1)
    assert not valid.all()
    flat = np.full((H, W, 3), 0.05, np.float32)
    _, info = degrade.apply_camera(flat, np.ones((H, W), np.float32), K, None, np.eye(4), None, cfg, 0, 0, maps)
    assert info["gain"] == pytest.approx(0.18 / 0.05, rel=1e-3)


# --- motion blur ---------------------------------------------------------------------------------------------

def sideways(dx):
    pose = np.eye(4)
    pose[0, 3] = dx
    return pose


def test_motion_blur_off_is_identity():
    img = np.random.default_rng(3).random((H, W, 3)).astype(np.float32)
    depth = np.full((H, W), 2.0, np.float32)
    assert degrade.motion_blur(img, depth, K, sideways(-0.3), np.eye(4), sideways(0.3), 0.0, 8) is img
    assert degrade.motion_blur(img, depth, K, None, np.eye(4), None, 0.9, 8) is img


def test_sideways_motion_blurs_a_vertical_line_horizontally():
    z, step, shutter, col, row = 2.0, 0.3, 0.8, 80, 30
    img = np.zeros((H, W, 3), np.float32)
    img[:, col] = 1.0
    img[row, :] = 1.0
    # The GL camera at the identity looks down -z: a fronto-parallel plane at depth z.
    out = degrade.motion_blur(img, np.full((H, W), z, np.float32), K, sideways(-step), np.eye(4), sideways(step),
                              shutter, 48)[..., 0]
    extent = K[0, 0] * shutter * step / z  # 12 px
    profile = out[90]
    support = np.nonzero(profile > 1e-4)[0]
    assert extent - 1 <= support[-1] - support[0] <= extent + 2
    assert abs(support.mean() - col) <= 1
    assert profile.sum() == pytest.approx(1.0, rel=1e-3)
    assert profile.max() < 2.0 / extent
    assert np.allclose(out[60:], out[90], atol=1e-6)  # every row blurred alike: nothing vertical
    assert np.allclose(out[:, 20], img[:, 20, 0], atol=1e-6)  # the horizontal line keeps its rows


def test_blur_at_the_start_of_a_video_uses_only_the_coming_motion():
    z, step, shutter, col = 2.0, 0.3, 0.8, 80
    img = np.zeros((H, W, 3), np.float32)
    img[:, col] = 1.0
    out = degrade.motion_blur(img, np.full((H, W), z, np.float32), K, None, np.eye(4), sideways(step),
                              shutter, 48)[90, :, 0]
    half = K[0, 0] * shutter / 2 * step / z  # moving right, the scene slides left by 6 px
    support = np.nonzero(out > 1e-4)[0]
    assert col - half - 1 <= support[0] <= col - half + 1 and support[-1] <= col + 1


def test_pose_interpolation_follows_the_rotation_geodesic():
    quarter = np.eye(4)
    quarter[:3, :3] = cv2.Rodrigues(np.array([0.0, 0.0, np.pi / 2]))[0]
    quarter[:3, 3] = [2.0, 0.0, 0.0]
    half = degrade._pose_toward(np.eye(4), quarter, 0.5)
    assert np.allclose(half[:3, :3], cv2.Rodrigues(np.array([0.0, 0.0, np.pi / 4]))[0])
    assert np.allclose(half[:3, 3], [1.0, 0.0, 0.0])


# --- determinism ---------------------------------------------------------------------------------------------

def frame(cfg, frame_index, seed=7):
    img = np.random.default_rng(4).uniform(0, 0.05, (H, W, 3)).astype(np.float32)
    depth = np.full((H, W), 2.0, np.float32)
    maps = degrade.distortion_maps(K, cfg, W, H)
    return degrade.apply_camera(img, depth, K, sideways(-0.05), np.eye(4), sideways(0.05), cfg, seed,
                                frame_index, maps)[0]


def test_frames_are_reproducible_and_noise_changes_per_frame():
    cfg = degrade.preset("harsh")
    first = frame(cfg, 5)
    assert np.array_equal(first, frame(cfg, 5))
    assert not np.array_equal(first, frame(cfg, 6))
    assert not np.array_equal(first, frame(cfg, 5, seed=8))


def test_droplets_are_static_and_particles_are_not():
    quiet = dict(flicker=0.0, shot_noise=False, read_noise_e=0.0, particles=0)
    drops = degrade.preset("realistic", droplets=3, **quiet)
    assert np.array_equal(frame(drops, 0), frame(drops, 11))
    assert not np.array_equal(frame(drops, 0), frame(degrade.preset("realistic", **quiet), 0))
    specks = degrade.preset("realistic", **{**quiet, "particles": 5})
    assert not np.array_equal(frame(specks, 0), frame(specks, 1))


# --- validation ----------------------------------------------------------------------------------------------

@pytest.mark.parametrize("field, value", [
    ("vignetting", 1.5), ("motion_blur_shutter", 1.2), ("full_well_e", 0.0), ("read_noise_e", -1.0),
    ("motion_blur_samples", 0), ("droplets", -1), ("particles", 2.5), ("video_bitrate_kbps", 0.0),
    ("ae_max_gain", 0.1), ("flicker", -0.1), ("k1", float("nan")), ("auto_exposure", 1), ("ae_target", 0.0),
])
def test_bad_values_name_the_field(field, value):
    with pytest.raises(ConfigError, match=rf"degrade\.{field} must be"):
        degrade.preset("realistic", **{field: value})


def test_presets_and_their_errors():
    assert degrade.preset("realistic") == degrade.DegradeConfig()
    assert degrade.preset("harsh", particles=0).particles == 0
    assert set(degrade.preset("clean").to_dict()) == {f for f in degrade.DegradeConfig.__dataclass_fields__}
    with pytest.raises(ConfigError, match="clean, realistic, harsh"):
        degrade.preset("nope")
    with pytest.raises(ConfigError, match="colour"):
        degrade.preset("clean", colour=1)
