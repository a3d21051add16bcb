"""Camera files and dataset folders read back: the principal point's convention (issue 18, case 8), malformed
fields named (cases 13, 14, 16) and paths kept inside the dataset (case 17)."""
import json
from pathlib import Path

import numpy as np
import pytest

from cipher.cipher_addon.core.base.conventions import (intrinsics, principal_point_from_file,
                                                       principal_point_to_file, scale_intrinsics)
from cipher.cipher_addon.core.base.errors import InputError
from cipher.cipher_addon.core.io.cameras import FORMAT_VERSION, intrinsics_json, read_cameras, video_lens
from cipher.cipher_addon.core.io.dataset import inside, read_dataset

EYE = np.eye(4).tolist()


def write(path, obj):
    path.write_text(json.dumps(obj))
    return path


def nerfstudio_ray(meta: dict, u: int, v: int) -> np.ndarray:
    """The camera-space (OpenGL axes) direction nerfstudio gives pixel (column u, row v): its parser takes cx, cy
    as written and its cameras put the pixel's centre at index + 0.5 (``get_image_coords(pixel_offset=0.5)``)."""
    x, y = u + 0.5, v + 0.5
    return np.array([(x - meta["cx"]) / meta["fl_x"], -(y - meta["cy"]) / meta["fl_y"], -1.0])


def opencv_ray(K: np.ndarray, u: int, v: int) -> np.ndarray:
    """The same pixel's direction from K (OpenCV: pixel centres at integers), turned into OpenGL axes."""
    d = np.linalg.solve(K, [u, v, 1.0])
    return d * [1, -1, -1]


def test_the_file_convention_is_half_a_pixel_from_k_and_back():
    assert principal_point_to_file(127.5, 71.5) == (128.0, 72.0)       # a centred 256x144 camera
    assert principal_point_from_file(*principal_point_to_file(3.25, -1.0)) == (3.25, -1.0)
    # Resizing scales the principal point measured from the image corner: a centred camera stays centred.
    K = scale_intrinsics(intrinsics(100, 100, 127.5, 71.5), 0.5, 0.5)
    assert (K[0, 2], K[1, 2]) == (63.5, 35.5)


def test_written_intrinsics_give_nerfstudio_the_rays_of_k(tmp_path):
    K = intrinsics(210.0, 190.0, 131.25, 70.5)
    meta = {"format_version": FORMAT_VERSION, **intrinsics_json(K, 256, 144),
            "frames": [{"file_path": "a.png", "transform_matrix": EYE}]}
    for u, v in [(0, 0), (255, 143), (17, 99)]:
        np.testing.assert_allclose(nerfstudio_ray(meta, u, v), opencv_ray(K, u, v), atol=1e-12)
    np.testing.assert_allclose(read_cameras(write(tmp_path / "cameras.json", meta))[0].K, K)


def test_a_third_party_file_is_read_in_its_convention_and_an_old_cipher_file_as_it_was_written(tmp_path):
    nerfstudio = {"fl_x": 200.0, "cx": 128.0, "cy": 72.0, "w": 256, "h": 144,
                  "frames": [{"file_path": "images/x.png", "transform_matrix": EYE}]}
    cam = read_cameras(write(tmp_path / "third.json", nerfstudio))[0]
    assert (cam.cx, cam.cy) == (127.5, 71.5)
    # CIPHER's own files before format_version 2 held K's cx, cy: a dataset (its video's bitrate) ...
    old_dataset = {**nerfstudio, "cx": 127.5, "cy": 71.5,
                   "video": {"bitrate_kbps": 900, "fl_x": 210.0, "cx": 127.5, "cy": 71.5, "k1": -0.1}}
    path = write(tmp_path / "transforms.json", old_dataset)
    assert (read_cameras(path)[0].cx, read_cameras(path)[0].cy) == (127.5, 71.5)
    Kv, dist = video_lens(path)
    assert (Kv[0, 2], Kv[1, 2]) == (127.5, 71.5) and dist[0] == -0.1
    # ... and a reconstruction (its scale note).
    old_recon = {**nerfstudio, "cx": 127.5, "cy": 71.5, "scale_note": "up to scale"}
    assert read_cameras(write(tmp_path / "cameras.json", old_recon))[0].cx == 127.5
    assert read_cameras(write(tmp_path / "new.json", {**old_recon, "format_version": 2}))[0].cx == 127.0


@pytest.mark.parametrize("video, named", [
    ({"fl_x": 200.0, "cy": 72.0}, "video has no 'cx'"),
    ({"fl_x": 200.0, "cx": 128.0, "cy": 72.0, "k1": "abc"}, "video 'k1' must be a finite number, found 'abc'"),
    ({"fl_x": -1.0, "cx": 128.0, "cy": 72.0}, "video has a non-positive focal length"),
    ("lens", "'video' must be an object"),
])
def test_a_malformed_video_lens_is_named(tmp_path, video, named):
    path = write(tmp_path / "transforms.json", {"frames": [], "video": video})
    with pytest.raises(InputError, match=named) as e:
        video_lens(path)
    assert str(path) in str(e.value)


def test_malformed_intrinsics_are_named(tmp_path):
    base = {"fl_x": 200.0, "cx": 128.0, "cy": 72.0, "w": 256, "h": 144}
    with pytest.raises(InputError, match=r"frames\[0\] has no 'cy'"):
        read_cameras(write(tmp_path / "a.json", {**base, "cy": None,
                                                 "frames": [{"transform_matrix": EYE}]}))
    with pytest.raises(InputError, match=r"frames\[0\] 'fl_x' must be a finite number, found '200'"):
        read_cameras(write(tmp_path / "b.json", {**base, "frames": [{"transform_matrix": EYE, "fl_x": "200"}]}))
    with pytest.raises(InputError, match="expected a JSON object, found list"):
        read_cameras(write(tmp_path / "c.json", []))


def tiny_dataset(folder, frames=None, scene=None):
    """A dataset folder with a transforms.json of two frames (or ``frames``) and optionally a scene.json text."""
    frames = frames if frames is not None else [{"file_path": f"images/frame_{i:05d}.png", "transform_matrix": EYE,
                                                 "depth_file_path": f"depth/frame_{i:05d}.npy"} for i in range(2)]
    write(folder / "transforms.json", {"fl_x": 50.0, "cx": 32.0, "cy": 24.0, "w": 64, "h": 48, "frames": frames})
    if scene is not None:
        (folder / "scene.json").write_text(scene)
    return folder


def test_a_dataset_is_read_with_its_files_inside_it(tmp_path):
    data = read_dataset(tiny_dataset(tmp_path, scene='{"labels": {"1": "wall"}}'))
    assert [f.index for f in data.frames] == [0, 1] and data.scene == {"labels": {"1": "wall"}}
    assert data.frames[1].image == tmp_path / "images" / "frame_00001.png"
    assert data.frames[1].depth == tmp_path / "depth" / "frame_00001.npy" and data.frames[1].mask is None
    assert data.images() == [] and data.lens is None


@pytest.mark.parametrize("frame, named", [
    ({"transform_matrix": EYE}, r"frames\[1\] has no 'file_path'"),
    ({"transform_matrix": EYE, "file_path": 7}, r"frames\[1\].file_path must be a path .* found 7"),
    ({"transform_matrix": EYE, "file_path": "a.png", "depth_file_path": ["x"]},
     r"frames\[1\].depth_file_path must be a path"),
    ({"transform_matrix": EYE, "file_path": "../../../../etc/passwd"},
     r"frames\[1\].file_path = '../../../../etc/passwd' leads outside the dataset folder"),
    ({"transform_matrix": EYE, "file_path": "/etc/passwd"}, "leads outside the dataset folder"),
    ({"transform_matrix": EYE, "file_path": "images/../../x.png"}, "leads outside the dataset folder"),
])
def test_a_malformed_frame_is_named(tmp_path, frame, named):
    tiny_dataset(tmp_path, [{"file_path": "images/a.png", "transform_matrix": EYE}, frame])
    with pytest.raises(InputError, match=named) as e:
        read_dataset(tmp_path)
    assert str(tmp_path / "transforms.json") in str(e.value)


@pytest.mark.parametrize("scene, named", [("{not json", "scene.json: not valid JSON"),
                                          ("[1, 2]", "scene.json: expected a JSON object"),
                                          ('{"labels": [1]}', "scene.json: 'labels' must be an object")])
def test_a_malformed_scene_json_is_named(tmp_path, scene, named):
    with pytest.raises(InputError, match=named):
        read_dataset(tiny_dataset(tmp_path, scene=scene))


def test_a_path_that_climbs_down_and_back_up_inside_the_folder_is_kept_as_written():
    assert inside(Path("/d"), "a/../b/c.png", "x") == Path("/d/a/../b/c.png")
