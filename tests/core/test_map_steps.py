"""The map's steps moved out of the chain give what they gave inside it: the refinement run on the kept pairs
after the chain (``chain.refine_pairs``) leaves the Gaussians the reconstruction's own refinement left, and the
chosen frames segmented by one loaded segmenter (``inventory.segment_chosen``) get the probabilities each pair of
frames got from ``segment_frames``."""
from pathlib import Path

import cv2
import numpy as np

from cipher.cipher_addon.core.mapping.chain import IDENTITY, Chain, ChainPair, refine_pairs
from cipher.cipher_addon.core.mapping.inventory import segment_chosen
from cipher.cipher_addon.core.run.semantic_step import segment_frames
from cipher.cipher_addon.core.splats.reconstruct import ReconstructConfig, reconstruct

from core_helpers import given

TUM = Path(__file__).resolve().parents[3] / "shared" / "data" / "real" / "tum_fr1_xyz_pair"


def _frames() -> list[np.ndarray]:
    return [cv2.cvtColor(cv2.imread(str(TUM / name)), cv2.COLOR_BGR2RGB) for name in ("img_prev.png", "img_curr.png")]


def test_refining_the_kept_pairs_after_the_chain_equals_refining_inside_the_reconstruction():
    """The real TUM pair at a working size below its own (the refinement's frames resized as the reconstruction's):
    reconstructed with 3 refinement steps, and without them and then refined by ``refine_pairs``."""
    rgb, K = _frames(), np.loadtxt(TUM / "kinect_params.txt")
    cfg = ReconstructConfig(intrinsics=given(K), refine_steps=3, max_size=320)
    inside = reconstruct(*rgb, cfg)
    after = reconstruct(*rgb, ReconstructConfig(intrinsics=given(K), refine_steps=0, max_size=320))
    unrefined = after.gaussians.means.copy()
    chain = Chain([ChainPair((0, 1), (0, 2), 1.0, after, None, IDENTITY, [])], {}, {0: rgb[0], 1: rgb[1]}, after.K,
                  "given", None)
    refine_pairs(chain, cfg)
    assert not np.array_equal(after.gaussians.means, unrefined)                     # it did refine
    for name in ("means", "sh", "opacities", "scales", "rotations"):
        np.testing.assert_array_equal(getattr(after.gaussians, name), getattr(inside.gaussians, name))
    assert after.info.refine_loss == inside.info.refine_loss and len(after.info.refine_loss) == 3


def test_the_chosen_frames_segmented_by_one_segmenter_as_pair_by_pair():
    rgb = [cv2.resize(im, (128, 96), interpolation=cv2.INTER_AREA) for im in _frames()]
    images = {3: rgb[0], 8: rgb[1], 12: np.ascontiguousarray(rgb[0][:, ::-1])}
    probs, source, _ = segment_chosen(images, None)
    assert sorted(probs) == [3, 8, 12]
    first, last = segment_frames([images[3], images[8]], None, []), segment_frames([images[12]], None, [])
    assert source == first.source
    for frame, expected in zip((3, 8, 12), first.probs + last.probs):
        np.testing.assert_array_equal(probs[frame], expected)
    assert not np.array_equal(probs[3], probs[12])                                  # frames are not interchangeable


def test_segmenter_weights_that_are_not_there_give_no_probabilities_and_say_why(tmp_path):
    probs, reason, _ = segment_chosen({0: np.zeros((32, 32, 3), np.uint8)}, str(tmp_path / "none.pt"))
    assert probs is None and "no segmenter weights" in reason
