"""The segmenter (network, shipped weights, a user's command), the clustering and IoU helpers and the defect scores,
without the generator (issue #7); fusion on a generated culvert is in tests/generated/test_semantics.py."""
import shlex
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from cipher.cipher_addon.cli import main
from cipher.cipher_addon.core.base.labels import NUM_CLASSES
from cipher.cipher_addon.core.semantics import segmenter as seg
from cipher.cipher_addon.core.semantics import fusion as S
from cipher.cipher_addon.core.geometry.align import Sim3

torch = pytest.importorskip("torch")
ROOT = Path(__file__).resolve().parents[2]
REAL = ROOT.parent / "shared" / "data" / "real"
PY = shlex.quote(sys.executable)


# ---------------------------------------------------------------------------------------------- the network
def test_network_shapes_and_size():
    torch.manual_seed(0)
    model = seg.SegmenterNet()
    assert 300_000 <= seg.parameter_count(model) <= 1_500_000
    rgb = np.random.default_rng(0).integers(0, 256, (37, 53, 3), dtype=np.uint8)   # not a multiple of 16
    probs, feat = seg.segment(model, rgb)
    assert probs.shape == (37, 53, NUM_CLASSES) and probs.dtype == np.float32
    assert feat.shape == (37, 53, seg.FEATURE_DIM) and feat.dtype == np.float32
    np.testing.assert_allclose(probs.sum(-1), 1, atol=1e-5)
    # The features are what the head reads: the head applied to them gives the same probabilities.
    logits = model.head(torch.from_numpy(feat).permute(2, 0, 1)[None])[0].permute(1, 2, 0)
    np.testing.assert_allclose(torch.softmax(logits, -1).detach().numpy(), probs, atol=1e-5)
    with pytest.raises(seg.InputError):
        seg.segment(model, rgb.astype(np.float32))


def test_segment_all_in_threads_equals_one_frame_at_a_time():
    torch.manual_seed(2)
    model = seg.SegmenterNet()                                   # left in training mode: segment_all restores it
    rng = np.random.default_rng(2)
    frames = [rng.integers(0, 256, (40, 70, 3), dtype=np.uint8) for _ in range(3)]
    out = seg.segment_all(model, frames)
    assert model.training
    model.eval()
    for rgb, (probs, feat) in zip(frames, out):                  # the plain forward, torch's own threads
        with torch.no_grad():
            logits, ref_feat = model(seg.to_input(rgb)[0])
        np.testing.assert_allclose(probs, torch.softmax(logits[0, :, :40, :70], 0).permute(1, 2, 0), atol=1e-6)
        np.testing.assert_allclose(feat, ref_feat[0, :, :40, :70].permute(1, 2, 0), atol=1e-5)


def test_weights_round_trip(tmp_path):
    torch.manual_seed(1)
    model = seg.SegmenterNet().eval()
    path = seg.save_weights(model, tmp_path / "w.pt")
    again = seg.load_segmenter(path)
    rgb = np.random.default_rng(1).integers(0, 256, (48, 64, 3), dtype=np.uint8)
    np.testing.assert_array_equal(seg.segment(model, rgb)[0], seg.segment(again, rgb)[0])
    (tmp_path / "bad.pt").write_bytes(b"not torch")
    with pytest.raises(seg.SegmentationError, match="cannot read"):
        seg.load_segmenter(tmp_path / "bad.pt")
    with pytest.raises(seg.SegmentationError, match="no segmenter weights"):
        seg.load_segmenter(tmp_path / "missing.pt")


# ---------------------------------------------------------------------------------------- user's segmenter
def _command(body: str) -> str:
    code = f"import sys, numpy as np, cv2; h, w = cv2.imread(sys.argv[1]).shape[:2]; {body}"
    return f"{PY} -c {shlex.quote(code)} {{image}} {{out}}"


@pytest.fixture
def image(tmp_path):
    path = tmp_path / "frame.png"
    cv2.imwrite(str(path), np.full((36, 64, 3), 90, np.uint8))
    return path


def test_command_contract_uniform(image):
    probs = seg.segment_with_command(_command("np.save(sys.argv[2], np.full((h, w, 9), 1 / 9, np.float32))"), image)
    assert probs.shape == (36, 64, 9) and probs.dtype == np.float32
    np.testing.assert_allclose(probs.sum(-1), 1, atol=1e-5)


@pytest.mark.parametrize("body, message", [
    ("np.save(sys.argv[2], np.full((h, w, 5), 0.2, np.float32))", r"shape \(36, 64, 5\).*\(36, 64, 9\)"),
    ("np.save(sys.argv[2], np.full((w, h, 9), 1 / 9, np.float32))", r"shape \(64, 36, 9\)"),
    ("np.save(sys.argv[2], np.full((h, w, 9), 0.2, np.float32))", r"sum to 1 .*sum to 1\.8"),
    ("a = np.full((h, w, 9), 1 / 9, np.float32); a[3, 4, 0] = np.nan; np.save(sys.argv[2], a)", "non-finite"),
    ("np.save(sys.argv[2], np.zeros((h, w, 9), np.int64))", "float32"),
    ("sys.exit(3)", "exited with status 3"),
    ("pass", "wrote nothing"),
])
def test_command_contract_errors(image, body, message):
    with pytest.raises(seg.SegmentationError, match=message):
        seg.segment_with_command(_command(body), image)


def test_command_that_cannot_start(image):
    with pytest.raises(seg.SegmentationError, match="cannot run"):
        seg.segment_with_command("/nonexistent/segmenter {image} {out}", image)
    with pytest.raises(seg.SegmentationError, match="placeholders"):
        seg.segment_with_command("tool {img} {out}", image)


def test_cipher_segment_page(tmp_path, image, capsys):
    out = tmp_path / "seg"
    assert main(["segment", str(image.parent), "--out", str(out), "--quiet", "--segmenter",
                 _command("np.save(sys.argv[2], np.eye(9, dtype=np.float32)[np.full((h, w), 4)])")]) == 0
    page = (out / "index.html").read_text()
    assert "Unverified on these frames" in page and "pole 100.0%" in page
    assert (cv2.imread(str(out / "labels" / "frame.png"), cv2.IMREAD_UNCHANGED) == 4).all()


@pytest.mark.skipif(not (REAL / "sewer_stills").is_dir(), reason="the real sewer stills are not here")
def test_cipher_segment_real_stills(tmp_path):
    out = tmp_path / "real"
    assert main(["segment", str(REAL / "sewer_stills"), "--out", str(out), "--quiet"]) == 0
    page = (out / "index.html").read_text()
    assert "Unverified on these frames" in page and "Co-UDlabs" in page
    assert len(list((out / "overlays").glob("*.png"))) == 8


# ---------------------------------------------------------------------------------------------- clustering
def test_components_and_clusters():
    assert list(S._components(5, np.array([[0, 1], [3, 4], [4, 1]]))) == [0, 0, 2, 0, 0]
    rng = np.random.default_rng(0)
    blob = lambda c: rng.normal(c, 0.02, (200, 3))  # noqa: E731
    pts = np.concatenate([blob([0, 0, 0]), blob([1, 0, 0])])
    comp = S.cluster_points(pts, np.full(len(pts), 0.01))
    assert len(np.unique(comp)) == 2 and len(np.unique(comp[:200])) == 1
    # A line sampled ever more sparsely (a surface seen further away) stays one component.
    t = np.cumsum(np.geomspace(0.01, 0.2, 60))
    line = np.column_stack([t, np.zeros_like(t), np.zeros_like(t)])
    assert len(np.unique(S.cluster_points(line, np.geomspace(0.01, 0.2, 60) / 1.5))) == 1


def test_iou_helpers():
    true = np.array([[0, 1, 1], [2, 2, 1]])
    pred = np.array([[0, 1, 2], [2, 2, 1]])
    ious = S.iou_per_class(pred, true, [0, 1, 2, 3])
    assert ious[0] == 1.0 and ious[1] == pytest.approx(2 / 3) and ious[2] == pytest.approx(2 / 3)
    assert ious[3] is None
    assert S.mean_iou(ious) == pytest.approx((1 + 4 / 3) / 3)


def test_defect_scores_on_exact_and_shifted_positions():
    scene = {"culvert": {"rise_m": 1.5, "perimeter_m": np.pi * 1.5},
             "defects": [{"kind": "pole", "instance": 1, "position": [0.5, 4.0, 1.2], "distance_along_axis_m": 4.0,
                          "clock_deg": float(np.degrees(np.arctan2(0.5, 0.45))), "extent_m": [0.03, 0.3],
                          "axis": [-1, 0, 0]},
                         {"kind": "corrosion", "instance": 2, "position": [0.0, 6.0, 1.5],
                          "distance_along_axis_m": 6.0, "clock_deg": 0.0, "extent_m": [0.4, 0.6]}]}
    found = [{"type": d["kind"], "centroid": d["position"]} for d in scene["defects"]]
    identity = Sim3(1.0, np.eye(3), np.zeros(3))
    exact = S.defect_scores(found, scene, identity)
    assert exact["precision"] == 1 and exact["recall"] == 1
    moved = S.defect_scores(found, scene, Sim3(1.0, np.eye(3), np.array([0.0, 0.7, 0.0])))
    assert moved["per_type"]["pole"]["recall"] == 0 and moved["per_type"]["corrosion"]["recall"] == 0
    # Within the corrosion patch's extent plus the tolerance still matches.
    near = S.defect_scores(found, scene, Sim3(1.0, np.eye(3), np.array([0.0, 0.45, 0.0])))
    assert near["per_type"]["corrosion"]["recall"] == 1 and near["per_type"]["pole"]["recall"] == 0
    only_pole = S.defect_scores(found[:1], scene, identity, visible_instances={1})
    assert only_pole["recall"] == 1 and only_pole["per_type"]["corrosion"]["true"] == 0
