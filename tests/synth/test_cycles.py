"""Cycles renders (slow): the image is a lit culvert and the truth does not depend on the engine."""
import cv2
import pytest

from cipher.synth.config import SceneConfig, with_overrides
from cipher.synth.dataset import generate

pytestmark = pytest.mark.slow


def test_cycles_and_workbench_share_exact_truth(tmp_path):
    base = dict(frames=2, resolution="128x72", samples=4, seed=9, degrade="realistic")
    cycles = generate(with_overrides(SceneConfig(), base), tmp_path / "cycles")
    workbench = generate(with_overrides(SceneConfig(), {**base, "engine": "workbench"}), tmp_path / "workbench")
    for name in ("depth/frame_00001.npy", "masks/frame_00001.png", "instances/frame_00001.png"):
        a, b = (ds.path / name for ds in (cycles, workbench))
        assert a.read_bytes() == b.read_bytes(), name
    image = cv2.imread(str(cycles.path / "images/frame_00000.png"))
    lum = image.mean(axis=2)
    # Lit by the headlamp: bright walls near the camera, a dark far end, real texture.
    assert 40 < lum.mean() < 200 and lum.std() > 15
    assert lum[30:42, 58:70].mean() < lum.mean()  # the vanishing point is darker than the frame
