"""Hand-edited and damaged datasets under ``cipher run`` and ``cipher evaluate`` (issue 18): frame indices kept
end to end when images are missing (case 6), no output over an input (case 12), and clear errors naming the file
and the field instead of tracebacks (cases 13-17), found before any work."""
import json
import re
import shutil

import cv2
import numpy as np
import pytest

from cipher.cipher_addon.cli import main
from cipher.cipher_addon.core.base import atomic
from cipher.cipher_addon.core.base.conventions import unproject
from cipher.cipher_addon.core.base.errors import InputError
from cipher.cipher_addon.core.io.cameras import FORMAT_VERSION as CAMERAS_FORMAT_VERSION
from cipher.cipher_addon.core.io.cameras import intrinsics_json, read_cameras
from cipher.cipher_addon.core.io.frames import frame_name, open_source
from cipher.cipher_addon.core.io.gaussians import SH_C0, Gaussians
from cipher.cipher_addon.core.io.gaussians_ply import write_gaussians
from cipher.synth.config import SceneConfig, with_overrides
from cipher.synth.dataset import generate

from dataset_helpers import pair_scene

FAST_RUN = ["--refine-steps", "0", "--no-semantics", "--quiet"]
MISSING = (6, 7, 8)


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    """A 160x90 culvert of 12 frames, and a reconstruction folder made of its truth for frames 2 and 9."""
    out = tmp_path_factory.mktemp("small")
    generate(with_overrides(SceneConfig(), dict(engine="workbench", frames=12, resolution="160x90", seed=2,
                                                diameter=1.4, degrade="clean")), out)
    recon = tmp_path_factory.mktemp("recon")
    cams = read_cameras(out / "transforms.json")
    means, colours = [], []
    for tag, i in zip("ab", (2, 9)):
        depth = np.load(out / "depth" / f"{frame_name(i)[:-4]}.npy")
        ok = depth.ravel() > 0
        means.append(unproject(depth, cams[i].K, cams[i].c2w)[ok][::7])
        rgb = cv2.imread(str(out / "images" / frame_name(i)))[..., ::-1].reshape(-1, 3) / 255.0
        colours.append(rgb[ok][::7])
        atomic.write_npy(recon / f"depth_{tag}.npy", depth)
        atomic.write_npy(recon / f"confidence_{tag}.npy", (depth > 0).astype(np.float32))
    means = np.concatenate(means).astype(np.float32)
    n = len(means)
    write_gaussians(recon / "gaussians.ply", Gaussians(
        means=means, scales=np.full((n, 3), 0.01, np.float32), rotations=np.tile([1.0, 0, 0, 0], (n, 1)).astype(
            np.float32), opacities=np.full(n, 0.95, np.float32),
        sh=((np.concatenate(colours) - 0.5) / SH_C0)[:, None, :].astype(np.float32)))
    atomic.write_json(recon / "cameras.json", {
        "format_version": CAMERAS_FORMAT_VERSION, **intrinsics_json(cams[0].K, 160, 90),
        "frames": [{"file_path": frame_name(i), "transform_matrix": cams[i].c2w.tolist()} for i in (2, 9)]})
    atomic.write_json(recon / "reconstruction.json", {"source_frames": [2, 9]})
    return out, recon


def copy(folder, to):
    shutil.copytree(folder, to)
    return to


def edit_json(path, change):
    data = json.loads(path.read_text())
    change(data)
    path.write_text(json.dumps(data))


def run_cli(capsys, *args) -> tuple[int, str]:
    code = main(list(map(str, args)))
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return code, err


def test_frames_keep_their_dataset_indices_when_images_are_missing(tmp_path, capsys):
    data = pair_scene(tmp_path / "ds")
    (data / "video.mp4").unlink()
    for i in MISSING:
        (data / "images" / frame_name(i)).unlink()
    source = open_source(data)
    kept = [i for i in range(17) if i not in MISSING]
    assert [i for i, _ in source.frames(grey=True)] == kept
    image_16 = cv2.imread(str(data / "images" / frame_name(16)))[..., ::-1]
    np.testing.assert_array_equal(source.read([16])[16], image_16)
    out = tmp_path / "run"
    code, err = run_cli(capsys, "run", data, "--out", out, "--method", "first-last", *FAST_RUN)
    assert code == 0, err
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["pair"] == [0, 16] and metrics["frames"] == [0, 16]
    np.testing.assert_array_equal(cv2.imread(str(out / "frames" / "frame_b_00016.png"))[..., ::-1], image_16)
    assert json.loads((out / "reconstruction" / "reconstruction.json").read_text())["source_frames"] == [0, 16]
    assert metrics["depth_abs_rel"] < 0.1, metrics["depth_abs_rel"]       # against frame 16's own truth
    assert {v["frame"] for v in metrics["novel_views"]}.isdisjoint(MISSING) and metrics["novel_views"]
    with pytest.raises(InputError, match=r"frame 7 is missing \(it has frames 0-5, 9-16\)"):
        source.read([7])


def test_a_run_never_writes_over_its_input(small, tmp_path, capsys):
    data, _ = small
    folder = tmp_path / "frames"
    shutil.copytree(data / "images", folder)
    (folder / "score_plot.png").write_bytes(b"my picture")
    before = sorted(p.name for p in folder.iterdir())
    for flags in ([], ["--overwrite"]):
        code, err = run_cli(capsys, "run", folder, "--out", folder, *FAST_RUN, *flags)
        assert code == 2 and "is an input" in err and "choose another output folder" in err
        assert sorted(p.name for p in folder.iterdir()) == before
    assert (folder / "score_plot.png").read_bytes() == b"my picture"
    # cipher reconstruct: an input frame named like an output (preview.png) in --out, even with --overwrite.
    shutil.copy(folder / frame_name(0), folder / "preview.png")
    code, err = run_cli(capsys, "reconstruct", folder / "preview.png", folder / frame_name(5), "--out", folder,
                        "--overwrite", "--quiet")
    assert code == 2 and "preview.png is an input" in err
    assert (folder / "preview.png").read_bytes() == (folder / frame_name(0)).read_bytes()


@pytest.mark.parametrize("damage, named", [
    (lambda tf: tf["frames"][9].pop("file_path"), r"transforms.json: frames\[9\] has no 'file_path'"),
    (lambda tf: tf["frames"][9].update(file_path=3), r"frames\[9\].file_path must be a path"),
    (lambda tf: tf["frames"][2].update(depth_file_path=4.5), r"frames\[2\].depth_file_path must be a path"),
    (lambda tf: tf["frames"][3].update(file_path="../../../../etc/passwd"), "leads outside the dataset folder"),
    (lambda tf: tf["frames"][2].update(depth_file_path="/etc/passwd"), "leads outside the dataset folder"),
    (lambda tf: tf["video"].pop("cx"), "video has no 'cx'"),
    (lambda tf: tf["video"].update(k1="abc"), "video 'k1' must be a finite number, found 'abc'"),
])
def test_a_hand_edited_transforms_json_is_named_by_evaluate_and_by_run_before_selection(small, tmp_path, capsys,
                                                                                         damage, named):
    data = copy(small[0], tmp_path / "ds")
    edit_json(data / "transforms.json", damage)
    code, err = run_cli(capsys, "evaluate", "--dataset", data, "--recon", small[1], "--json", tmp_path / "m.json")
    assert code == 2 and "transforms.json" in err and re.search(named, err), err
    out = tmp_path / "run"
    code, err = run_cli(capsys, "run", data, "--out", out, *FAST_RUN)
    assert code == 2 and re.search(named, err), err
    assert not out.exists()                                   # refused before anything was written


def test_a_malformed_scene_json_is_named_before_selection(small, tmp_path, capsys):
    data = copy(small[0], tmp_path / "ds")
    (data / "scene.json").write_text('{"seed": 2,')
    code, err = run_cli(capsys, "evaluate", "--dataset", data, "--recon", small[1], "--json", tmp_path / "m.json")
    assert code == 2 and "scene.json: not valid JSON" in err
    code, err = run_cli(capsys, "run", data, "--out", tmp_path / "run", *FAST_RUN)
    assert code == 2 and "scene.json: not valid JSON" in err and not (tmp_path / "run").exists()


def test_source_frames_the_dataset_lacks_are_named(small, tmp_path, capsys):
    recon = copy(small[1], tmp_path / "recon")
    for frames in ([2, 40], [2], ["a", 3], [-1, 9]):
        atomic.write_json(recon / "reconstruction.json", {"source_frames": frames})
        code, err = run_cli(capsys, "evaluate", "--dataset", small[0], "--recon", recon)
        assert code == 2 and "reconstruction.json: source_frames must be two frame indices of the dataset " \
                              "(0 to 11)" in err, err


def test_damaged_depth_maps_are_named_or_said_unmeasured(small, tmp_path, capsys):
    data = copy(small[0], tmp_path / "ds")
    depth = data / "depth" / "frame_00002.npy"
    depth.write_text("1.0 2.0 3.0")
    code, err = run_cli(capsys, "evaluate", "--dataset", data, "--recon", small[1], "--json", tmp_path / "m.json")
    assert code == 2 and "frame_00002.npy: not a NumPy .npy array" in err
    for empty in (np.zeros((90, 160), np.float32), np.full((90, 160), np.nan, np.float32)):
        for i in (2, 9):
            atomic.write_npy(data / "depth" / f"frame_{i:05d}.npy", empty)
        code, err = run_cli(capsys, "evaluate", "--dataset", data, "--recon", small[1], "--json", tmp_path / "m.json")
        assert code == 0, err
        metrics = json.loads((tmp_path / "m.json").read_text())
        assert metrics["unavailable"]["depth"] == "the true depth maps of frames 2 and 9 show no surface (no " \
                                                  "finite depth > 0)"
