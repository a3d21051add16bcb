"""Evaluation against the truth on a reconstruction with a known answer; `cipher run`, `cipher evaluate` and the
demo end to end."""
import json
import re
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from cipher.cipher_addon.cli import main
from cipher.cipher_addon.core.base import atomic
from cipher.cipher_addon.core.base.conventions import unproject
from cipher.cipher_addon.core.evaluation.evaluate import evaluate, held_out_frames
from cipher.cipher_addon.core.io.cameras import FORMAT_VERSION as CAMERAS_FORMAT_VERSION
from cipher.cipher_addon.core.io.cameras import intrinsics_json
from cipher.cipher_addon.core.io.dataset import read_dataset
from cipher.cipher_addon.core.io.gaussians import SH_C0, Gaussians
from cipher.cipher_addon.core.io.gaussians_ply import write_gaussians
from cipher.synth.config import SceneConfig, with_overrides
from cipher.synth.dataset import generate

from dataset_helpers import frame_truth, load


@pytest.fixture(scope="module")
def culvert(tmp_path_factory):
    out = tmp_path_factory.mktemp("culvert")
    generate(with_overrides(SceneConfig(), dict(engine="workbench", frames=16, resolution="160x90", seed=2,
                                                diameter=1.4, degrade="clean")), out)
    return out


def _rotation(axis, deg):
    return cv2.Rodrigues(np.asarray(axis, float) / np.linalg.norm(axis) * np.radians(deg))[0]


def _truth_reconstruction(culvert, out, a, b, scale, R, t):
    """A reconstruction folder made of the truth itself, expressed in another frame: world' = (R^T (x - t)) /
    scale, so that the Sim(3) back to the dataset is (scale, R, t)."""
    tf, _, _, K = load(culvert)
    frames = [tf["frames"][i] for i in (a, b)]
    to_recon = lambda x: (x - t) @ R / scale  # noqa: E731
    means, colours, c2ws = [], [], []
    for f in frames:
        depth = frame_truth(culvert, f)[0]
        pts = unproject(depth, K, np.array(f["transform_matrix"]))
        ok = depth.ravel() > 0
        rgb = cv2.imread(str(culvert / f["file_path"]))[..., ::-1].reshape(-1, 3) / 255.0
        means.append(to_recon(pts[ok]))
        colours.append(rgb[ok])
        c2w = np.array(f["transform_matrix"])
        moved = np.eye(4)
        moved[:3, :3] = R.T @ c2w[:3, :3]
        moved[:3, 3] = to_recon(c2w[:3, 3][None])[0]
        c2ws.append(moved)
        atomic.write_npy(out / f"depth_{'ab'[len(c2ws) - 1]}.npy", depth / scale)
        atomic.write_npy(out / f"confidence_{'ab'[len(c2ws) - 1]}.npy", (depth > 0).astype(np.float32))
    means = np.concatenate(means).astype(np.float32)
    n = len(means)
    footprint = 0.6 * np.linalg.norm(means - c2ws[0][:3, 3], axis=1) / K[0, 0]
    write_gaussians(out / "gaussians.ply", Gaussians(
        means=means, scales=np.repeat(footprint[:, None], 3, 1).astype(np.float32),
        rotations=np.tile([1.0, 0, 0, 0], (n, 1)).astype(np.float32), opacities=np.full(n, 0.95, np.float32),
        sh=((np.concatenate(colours) - 0.5) / SH_C0)[:, None, :].astype(np.float32)))
    atomic.write_json(out / "cameras.json", {"format_version": CAMERAS_FORMAT_VERSION, **intrinsics_json(K, 160, 90),
                                             "frames": [
                                                 {"file_path": f["file_path"], "transform_matrix": m}
                                                 for f, m in zip(frames, c2ws)]})


def test_evaluation_of_the_truth_itself_in_a_moved_frame(culvert, tmp_path):
    R = _rotation([0.3, -1.0, 0.5], 40.0)
    _truth_reconstruction(culvert, tmp_path, 2, 10, 0.37, R, np.array([1.0, -2.0, 0.5]))
    ev = evaluate(culvert, tmp_path)
    m = ev.metrics
    assert ev.frames == (2, 10)                                          # found by file name
    assert abs(ev.sim3.scale - 0.37) < 1e-9 and np.allclose(ev.sim3.R, R, atol=1e-9)
    assert m["rotation_error_deg"] < 1e-5 and m["translation_error_deg"] < 1e-5
    assert m["camera_b_position_error_m"] < 1e-9
    assert m["depth_abs_rel"] < 1e-6 and m["depth_delta_1_25"] == 1.0
    assert m["accuracy"] < 0.012 and m["precision"] > 0.99              # within the 2 cm sample spacing
    assert m["completeness"] < 0.02 and m["fscore"] > 0.9
    assert m["per_label"]["wall"]["accuracy"] < 0.012
    # Novel views of the truth's own points at the true poses look like the true frames.
    assert [r["frame"] for r in m["novel_views"]][:7] == held_out_frames(2, 10, 16, 5)[:7]
    assert m["psnr"] > 20 and m["ssim"] > 0.5 and m["lpips"] is None and "LPIPS" in m["lpips_note"]


def test_evaluation_of_a_dataset_already_read_is_the_same(culvert, tmp_path):
    _truth_reconstruction(culvert, tmp_path, 2, 10, 0.8, _rotation([1.0, 0.2, 0], 25.0), np.array([0.3, 0, -1]))
    from_path = evaluate(culvert, tmp_path)
    data = read_dataset(culvert)
    given = evaluate(data, tmp_path)
    assert given.metrics == from_path.metrics and given.dataset is data
    assert from_path.dataset.path == data.path and len(from_path.dataset.frames) == 16


def test_evaluation_sees_a_wrong_reconstruction(culvert, tmp_path):
    _truth_reconstruction(culvert, tmp_path, 2, 10, 1.0, np.eye(3), np.zeros(3))
    good = evaluate(culvert, tmp_path).metrics
    depth = np.load(tmp_path / "depth_a.npy")
    atomic.write_npy(tmp_path / "depth_a.npy", depth * 1.1)              # 10 % too far
    cams = json.loads((tmp_path / "cameras.json").read_text())
    c2w = np.array(cams["frames"][1]["transform_matrix"])
    c2w[:3, :3] = _rotation([0, 0, 1], 2.0) @ c2w[:3, :3]                # camera B turned by 2 degrees
    cams["frames"][1]["transform_matrix"] = c2w.tolist()
    atomic.write_json(tmp_path / "cameras.json", cams)
    bad = evaluate(culvert, tmp_path).metrics
    assert abs(bad["rotation_error_deg"] - 2.0) < 1e-6
    assert 0.04 < bad["depth_abs_rel"] < 0.06                            # half the pixels 10 % off
    assert bad["accuracy"] == pytest.approx(good["accuracy"])            # the points themselves did not move


def test_cipher_run_on_a_dataset_and_on_plain_images(culvert, tmp_path):
    out = tmp_path / "run"
    assert main(["run", str(culvert), "--out", str(out), "--refine-steps", "1", "--quiet"]) == 0
    m = json.loads((out / "metrics.json").read_text())
    for key in ("psnr", "ssim", "lpips", "depth_abs_rel", "rotation_error_deg", "translation_error_deg", "chamfer"):
        assert key in m
    assert m["rotation_error_deg"] < 1.0 and m["depth_abs_rel"] < 0.05
    assert m["warnings"] == [] and m["translation_error_deg"] < 5 * m["pose_rms_deg"]["translation_direction"] + 1
    page = (out / "report.html").read_text()
    assert "Pose uncertainty" in page and "Warning" not in page
    assert page.count("data:image/png;base64,") >= 5                      # images embedded, nothing fetched:
    assert not re.search(r"""(src|href)=["']?(https?:|//)|<script|<link""", page)
    for name in ("selection.json", "score_plot.png", "reconstruction/gaussians.ply", "reconstruction/cameras.json"):
        assert (out / name).is_file()
    assert main(["evaluate", "--dataset", str(culvert), "--recon", str(out / "reconstruction"), "--quiet",
                 "--json", str(tmp_path / "again.json")]) == 0
    again = json.loads((tmp_path / "again.json").read_text())
    assert again["psnr"] == pytest.approx(m["psnr"]) and again["frames"] == m["pair"]
    # The same frames as a plain image folder: no ground truth, said so, and a report all the same.
    images = tmp_path / "images"
    images.mkdir()
    for p in sorted((culvert / "images").glob("*.png")):
        (images / p.name).write_bytes(p.read_bytes())
    plain = tmp_path / "plain"
    assert main(["run", str(images), "--out", str(plain), "--refine-steps", "0", "--quiet"]) == 0
    m = json.loads((plain / "metrics.json").read_text())
    assert "ground_truth" in m["unavailable"] and "psnr" not in m and (plain / "report.html").is_file()
    assert main(["run", str(images), "--out", str(plain), "--quiet"]) == 2  # no silent overwrite


def test_evaluate_bad_input_is_a_clear_error(culvert, tmp_path, capsys):
    assert main(["evaluate", "--dataset", str(tmp_path), "--recon", str(tmp_path), "--quiet"]) == 2
    assert "transforms.json" in capsys.readouterr().err
    assert main(["evaluate", "--dataset", str(culvert), "--recon", str(tmp_path), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "cameras.json" in err and "Traceback" not in err


@pytest.mark.slow
def test_the_demo_meets_the_targets_on_the_default_culvert(tmp_path):
    """`make demo`: the default 256x144 dolly culvert, Cycles, realistic camera: PSNR >= 22 dB between the pair,
    depth AbsRel < 5 %."""
    result = subprocess.run([str(Path(sys.executable).parent / "cipher"), "demo", "--out", str(tmp_path)],
                            capture_output=True, text=True, timeout=900)
    assert result.returncode == 0, result.stderr
    sheet = cv2.imread(str(tmp_path / "contact_sheet.png"))
    assert sheet.shape[0] == 3 * 144 + 22 and sheet.shape[1] == 4 * 256
    assert "report:" in result.stdout and (tmp_path / "run" / "report.html").is_file()
    m = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert m["psnr"] >= 22.0 and m["depth_abs_rel"] < 0.05, m
