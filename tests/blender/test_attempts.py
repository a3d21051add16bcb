"""The add-on's Reconstruct tries the next-best pairs as ``cipher run`` does: when the selection's pair does not
reconstruct, the best-ranked pairs that passed follow (``run.attempts`` of them), the report says which failed,
and when none reconstructs the error lists them (headless bpy)."""
import json
import shutil

import bpy
import cv2
import numpy as np
import pytest

from cipher.cipher_addon.blender import analysis

from dataset_helpers import pair_scene


@pytest.fixture(scope="module")
def images(tmp_path_factory):
    return pair_scene(tmp_path_factory.mktemp("attempts")) / "images"


def _selected(images, tmp_path, **settings):
    """A copy of the frames, selected by the operator -> (the scene's settings, the frame files)."""
    folder = tmp_path / "images"
    shutil.copytree(images, folder)
    s = bpy.context.scene.cipher
    s.input_path, s.recon_path, s.refine_steps = str(folder), str(tmp_path / "recon"), 0
    for key, value in settings.items():
        setattr(s, key, value)
    assert bpy.ops.cipher.select_pair() == {"FINISHED"}
    return s, sorted(folder.iterdir())


def test_a_pair_that_does_not_reconstruct_gives_way_to_the_next_best(images, tmp_path, capfd):
    s, files = _selected(images, tmp_path)
    first = (s.frame_a, s.frame_b)
    ranked, overlay = analysis.pairs_to_try(bpy.context.scene, first)
    assert ranked[0] == first and len(ranked) == 3 and overlay is None  # run.attempts, no burnt-in text here
    cv2.imwrite(str(files[first[0]]), np.zeros((180, 320, 3), np.uint8))  # frame A drops out after the selection
    assert bpy.ops.cipher.reconstruct() == {"FINISHED"}
    info = json.loads((tmp_path / "recon" / "reconstruction.json").read_text())
    failed = [tuple(t["pair"]) for t in info["tried_first"]]
    assert failed and failed == ranked[:len(failed)] and all(first[0] in p for p in failed)
    done = tuple(info["source_frames"])
    assert done == ranked[len(failed)] and (s.frame_a, s.frame_b) == done
    assert info["interlace"]["deinterlaced"] is False
    said = capfd.readouterr().out
    assert f"Frames {failed[0][0]} and {failed[0][1]} did not reconstruct" in said
    assert f"from frames {done[0]} and {done[1]}" in said
    images_now = {im["cipher_frame"]: im["cipher_frame_index"] for im in bpy.data.images if im.get("cipher_frame")}
    assert images_now == {"A": done[0], "B": done[1]}


def test_frames_the_user_set_are_tried_alone(images, tmp_path):
    s, _ = _selected(images, tmp_path)
    assert analysis.pairs_to_try(bpy.context.scene, (0, 16)) == ([(0, 16)], None)


def test_when_no_pair_reconstructs_the_error_lists_what_was_tried(images, tmp_path):
    config = tmp_path / "settings.json"
    config.write_text(json.dumps({"reconstruction": {"min_inliers": 100_000, "refine_steps": 0},
                                  "run": {"attempts": 2}}))
    _selected(images, tmp_path, config_path=str(config))
    with pytest.raises(RuntimeError) as err:
        bpy.ops.cipher.reconstruct()
    message = str(err.value)
    assert "Traceback" not in message and "no pair that passed could be reconstructed" in message
    assert message.count("feature matches") == 2, message
    assert not (tmp_path / "recon" / "gaussians.ply").exists()


def test_the_selections_overlay_is_kept_for_reconstruct():
    from cipher.cipher_addon.core.selection.pairs import Selection

    overlay = np.zeros((90, 160), bool)
    overlay[5:12, 10:70] = True                                          # a line of burnt-in text
    selection = Selection((2, 9), "cipher", 1.0, (None, None), 12, {}, "fixed", {}, overlay=overlay)
    analysis.remember_selection(bpy.context.scene, selection, 3)
    pairs, kept = analysis.pairs_to_try(bpy.context.scene, (2, 9))
    assert pairs == [(2, 9)] and np.array_equal(kept, overlay)
