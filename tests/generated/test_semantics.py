"""Semantic fusion into Gaussians and the defect list on a generated culvert, against its true labels, instances
and defects; the whole run with and without semantics (issue #7)."""
import json

import cv2
import numpy as np
import pytest

from cipher.cipher_addon.core.base.labels import NUM_CLASSES
from cipher.cipher_addon.core.semantics import defect_file
from cipher.cipher_addon.core.semantics import fusion as S
from cipher.cipher_addon.core.geometry.align import align_two_cameras
from cipher.cipher_addon.core.io.cameras import read_cameras
from cipher.cipher_addon.core.io.gaussians import Gaussians
from cipher.cipher_addon.core.io.ply import read_points
from cipher.synth.config import SceneConfig, with_overrides
from cipher.synth.dataset import generate

torch = pytest.importorskip("torch")


# --------------------------------------------------------------------------------- fusion on a reconstruction
@pytest.fixture(scope="module")
def culvert_rec(tmp_path_factory):
    """The issue's scene: a 320x180 Workbench dolly culvert, reconstructed from frames 0 and 16 (true intrinsics;
    no colour refinement, which the labels do not depend on)."""
    from cipher.cipher_addon.core.splats.reconstruct import ReconstructConfig, reconstruct

    out = tmp_path_factory.mktemp("sem_culvert")
    generate(with_overrides(SceneConfig(), dict(engine="workbench", degrade="clean", resolution="320x180", frames=17,
                                                diameter=1.5, seed=4)), out)
    tf = json.loads((out / "transforms.json").read_text())
    cams = read_cameras(out / "transforms.json")
    rec = reconstruct(out / tf["frames"][0]["file_path"], out / tf["frames"][16]["file_path"],
                      ReconstructConfig(intrinsics=(cams[0].fl_x, cams[0].fl_y, cams[0].cx, cams[0].cy),
                                        refine_steps=0))
    masks = [cv2.imread(str(out / tf["frames"][i]["mask_path"]), cv2.IMREAD_UNCHANGED) for i in (0, 16)]
    inst = [cv2.imread(str(out / tf["frames"][i]["instance_path"]), cv2.IMREAD_UNCHANGED) for i in (0, 16)]
    sim = align_two_cameras(rec.c2w_gl[0], rec.c2w_gl[1], cams[0].c2w, cams[16].c2w)
    return out, rec, masks, inst, sim, cams


def _one_hot(masks):
    return [np.eye(NUM_CLASSES, dtype=np.float32)[m] for m in masks]


def _gt(out):
    gt = read_points(out / "gt_points.ply")
    return np.column_stack([gt["x"], gt["y"], gt["z"]]), gt["label"]


def test_fuse_true_labels_label_accuracy(culvert_rec):
    out, rec, masks, _, sim, _ = culvert_rec
    view, pixel = rec.origins
    assert len(view) == len(pixel) == len(rec.gaussians)
    # Each Gaussian came from the pixel it projects onto in its own view (no refinement moved it).
    W = rec.w2c[view]
    X = np.einsum("nij,nj->ni", W[:, :3, :3], rec.gaussians.means.astype(float)) + W[:, :3, 3]
    uv = (X[:, :2] / X[:, 2:]) * np.diag(rec.K)[:2] + rec.K[:2, 2]
    assert np.abs(uv - pixel).max() < 0.01
    fused = S.fuse_views(rec, *_one_hot(masks))
    assert fused.shape == (len(rec.gaussians), NUM_CLASSES)
    np.testing.assert_allclose(fused.sum(1), 1, atol=1e-5)
    acc = S.label_accuracy_3d(fused.argmax(1), sim.apply(rec.gaussians.means), *_gt(out))
    assert acc > 0.9


def test_fuse_without_known_origins(culvert_rec):
    """Gaussians in another order (as from another backend) are fused from every view that sees them."""
    out, rec, masks, _, sim, _ = culvert_rec
    perm = np.random.default_rng(0).permutation(len(rec.gaussians))
    g = rec.gaussians
    shuffled = Gaussians(g.means[perm], g.scales[perm], g.rotations[perm], g.opacities[perm], g.sh[perm])
    other = type(rec)(shuffled, rec.K, rec.w2c, rec.depth, rec.confidence, rec.intrinsics_source, rec.info)
    fused = S.fuse_views(other, *_one_hot(masks))
    assert S.label_accuracy_3d(fused.argmax(1), sim.apply(shuffled.means), *_gt(out)) > 0.9


def test_defects_from_true_labels(culvert_rec):
    out, rec, masks, inst, sim, cams = culvert_rec
    scene = json.loads((out / "scene.json").read_text())
    fused = S.fuse_views(rec, *_one_hot(masks))
    origins = rec.origins
    conf = rec.confidence[origins[0], origins[1][:, 1], origins[1][:, 0]]
    found = S.defects(rec.gaussians, fused, rec.info, rec.c2w_gl[0], scale=sim.scale, origins=origins,
                      confidence=conf)
    assert all(d["units"] == "m" and d["axis"] == "fitted pipe" for d in found)
    camera_a_y = cams[0].c2w[1, 3]
    ids, counts = np.unique(np.concatenate([m.ravel() for m in inst]), return_counts=True)
    visible = {int(i) for i, c in zip(ids, counts) if i and c >= 20}
    checked = 0
    for truth in scene["defects"]:
        if truth["kind"] not in ("pole", "corrosion") or truth["instance"] not in visible:
            continue
        near = [d for d in found if d["type"] == truth["kind"]
                and abs(d["distance_along_axis"] + camera_a_y - truth["distance_along_axis_m"]) <= 0.3
                and abs((d["clock_hours"] - truth["clock_hours"] + 6) % 12 - 6) <= 1.0]
        assert near, (truth["kind"], truth["distance_along_axis_m"], truth["clock_hours"], found)
        checked += 1
    assert checked >= 2
    scores = S.defect_scores(found, scene, sim, visible_instances=visible)
    assert scores["per_type"]["pole"]["recall"] == 1 and scores["per_type"]["corrosion"]["recall"] == 1
    # Without a scale: the same defects in baselines.
    unscaled = S.defects(rec.gaussians, fused, rec.info, rec.c2w_gl[0], origins=origins, confidence=conf)
    assert [d["units"] for d in unscaled] == ["baseline"] * len(unscaled)
    assert unscaled[0]["distance_along_axis"] * sim.scale == pytest.approx(found[0]["distance_along_axis"])
    path = defect_file.write_defects(out / "defects.json", found, {"units": "m"})
    doc = json.loads(path.read_text())
    assert doc["format"] == defect_file.FORMAT and len(doc["defects"]) == len(found) and "members" not in doc["defects"][0]


# -------------------------------------------------------------------------------------------- the whole run
@pytest.mark.slow
def test_run_with_and_without_semantics(culvert_rec, tmp_path):
    from cipher.cipher_addon.core.run.config import RunConfig
    from cipher.cipher_addon.core.run.job import run
    from cipher.cipher_addon.core.splats.reconstruct import ReconstructConfig

    out, *_ = culvert_rec
    on = run(out, tmp_path / "on", RunConfig(reconstruction=ReconstructConfig(refine_steps=0)))
    sem = on.metrics.semantics
    assert (tmp_path / "on" / "defects.json").is_file() and sem.defects
    assert None not in (sem.defect_precision, sem.defect_recall, sem.label_accuracy_3d, sem.miou_2d)
    m = json.loads((tmp_path / "on" / "metrics.json").read_text())
    for key in ("defects", "defect_precision", "defect_recall", "label_accuracy_3d", "miou_2d"):
        assert key in m, key
    assert "Semantics and defects" in on.report.read_text()
    ply = (tmp_path / "on" / "reconstruction" / "gaussians.ply").read_bytes()
    assert b"semantic_" in ply[:4000]
    off = run(out, tmp_path / "off", RunConfig(reconstruction=ReconstructConfig(refine_steps=0), semantics=False))
    assert not (tmp_path / "off" / "defects.json").exists() and off.metrics.semantics is None
    assert "defects" not in json.loads((tmp_path / "off" / "metrics.json").read_text())
    assert "Semantics and defects" not in off.report.read_text()
    assert b"semantic_" not in (tmp_path / "off" / "reconstruction" / "gaussians.ply").read_bytes()[:4000]
