"""Interlaced video, generated: the generator's own (``camera_model.interlace``: the bottom field half a frame
later), and frames woven from two consecutive renders (a stronger combing). The combing is found, the frames are
rebuilt from their top field for the selection and the reconstruction, and the verified depth stays within 20 %
of the same scene's progressive frames'."""
import dataclasses
import json

import cv2
import numpy as np
import pytest

from cipher.cipher_addon.core.io.frames import open_source
from cipher.cipher_addon.core.io.interlace import COMBING_LIMIT, check_source, deinterlace
from cipher.cipher_addon.core.run.config import RunConfig
from cipher.cipher_addon.core.run.job import run
from cipher.cipher_addon.core.selection.pairs import select_pair
from cipher.cipher_addon.core.splats.folder import intrinsics_from_transforms
from cipher.cipher_addon.core.splats.reconstruct import ReconstructConfig, reconstruct
from cipher.synth.config import SceneConfig, with_overrides
from cipher.synth.dataset import generate

from core.test_interlace import weave
from dataset_helpers import PAIR_SCENE, load, pair_scene


@pytest.fixture(scope="module")
def renders(tmp_path_factory):
    """18 renders of ``PAIR_SCENE``'s culvert (Workbench, clean camera), read back -> (frames, K)."""
    out = tmp_path_factory.mktemp("interlace")
    generate(with_overrides(SceneConfig(), {**PAIR_SCENE, "frames": 18}), out)
    tf, _, _, K = load(out)
    return [cv2.imread(str(out / f["file_path"]))[..., ::-1].copy() for f in tf["frames"]], K


def _folder(path, frames):
    path.mkdir()
    for k, im in enumerate(frames):
        cv2.imwrite(str(path / f"frame_{k:02d}.png"), im[..., ::-1])
    return path


def test_interlaced_frames_are_found_and_rebuilt_and_keep_the_verified_depth(renders, tmp_path):
    frames, K = renders
    woven = [weave(frames[2 * k], frames[2 * k + 1]) for k in range(len(frames) // 2)]
    chosen = select_pair(open_source(_folder(tmp_path / "woven", woven)))
    assert chosen.interlace.field == 0 and chosen.to_json()["interlace"]["deinterlaced"]
    assert chosen.interlace.combing > 2.0                                 # measured 2.8; progressive 0.33
    progressive = select_pair(open_source(_folder(tmp_path / "progressive", frames[::2])))
    assert progressive.interlace.field is None and progressive.interlace.combing < 0.7
    # Woven frames 0 and 8 hold renders 0 and 16 in their top fields. Verified depth measured: progressive
    # 32 % and 75 % of the two frames, rebuilt 26 % and 63 % (0.84 of it over both), woven as they are 16 % and 41 %.
    cfg = ReconstructConfig(intrinsics=(K[0, 0], K[1, 1], K[0, 2], K[1, 2]), refine_steps=0)
    verified = {name: np.sum(reconstruct(*pair, cfg).info.verified_fraction) for name, pair in (
        ("progressive", (frames[0], frames[16])), ("rebuilt", (deinterlace(woven[0]), deinterlace(woven[8]))),
        ("woven", (woven[0], woven[8])))}
    assert verified["rebuilt"] >= 0.8 * verified["progressive"], verified
    assert verified["woven"] < verified["rebuilt"], verified


def test_a_run_on_interlaced_frames_reconstructs_the_rebuilt_frames_and_says_so(renders, tmp_path):
    frames, _ = renders
    woven = [weave(frames[2 * k], frames[2 * k + 1]) for k in range(len(frames) // 2)]
    result = run(_folder(tmp_path / "woven", woven), tmp_path / "run",
                 RunConfig(reconstruction=ReconstructConfig(refine_steps=0), semantics=False))
    a, b = result.pair
    for tag, index in zip("ab", (a, b)):
        saved = cv2.imread(str(tmp_path / "run" / "frames" / f"frame_{tag}_{index:05d}.png"))[..., ::-1]
        np.testing.assert_array_equal(saved, deinterlace(woven[index]))
    said = json.loads((tmp_path / "run" / "reconstruction" / "reconstruction.json").read_text())["interlace"]
    assert said["deinterlaced"] and said["field"] == 0
    assert json.loads((tmp_path / "run" / "selection.json").read_text())["interlace"] == said
    assert "deinterlaced (rebuilt from the top field)" in (tmp_path / "run" / "report.html").read_text()


def test_the_generators_interlaced_video_is_found_and_keeps_the_verified_depth(tmp_path):
    progressive = pair_scene(tmp_path / "progressive")
    interlaced = tmp_path / "interlaced"
    generate(dataclasses.replace(with_overrides(SceneConfig(), PAIR_SCENE), camera_model={"interlace": True}),
             interlaced)
    cfg = ReconstructConfig(intrinsics=intrinsics_from_transforms(progressive / "transforms.json", 320, 180),
                            refine_steps=0)
    verified = {}
    for name, path in (("progressive", progressive), ("interlaced", interlaced)):
        for prefer_images in (True, False):                               # its images and its video
            source, found = check_source(open_source(path, prefer_images=prefer_images))
            assert (found.field == 0) == (name == "interlaced"), (name, found)
        source, _ = check_source(open_source(path, prefer_images=True))
        frames = source.read([6, 14])
        verified[name] = sum(reconstruct(frames[6], frames[14], cfg).info.verified_fraction)
    # Measured: combing 1.80 interlaced, 0.33 progressive; verified depth 0.88 of the progressive frames' (0.82
    # without the rebuild: at half a frame of dolly motion the combing is mild).
    assert found.combing > COMBING_LIMIT
    assert verified["interlaced"] >= 0.8 * verified["progressive"], verified
