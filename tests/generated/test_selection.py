"""Pair selection against the generator's true poses and depth: the chosen pairs, the options, pure rotations,
the baselines, cancelling, auto thresholds, burnt-in overlays and the CLI's outputs on generated culverts."""
import json
import subprocess
from pathlib import Path

import cv2
import numpy as np
import pytest

from cipher.cipher_addon.core.base.conventions import project, unproject
from cipher.cipher_addon.core.io.dataset import read_dataset
from cipher.cipher_addon.core.io.frames import open_source
from cipher.cipher_addon.core.selection.pairs import SelectionConfig, SelectionRefused, select_pair
from cipher.synth.config import SceneConfig, with_overrides
from cipher.synth.dataset import generate

from core_helpers import CIPHER
from dataset_helpers import frame_truth, load

PATHS = {"dolly": {}, "pan": {}, "tilt": {}, "rotation": {"trajectory": "pan", "speed": 0.0, "jitter_m": 0.0,
                                                         "jitter_deg": 0.0}}


@pytest.fixture(scope="session")
def videos(tmp_path_factory):
    """Fast-mode culverts (1.5 m, realistic camera), one per camera path, and a pure rotation."""
    out = {}
    for name, extra in PATHS.items():
        config = with_overrides(SceneConfig(), {"trajectory": name if name != "rotation" else "pan",
                                                "engine": "workbench", "frames": 40, "diameter": 1.5, "seed": 4,
                                                **extra})
        out[name] = tmp_path_factory.mktemp(name)
        generate(config, out[name])
    return out


def shared_view(dataset: Path, a: int, b: int) -> float:
    """Fraction of frame a's surface pixels that frame b sees too (same surface point, checked with depth)."""
    tf, _, _, K = load(dataset)
    fa, fb = tf["frames"][a], tf["frames"][b]
    depth_a, _, _ = frame_truth(dataset, fa)
    depth_b, _, _ = frame_truth(dataset, fb)
    v, u = np.nonzero(depth_a > 0)
    pts = unproject(depth_a[v, u], K, np.array(fa["transform_matrix"]), np.stack([u, v], 1).astype(float))
    uv, z = project(pts, K, np.array(fb["transform_matrix"]))
    ub, vb = np.rint(uv).T.astype(int)
    inside = (z > 0) & (ub >= 0) & (ub < tf["w"]) & (vb >= 0) & (vb < tf["h"])
    seen = np.zeros(len(pts), bool)
    seen[inside] = np.abs(depth_b[vb[inside], ub[inside]] - z[inside]) < 0.02 * z[inside]
    return seen.mean()


@pytest.mark.parametrize("path", ["dolly", "pan", "tilt"])
def test_the_chosen_pair_has_a_real_baseline_and_shared_view(videos, path):
    """With the dataset's intrinsics, as ``cipher run`` selects (the pan's pairs travel 6-9 cm while the view
    turns: with the focal length fitted instead, a turn explains them about as well as travel)."""
    source = open_source(videos[path])
    selection = select_pair(source, intrinsics=read_dataset(videos[path]).intrinsics_of(source.kind))
    a, b = selection.pair
    tf, _, _, _ = load(videos[path])
    centres = np.array([f["transform_matrix"] for f in tf["frames"]])[:, :3, 3]
    path_length = np.linalg.norm(np.diff(centres, axis=0), axis=1).sum()
    baseline = np.linalg.norm(centres[b] - centres[a])
    assert baseline > 0.05 and baseline > 0.1 * path_length, (a, b, baseline, path_length)
    assert shared_view(videos[path], a, b) > 0.5
    assert selection.score is not None and selection.thresholds_mode == "fixed"


@pytest.fixture(scope="module")
def dolly_orb_lk(videos):
    """The default selection (ORB features, Lucas-Kanade flow) on the dolly culvert, to compare the options with."""
    return select_pair(open_source(videos["dolly"]))


def _rank_correlation(x, y) -> float:
    """Spearman's rank correlation of two samples without ties."""
    return float(np.corrcoef(np.argsort(np.argsort(x)), np.argsort(np.argsort(y)))[0, 1])


@pytest.mark.parametrize("options, measure", [(dict(features="sift"), "beta"), (dict(flow="dis"), "flow")])
def test_sift_and_dense_flow_options_choose_a_real_baseline_too(videos, dolly_orb_lk, options, measure):
    """Each option changes what it should and still measures the true motion: SIFT finds other matches than ORB
    whose baseline beta agrees with ORB's; DIS changes the flow and nothing else. What each one measures (beta from
    SIFT's inliers, the dense flow) ranks the candidate pairs as their true camera baselines do, and the pair it
    picks passes the fixed thresholds."""
    selection = select_pair(open_source(videos["dolly"]), SelectionConfig(**options))
    a, b = selection.pair
    tf, _, _, _ = load(videos["dolly"])
    centres = np.array([f["transform_matrix"] for f in tf["frames"]])[:, :3, 3]
    assert np.linalg.norm(centres[b] - centres[a]) > 0.1
    assert selection.thresholds_mode == "fixed"
    orb_lk = {(c.a, c.b): c for c in dolly_orb_lk.candidates}
    common = [(c, orb_lk[c.a, c.b]) for c in selection.candidates if (c.a, c.b) in orb_lk]
    if "features" in options:
        assert np.mean([c.matches != d.matches for c, d in common]) > 0.9       # other features, other matches
        ratio = [c.beta / d.beta for c, d in common if c.beta is not None and d.beta is not None]
        assert len(ratio) > 50 and abs(np.median(ratio) - 1) < 0.1, np.median(ratio)  # the same image motion
    else:
        assert len(common) == len(orb_lk) == len(selection.candidates)
        fields = ("matches", "inliers", "beta", "theta", "parallax", "parallax_ratio")
        assert all(getattr(c, f) == getattr(d, f) for c, d in common for f in fields)
        flows = [(c.flow, d.flow) for c, d in common if c.flow is not None]
        assert len(flows) > 50 and all(f != g for f, g in flows)
    measured = [c for c in selection.candidates if getattr(c, measure) is not None]
    truth = [np.linalg.norm(centres[c.b] - centres[c.a]) for c in measured]
    # Measured on this culvert: SIFT's beta 0.98 (ORB's 0.94), the dense flow 0.96 (Lucas-Kanade's 0.84).
    assert _rank_correlation([getattr(c, measure) for c in measured], truth) > 0.9


CRAWLER_TURN = dict(trajectory="inspection", seed=1, frames=100, fps=10.0, resolution="256x144", engine="workbench",
                    diameter=1.4, length=4.0, start=0.5, degrade="cctv", reverses=0.0, joint_stops=0.0,
                    stop_min_s=1.0, stop_max_s=2.0, poles=1, debris=0, dents=0, corrosion_patches=0, speed=0.3,
                    min_speed=0.2, accel=0.4)
"""A crawler's run on the cctv camera: it drives 1.2 m, stops at a pole, turns its head about 21 degrees toward
it (frames 55-64), looks, turns back (80-89) and drives on."""


@pytest.fixture(scope="module")
def crawler(tmp_path_factory):
    out = tmp_path_factory.mktemp("crawler")
    generate(with_overrides(SceneConfig(), CRAWLER_TURN), out)
    return out



def test_the_overlay_mask_covers_the_burnt_in_text_and_little_else(crawler):
    """Against the generator's exact OSD pixel masks (``osd/``): the changing characters of the distance counter
    and the clock included."""
    selection = select_pair(open_source(crawler))
    frames = json.loads((crawler / "transforms.json").read_text())["frames"]
    truth = np.stack([cv2.imread(str(crawler / f["osd_mask_path"]), cv2.IMREAD_GRAYSCALE) > 0 for f in frames])
    h, w = truth.shape[1:]
    mask = selection.overlay_at(w, h)
    assert mask is not None
    covered = [mask[t].mean() for t in truth if t.any()]
    # Measured: 100 % of the text's pixels, in every frame; 10 % of the frame masked beside the text (the text
    # itself: 14 %): each line is masked as its box widened by pairs.TEXT_LINE_GROW heights along its row.
    assert np.mean(covered) > 0.999 and min(covered) > 0.995, (np.mean(covered), min(covered))
    assert (mask & ~truth.any(axis=0)).mean() < 0.12

def test_a_crawlers_head_turn_passes_the_parallax_test_but_not_the_travel_test(crawler):
    source = open_source(crawler)
    known = read_dataset(crawler).intrinsics_of(source.kind)
    tf, _, _, _ = load(crawler)
    centres = np.array([f["transform_matrix"] for f in tf["frames"]])[:, :3, 3]

    def travel(c) -> float:
        """metres between the cameras of a candidate (or of a selection's pair)"""
        a, b = (c.a, c.b) if hasattr(c, "a") else c.pair
        return float(np.linalg.norm(centres[b] - centres[a]))

    parallax_only = select_pair(source, SelectionConfig(t_travel=0.0), intrinsics=known)
    assert any(travel(c) < 0.005 for c in parallax_only.candidates if c.score is not None)
    for intrinsics in (known, None):                                 # the camera known, or its focal length fitted
        selection = select_pair(source, intrinsics=intrinsics)
        assert all(travel(c) > 0.02 for c in selection.candidates if c.score is not None)
        assert travel(selection) > 0.1
        assert any(c.rejected.startswith("a turn without travel") and travel(c) < 0.005
                   for c in selection.candidates if c.rejected)


def test_a_pure_rotation_is_refused(videos):
    with pytest.raises(SelectionRefused, match="pure rotation"):
        select_pair(open_source(videos["rotation"]))


def test_pure_rotation_pairs_never_score(videos):
    source = open_source(videos["pan"])
    selection = select_pair(source, intrinsics=read_dataset(videos["pan"]).intrinsics_of(source.kind))
    tf, _, _, _ = load(videos["pan"])
    centres = np.array([f["transform_matrix"] for f in tf["frames"]])[:, :3, 3]
    for c in selection.candidates:
        if c.score is not None:
            assert np.linalg.norm(centres[c.b] - centres[c.a]) > 0.02


def test_baselines_are_computed_exactly_as_defined(videos, tmp_path):
    # An image folder with two black frames: the baselines work on the usable frames only.
    images = sorted((videos["dolly"] / "images").glob("*.png"))[:21]
    for k, src in enumerate(images):
        img = cv2.imread(str(src))
        if k in (0, 7):
            img[:] = 0
        if k == 12:
            img[:] = 255
        if k == 20:
            img = cv2.GaussianBlur(img, (0, 0), 6)
        cv2.imwrite(str(tmp_path / f"f{k}.png"), img)
    source = open_source(tmp_path)
    usable = [k for k in range(21) if k not in (0, 7, 12, 20)]
    fl = select_pair(source, SelectionConfig(method="first-last"))
    assert fl.pair == (usable[0], usable[-1])
    assert fl.skipped == {0: "black", 7: "black", 12: "over-exposed", 20: "motion-blurred"}
    q = select_pair(source, SelectionConfig(method="q1-q3"))
    n = len(usable)
    assert q.pair == (usable[round(0.25 * (n - 1))], usable[round(0.75 * (n - 1))])
    r1, r2 = (select_pair(source, SelectionConfig(method="random", seed=s)).pair for s in (1, 1))
    assert r1 == r2 and r1[0] < r1[1] and set(r1) <= set(usable)
    assert len({select_pair(source, SelectionConfig(method="random", seed=s)).pair for s in range(6)}) > 1


def test_cancelling_stops_the_work(videos):
    from cipher.cipher_addon.core.base.errors import Cancelled

    seen = []
    with pytest.raises(Cancelled):
        select_pair(open_source(videos["dolly"]), progress=lambda stage, done, total: seen.append(stage) or
                    stage != "pairs")
    assert "features" in seen


def test_auto_thresholds_rescue_a_video_the_fixed_ones_reject(videos):
    source = open_source(videos["dolly"])
    strict = dict(t_baseline=0.3, alpha=1.5)
    with pytest.raises(SelectionRefused):
        select_pair(source, SelectionConfig(thresholds="fixed", **strict))
    selection = select_pair(source, SelectionConfig(thresholds="auto", **strict))
    assert selection.thresholds_mode == "auto" and selection.thresholds["t_baseline"] < 0.3
    assert selection.thresholds["t_parallax"] == SelectionConfig().t_parallax
    result = subprocess.run([CIPHER, "select", str(videos["dolly"]), "--t-baseline", "0.3", "--alpha", "1.5",
                             "--quiet"], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0 and "derived from this video: t_flow" in result.stdout


def test_burnt_in_overlay_matches_do_not_count(videos, tmp_path):
    for src in sorted((videos["dolly"] / "images").glob("*.png")):
        img = cv2.imread(str(src))
        cv2.putText(img, "MH 1-193  12.40 m  2026-12-14", (6, 138), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                    (255, 255, 255), 1)
        cv2.imwrite(str(tmp_path / src.name), img)
    selection = select_pair(open_source(tmp_path))
    assert sum(c.static for c in selection.candidates) > 100
    a, b = selection.pair
    tf, _, _, _ = load(videos["dolly"])
    centres = np.array([f["transform_matrix"] for f in tf["frames"]])[:, :3, 3]
    assert np.linalg.norm(centres[b] - centres[a]) > 0.1


def test_cli_writes_json_plot_and_frames(videos, tmp_path):
    result = subprocess.run([CIPHER, "select", str(videos["tilt"]), "--json", str(tmp_path / "s.json"), "--plot",
                             str(tmp_path / "s.png"), "--export", str(tmp_path / "pair"), "--quiet"],
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    data = json.loads((tmp_path / "s.json").read_text())
    a, b = data["pair"]
    assert f"pair: {a} {b}" in result.stdout and " s and " in result.stdout
    assert data["selection"]["features"] == "orb" and data["thresholds"]["alpha"] > 1
    keys = {"a", "b", "flow", "beta", "theta", "matches", "inliers", "rejected", "score"}
    assert data["candidates"] and all(keys <= set(c) for c in data["candidates"])
    assert any(c["rejected"] for c in data["candidates"])
    assert cv2.imread(str(tmp_path / "s.png")) is not None
    exported = sorted((tmp_path / "pair").glob("*.png"))
    assert [p.name for p in exported] == [f"frame_{a:05d}.png", f"frame_{b:05d}.png"]
    dataset_image = videos["tilt"] / "images" / exported[0].name        # its own frame, not the distorted video's
    assert np.array_equal(cv2.imread(str(exported[0])), cv2.imread(str(dataset_image)))
