"""The selection ablation (experiments/ablation/) and the COLMAP peer (experiments/colmap_peer.py)."""
import csv
import io
import json

import cv2
import numpy as np
import pytest

from cipher.cipher_addon.cli import main
from cipher.experiments.ablation.aggregate import aggregate, bootstrap_ci
from cipher.experiments.ablation.config import BASELINES, STRATEGIES, AblationConfig, scene_config, scene_list
from cipher.experiments.ablation.definitions import judge
from cipher.experiments.ablation.paper_claim import check_claim
from cipher.experiments.ablation.plot import plot
from cipher.experiments.ablation.runs import merge_ablation, run_ablation
from cipher.experiments.ablation.tables import table_csv
from cipher.experiments.colmap_peer import MAX_ATE_FRACTION, run_colmap
from cipher.cipher_addon.core.base.errors import Cancelled, ConfigError, InputError, OutputExistsError
from cipher.cipher_addon.core.base.shard import Shard
from cipher.synth.config import SceneConfig, with_overrides
from cipher.synth.dataset import generate


def _record(scene, strategy, psnr=20.0, rot=0.5, trans=3.0, depth=0.03, completed=True):
    r = {"scene": scene, "strategy": strategy, "kind": "two-view", "completed": completed,
         "failure": None if completed else "ReconstructionError: too few matches",
         "pair": [0, 5] if completed else None,
         "metrics": {"psnr": psnr, "ssim": psnr / 40, "lpips": None, "depth_abs_rel": depth,
                     "rotation_error_deg": rot, "translation_error_deg": trans} if completed else None,
         "time_s": 1.0}
    r["success"], r["why_not"] = judge(r)
    return r


def _claim(records, n):
    scenes = [{"id": f"s{k}"} for k in range(n)]
    rows, common = aggregate(records, scenes)
    return rows, common, {line["part"]: line for line in check_claim(rows, n, common)}


def test_scene_list_covers_every_shape_and_trajectory():
    scenes = scene_list(AblationConfig(scenes=6, seed=10, paths="simple").resolved())
    assert {(s["shape"], s["trajectory"]) for s in scenes} == {(a, b) for a in ("circular", "box")
                                                                for b in ("dolly", "pan", "tilt")}
    assert [s["seed"] for s in scenes] == list(range(10, 16))
    assert [s["id"] for s in scenes][:2] == ["scene_0000", "scene_0001"]


def test_crawler_runs_are_the_default_scenes():
    """The default recipe: crawler runs of 300 frames through circular and box culverts of concrete and steel,
    filmed by the cctv camera, 48 of them; the simple paths are the secondary recipe."""
    cfg = AblationConfig().resolved()
    assert (cfg.scenes, cfg.frames, cfg.degrade, cfg.resolution) == (48, 300, "cctv", "256x144")
    scenes = scene_list(cfg)
    assert {(s["shape"], s["material"]) for s in scenes[:4]} == {(a, b) for a in ("circular", "box")
                                                                  for b in ("concrete", "steel")}
    scene = scene_config(cfg, scenes[3])
    assert (scene.camera.trajectory, scene.culvert.material, scene.camera.frames, scene.degrade) == \
        ("inspection", "steel", 300, "cctv")
    simple = AblationConfig(paths="simple").resolved()
    assert (simple.scenes, simple.frames, simple.degrade) == (12, 32, "realistic")
    with pytest.raises(ConfigError, match="paths"):
        AblationConfig(paths="spiral").resolved()


def test_quick_fills_defaults_and_explicit_values_win():
    cfg = AblationConfig(quick=True, frames=20, paths="simple").resolved()
    assert (cfg.scenes, cfg.resolution, cfg.frames, cfg.refine_steps, cfg.colmap_scenes) == (6, "160x90", 20, 0, 1)
    assert (AblationConfig(quick=True).resolved().scenes, AblationConfig(quick=True).resolved().frames) == (4, 100)
    full = AblationConfig().resolved()
    assert full.colmap_scenes == full.scenes and full.resolution == "256x144"
    with pytest.raises(ConfigError):
        AblationConfig(paths="simple", scenes=0).resolved()
    with pytest.raises(ConfigError):
        AblationConfig(degrade="foggy").resolved()


def test_success_definition_thresholds():
    assert judge(_record("a", "cipher"))[0]
    assert not judge(_record("a", "cipher", rot=2.0))[0]                  # strict bounds
    assert not judge(_record("a", "cipher", trans=10.5))[0]
    ok, why = judge(_record("a", "cipher", depth=0.2))
    assert not ok and "depth AbsRel" in why[0]
    ok, why = judge(_record("a", "cipher", completed=False))
    assert not ok and "too few matches" in why[0]
    r = _record("a", "cipher")
    r["metrics"]["depth_abs_rel"] = None                                  # no verified depth: a failure
    assert not judge(r)[0]


def test_claim_holds_when_ours_wins_everything():
    records = [_record(f"s{k}", "cipher", psnr=25.0, rot=0.3, trans=1.0, depth=0.02) for k in range(4)]
    for b in BASELINES:  # each baseline succeeds on one scene of four, with worse numbers
        records += [_record("s0", b, psnr=18.0, rot=1.0, trans=5.0, depth=0.05)]
        records += [_record(f"s{k}", b, completed=False) for k in range(1, 4)]
    rows, common, lines = _claim(records, 4)
    assert common == ["s0"]
    cipher = next(r for r in rows if r["strategy"] == "cipher")
    assert cipher["success_rate"] == 1.0 and cipher["psnr"] == 25.0
    assert lines["the informative pair reconstructs every scene"]["holds"] is True
    assert all(lines[f"{lab} succeeds in fewer than half of the scenes"]["holds"]
               for lab in ("Random Selection", "First and Last", "Q1 and Q3"))
    assert lines["beats every baseline on PSNR (higher is better)"]["holds"] is True
    assert lines["beats every baseline on LPIPS (lower is better)"]["holds"] is None  # not measured: not testable
    assert lines["the informative pair beats every baseline on every metric"]["holds"] is True


def test_claim_fails_on_one_better_baseline_and_on_ties():
    records = [_record(f"s{k}", "cipher", psnr=25.0) for k in range(2)]
    records += [_record(f"s{k}", "random", psnr=26.0) for k in range(2)]         # better PSNR, always succeeds
    records += [_record(f"s{k}", "first-last", psnr=25.0) for k in range(2)]     # a tie does not beat
    records += [_record(f"s{k}", "q1-q3", completed=False) for k in range(2)]
    _, common, lines = _claim(records, 2)
    assert common == []
    psnr = lines["beats every baseline on PSNR (higher is better)"]
    assert psnr["holds"] is False and "random 26" in psnr["text"] and "counted as beaten" in psnr["text"]
    assert lines["beats every baseline on SSIM (higher is better)"]["holds"] is False
    assert lines["Random Selection succeeds in fewer than half of the scenes"]["holds"] is False
    assert lines["the informative pair beats every baseline on every metric"]["holds"] is False


def test_csv_and_plot_from_rows():
    records = [_record("s0", s) for s in STRATEGIES]
    records.append({"scene": "s0", "strategy": "colmap-clean", "kind": "colmap", "preset": "clean", "completed": True,
                    "success": True, "failure": None, "time_s": 2.0,
                    "colmap": {"registered_fraction": 1.0, "ate_fraction": 0.01, "relative_rotation_error_deg": 0.1,
                               "relative_translation_error_deg": 2.0, "time_s": 1.5}})
    rows, _ = aggregate(records, [{"id": "s0"}])
    table = list(csv.DictReader(io.StringIO(table_csv(rows))))
    assert [r["strategy"] for r in table] == [*STRATEGIES, "colmap-clean"]
    assert table[-1]["psnr"] == "" and float(table[-1]["ate_fraction"]) == 0.01
    img = plot(rows)
    assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[1] > 1000


def test_other_settings_in_the_same_folder_are_refused(tmp_path):
    stop = lambda stage, done, total: False  # noqa: E731  (cancel right after claiming the folder)
    cfg = AblationConfig(paths="simple", scenes=2, resolution="160x90", frames=12, colmap=False)
    with pytest.raises(Cancelled):
        run_ablation(tmp_path / "a", cfg, stop)
    fingerprint = json.loads((tmp_path / "a" / "ablation.json").read_text())
    assert fingerprint["scenes"][1]["trajectory"] == "dolly" and fingerprint["config"]["frames"] == 12
    with pytest.raises(Cancelled):                        # the same settings: accepted (it would resume)
        run_ablation(tmp_path / "a", cfg, stop)
    with pytest.raises(OutputExistsError, match="other settings.*frames"):
        run_ablation(tmp_path / "a", AblationConfig(paths="simple", scenes=2, resolution="160x90", frames=16,
                                                    colmap=False), stop)
    (tmp_path / "b").mkdir()
    (tmp_path / "b" / "something.txt").write_text("not an ablation")
    with pytest.raises(OutputExistsError, match="not empty"):
        run_ablation(tmp_path / "b", cfg, stop)
    assert main(["ablation", "--out", str(tmp_path / "a"), "--scenes", "3", "--quiet"]) == 2  # one-line error


def test_colmap_on_clean_dolly_registers_and_is_accurate(tmp_path):
    data = tmp_path / "data"
    generate(with_overrides(SceneConfig(), dict(engine="workbench", frames=24, resolution="160x90", seed=0,
                                                shape="circular", trajectory="dolly", degrade="clean")), data)
    r = run_colmap(data, tmp_path / "colmap")
    assert r.model and r.registered >= 0.9 * r.total_frames, r.reason
    assert r.ate_fraction < MAX_ATE_FRACTION and r.success               # < 5 % of the path length
    assert r.rotation_error_deg < 1.0 and r.relative_rotation_error_deg < 1.0
    assert 0.5 < r.path_length_m < 1.0                                   # 23 steps of 3 cm (0.3 m/s at 10 fps)
    saved = json.loads((tmp_path / "colmap" / "colmap.json").read_text())
    assert saved["result"]["registered"] == r.registered and saved["config"]["threads"] == 2


@pytest.mark.slow
def test_tiny_ablation_runs_resumes_and_reuses(tmp_path):
    out = tmp_path / "abl"
    cfg = AblationConfig(paths="simple", scenes=2, resolution="160x90", frames=16, degrade="clean", refine_steps=0,
                         colmap_presets=("clean",), colmap_scenes=1)

    def interrupt(stage, done, total):  # stops after the first scene and two of its runs
        return done < 3

    with pytest.raises(Cancelled):
        run_ablation(out, cfg, interrupt)
    first = sorted(out.glob("runs/*/*/result.json"))
    assert len(first) == 2

    res = run_ablation(out, cfg)
    assert (res.ran, res.reused) == (7, 2)                                 # 2 x 4 strategies + 1 COLMAP
    table = list(csv.DictReader(res.table_csv.open()))
    assert [r["strategy"] for r in table] == [*STRATEGIES, "colmap-clean"]
    for r in table:
        assert 0.0 <= float(r["success_rate"]) <= 1.0
        assert int(r["scenes"]) == (2 if r["kind"] == "two-view" else 1)
    md = res.table_md.read_text()
    assert "| Ours (informative pair) |" in md and "COLMAP SfM, all frames (clean)" in md
    assert "Two-view success" in md and "COLMAP success" in md and "## The paper's claim" in md
    assert cv2.imread(str(res.plot)) is not None
    colmap = next(r for r in res.records if r["kind"] == "colmap")
    assert colmap["colmap"]["total_frames"] == 16

    mtimes = {p: p.stat().st_mtime_ns for p in out.glob("runs/*/*/result.json")}
    again = run_ablation(out, cfg)
    assert (again.ran, again.reused) == (0, 9)
    assert {p: p.stat().st_mtime_ns for p in out.glob("runs/*/*/result.json")} == mtimes
    assert again.rows == res.rows
    with pytest.raises(OutputExistsError):
        run_ablation(out, AblationConfig(paths="simple", scenes=2, resolution="160x90", frames=16, degrade="realistic",
                                         refine_steps=0, colmap_presets=("clean",), colmap_scenes=1))


def test_a_refused_selection_and_a_scene_that_cannot_be_generated_are_counted_failures(tmp_path):
    """At 64x36 the informative selection refuses (too few features); a file where scene 1's folder belongs makes
    that scene impossible to generate. The ablation goes on and counts both as failures, with their reasons."""
    out = tmp_path / "abl"
    cfg = AblationConfig(paths="simple", scenes=2, resolution="64x36", frames=6, degrade="clean", refine_steps=0,
                         colmap_presets=("clean",), colmap_scenes=2)
    with pytest.raises(Cancelled):                                      # claims the folder, runs nothing
        run_ablation(out, cfg, lambda stage, done, total: False)
    (out / "scenes").mkdir()
    (out / "scenes" / "scene_0001").write_text("in the way")
    res = run_ablation(out, cfg)
    by = {(r["scene"], r["strategy"]): r for r in res.records}
    ours = by["scene_0000", "cipher"]
    assert not ours["completed"] and not ours["success"] and ours["failure"].startswith("SelectionRefused: ")
    for strategy in (*STRATEGIES, "colmap-clean"):
        lost = by["scene_0001", strategy]
        assert not lost["success"] and "could not be generated" in lost["failure"], lost
    table = {r["strategy"]: r for r in csv.DictReader(res.table_csv.open())}
    assert all(int(table[s]["scenes"]) == 2 for s in STRATEGIES) and table["cipher"]["successful"] == "0"
    assert not (out / "runs" / "scene_0001" / "cipher" / "result.json").exists()   # tried again next time


def test_shards_merge_into_the_whole_ablation(tmp_path):
    """Two shares of a tiny ablation, run apart and merged, give the table of the same ablation run whole; a
    missing share, a share of other settings and an unfinished run are refused by name."""
    cfg = AblationConfig(paths="simple", scenes=3, resolution="64x36", frames=6, degrade="clean", refine_steps=0,
                         colmap=False)
    whole = run_ablation(tmp_path / "whole", cfg)
    parts = [run_ablation(tmp_path / f"share{i}", cfg, shard=Shard(i, 2)) for i in range(2)]
    assert [[s["id"] for s in p.scenes] for p in parts] == [["scene_0000", "scene_0002"], ["scene_0001"]]
    assert "Share 1/2 of the scenes only" in parts[1].table_md.read_text()
    assert main(["ablation", "--out", str(tmp_path / "m"), "--merge", str(tmp_path / "share0"), "--quiet"]) == 2
    merged = merge_ablation(tmp_path / "merged", [tmp_path / "share1", tmp_path / "share0"])
    def plain(records, *folders):  # without times, and with the folders' names (in failure messages) made one
        text = json.dumps(sorted(({k: v for k, v in r.items() if k != "time_s"} for r in records),
                                 key=lambda r: (r["scene"], r["strategy"])))
        for folder in folders:
            text = text.replace(str(folder), "OUT")
        return json.loads(text)

    assert plain(merged.records, *(p.out for p in parts)) == plain(whole.records, whole.out)
    keep = lambda rows: [{k: v for k, v in r.items() if "time" not in k} for r in rows]  # noqa: E731
    assert keep(merged.rows) == keep(whole.rows)
    assert "Share" not in merged.table_md.read_text()
    other = run_ablation(tmp_path / "other", AblationConfig(paths="simple", scenes=3, resolution="64x36", frames=7,
                                                            degrade="clean", refine_steps=0, colmap=False),
                         shard=Shard(1, 2))
    with pytest.raises(InputError, match="different settings"):
        merge_ablation(tmp_path / "m2", [tmp_path / "share0", other.out])
    (tmp_path / "share0" / "runs" / "scene_0002" / "q1-q3" / "result.json").unlink()
    with pytest.raises(InputError, match="q1-q3 run on scene_0002 is not finished"):
        merge_ablation(tmp_path / "m3", [tmp_path / "share0", tmp_path / "share1"])


def test_bootstrap_interval_brackets_the_mean_and_narrows_with_more_scenes():
    few = bootstrap_ci([1.0, 0.0, 1.0, 1.0])
    many = bootstrap_ci([1.0, 0.0, 1.0, 1.0] * 25)
    assert few[0] <= 0.75 <= few[1] and many[0] <= 0.75 <= many[1]
    assert many[1] - many[0] < few[1] - few[0]
    assert bootstrap_ci([None, None]) is None and bootstrap_ci([2.0, None, 2.0]) == (2.0, 2.0)


@pytest.mark.slow
def test_a_crawler_run_ablation_runs_every_strategy(tmp_path):
    """One short crawler run through the cctv camera (burnt-in OSD, interlaced, stretched 4:3): every strategy
    runs to a record (a success or a named failure) and the tables name the recipe."""
    assert main(["ablation", "--out", str(tmp_path / "abl"), "--scenes", "1", "--frames", "60", "--resolution",
                 "160x90", "--refine-steps", "0", "--no-colmap", "--quiet"]) == 0
    summary = json.loads((tmp_path / "abl" / "summary.json").read_text())
    assert summary["config"]["degrade"] == "cctv" and summary["scenes"][0]["trajectory"] == "inspection"
    records = [json.loads(p.read_text()) for p in sorted((tmp_path / "abl" / "runs").glob("*/*/result.json"))]
    assert sorted(r["strategy"] for r in records) == sorted(STRATEGIES)
    for r in records:
        assert r["success"] or r["why_not"], r
    assert "a crawler's run (inspection path)" in (tmp_path / "abl" / "table.md").read_text()
