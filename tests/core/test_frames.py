"""Frame sources: a dataset's video or its images, and reading a few frames, checked against the pixels written."""
import json
import shutil

import cv2
import numpy as np
import pytest

from cipher.cipher_addon.core.base import atomic
from cipher.cipher_addon.core.base.errors import InputError
from cipher.cipher_addon.core.io.frames import frame_name, is_dataset, open_source

W, H, N = 64, 48, 6


def frames_rgb(n=N, seed=0):
    """``n`` random (H, W, 3) uint8 RGB frames."""
    return list(np.random.default_rng(seed).integers(0, 256, (n, H, W, 3), dtype=np.uint8))


def write_video(path, frames, fps=10.0):
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (W, H))
    assert writer.isOpened()
    for rgb in frames:
        writer.write(np.ascontiguousarray(rgb[..., ::-1]))
    writer.release()


@pytest.fixture
def dataset(tmp_path):
    """A dataset folder with ``transforms.json`` (fps 7.5), ``images/`` and a ``video.mp4`` -> (folder, frames)."""
    frames = frames_rgb()
    (tmp_path / "images").mkdir()
    for i, rgb in enumerate(frames):
        atomic.write_png(tmp_path / "images" / frame_name(i), rgb)
    write_video(tmp_path / "video.mp4", frames)
    (tmp_path / "transforms.json").write_text(json.dumps({
        "fps": 7.5, "fl_x": 50.0, "cx": W / 2, "cy": H / 2, "w": W, "h": H,
        "frames": [{"file_path": f"images/{frame_name(i)}", "transform_matrix": np.eye(4).tolist()} for i in range(N)]}))
    return tmp_path, frames


def test_a_dataset_gives_its_video_or_with_prefer_images_its_images(dataset):
    folder, frames = dataset
    video = open_source(folder)
    assert video.kind == "video" and video.video == folder / "video.mp4" and video.fps == 7.5
    images = open_source(folder, prefer_images=True)
    assert images.kind == "images" and images.fps == 7.5 and images.count == N
    assert images.images == [folder / "images" / frame_name(i) for i in range(N)]
    shutil.rmtree(folder / "images")
    assert open_source(folder, prefer_images=True).kind == "video"  # no images: the video all the same


def test_prefer_images_changes_nothing_for_a_video_or_an_image_folder(dataset):
    folder, _ = dataset
    assert open_source(folder / "video.mp4", prefer_images=True).video == folder / "video.mp4"
    source = open_source(folder / "images", prefer_images=True)
    assert source.kind == "images" and source.count == N and source.fps is None


def test_an_empty_images_folder_of_a_dataset_is_an_input_error(dataset):
    folder, _ = dataset
    for p in (folder / "images").iterdir():
        p.unlink()
    with pytest.raises(InputError, match="no images"):
        open_source(folder, prefer_images=True)


def test_is_dataset_needs_a_folder_with_a_transforms_json_file(tmp_path):
    assert not is_dataset(tmp_path)
    (tmp_path / "transforms.json").mkdir()
    assert not is_dataset(tmp_path)
    (tmp_path / "transforms.json").rmdir()
    (tmp_path / "transforms.json").write_text("{}")
    assert is_dataset(tmp_path) and is_dataset(str(tmp_path)) and not is_dataset(tmp_path / "transforms.json")
    assert not is_dataset(tmp_path / "missing")


def test_frame_names_are_zero_padded_and_sort_in_frame_order():
    assert frame_name(0) == "frame_00000.png" and frame_name(12) == "frame_00012.png"
    names = [frame_name(i) for i in (3, 120, 7, 99999, 10)]
    assert sorted(names) == [frame_name(i) for i in sorted((3, 120, 7, 99999, 10))]


def test_read_gives_the_written_pixels_of_just_the_wanted_images(dataset):
    folder, frames = dataset
    source = open_source(folder / "images")
    got = source.read([4, 1, 4])
    assert sorted(got) == [1, 4]
    for i, rgb in got.items():
        assert rgb.dtype == np.uint8 and rgb.shape == (H, W, 3) and rgb.flags["C_CONTIGUOUS"]
        np.testing.assert_array_equal(rgb, frames[i])
    assert source.read([]) == {}
    with pytest.raises(InputError, match=f"frame {N} is past the last frame \\({N - 1}\\)"):
        source.read([0, N])


def test_read_only_reads_the_wanted_images(dataset):
    folder, frames = dataset
    source = open_source(folder / "images")
    (folder / "images" / frame_name(0)).write_bytes(b"not a png")
    np.testing.assert_array_equal(source.read([2])[2], frames[2])
    with pytest.raises(InputError, match="cannot read the image"):
        source.read([0])


def test_read_of_a_video_gives_the_decoded_frames_at_those_indices(dataset):
    folder, _ = dataset
    source = open_source(folder)
    decoded = dict(source.frames())  # the reference: every frame, decoded in order
    assert len(decoded) == N
    got = source.read([N - 1, 2])
    assert sorted(got) == [2, N - 1]
    for i, rgb in got.items():
        np.testing.assert_array_equal(rgb, decoded[i])
    with pytest.raises(InputError, match=f"frame {N + 3} is past the last frame"):
        source.read([1, N + 3])
