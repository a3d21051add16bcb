"""Ablation of the pair selection (paper section 3, Table 2): the informative pair against random, first-last and
Q1-Q3 on generated culverts with exact ground truth, plus a real SfM peer (COLMAP on all frames, ``colmap_peer``).
No bpy at import (scenes are rendered through ``synth.dataset.generate``), no matplotlib.

Scenes: scene k (k = 0 .. scenes-1) is ``SHAPES[k % 2]`` x ``TRAJECTORIES[(k // 2) % 3]`` with seed
``seed + k`` (so six scenes cover circular/box x dolly/pan/tilt once); the list is written to ``ablation.json``
and to the tables. The random strategy is seeded with the scene's seed.

Output folder ``out``:
- ``ablation.json``: the resolved ``AblationConfig`` and the scene list: the fingerprint. A run into a folder with
  another fingerprint is refused (``OutputExistsError``); the same arguments resume and reuse;
- ``scenes/scene_XXXX/``: the generated datasets (``generate`` resumes an interrupted one, returns a complete one);
  ``scenes/scene_XXXX-<preset>/`` the same scene with another camera preset, for COLMAP only;
- ``runs/scene_XXXX/<strategy>/``: ``run.job.run``'s folder, and ``result.json`` (metrics, or the failure
  reason; written atomically, last: a run with a ``result.json`` is complete and is never redone);
  ``runs/scene_XXXX/colmap-<preset>/``: ``colmap_peer.run_colmap``'s folder and its ``result.json``;
- ``table.md`` (Table 2's layout plus the extra columns, the definitions, the claim, per-scene results, timings),
  ``table.csv`` (one row per strategy and COLMAP preset, column ``strategy``), ``plot.png`` (bars per metric) and
  ``summary.json`` (all of it as data). These are rewritten from the result files on every run.

Success, failures and the claim are defined once here: ``SUCCESS_DEFINITION``, ``FAILURE_COUNTING``,
``colmap_peer.SUCCESS_DEFINITION`` and ``check_claim``. Nothing here is tuned to make the claim hold.
"""
from __future__ import annotations

import csv
import io
import json
import math
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from ..cipher_addon.core.base import atomic
from .colmap_peer import SUCCESS_DEFINITION as COLMAP_SUCCESS_DEFINITION
from .colmap_peer import ColmapConfig, run_colmap
from ..cipher_addon.core.base.errors import ConfigError, InputError, OutputExistsError
from ..cipher_addon.core.base.progress import Progress, notify
from ..cipher_addon.core.splats.reconstruct import ReconstructConfig
from ..cipher_addon.core.selection.pairs import METHODS, SelectionConfig
from ..cipher_addon.core.geometry.two_view import ReconstructionError

FORMAT_VERSION = 1
MARKER = "ablation.json"
STRATEGIES = ("random", "first-last", "q1-q3", "cipher")
"""Table order of the paper's Table 2 (ours last)."""
BASELINES = ("random", "first-last", "q1-q3")
LABELS = {"random": "Random Selection", "first-last": "First and Last", "q1-q3": "Q1 and Q3",
          "cipher": "Ours (informative pair)"}
SHAPES = ("circular", "box")
TRAJECTORIES = ("dolly", "pan", "tilt")

SUCCESS_MAX_ROTATION_DEG = 2.0
SUCCESS_MAX_TRANSLATION_DEG = 10.0
SUCCESS_MAX_DEPTH_ABS_REL = 0.10
SUCCESS_DEFINITION = (
    f"Two-view success: the run completes (a pair is selected, reconstructed and evaluated: pipeline.run raises "
    f"neither InputError nor ReconstructionError) and, measured against the truth, the relative rotation error "
    f"is < {SUCCESS_MAX_ROTATION_DEG:g} deg, the translation-direction error is < "
    f"{SUCCESS_MAX_TRANSLATION_DEG:g} deg and the depth AbsRel of the verified pixels of both input views is < "
    f"{SUCCESS_MAX_DEPTH_ABS_REL:.0%} (a run without verified depth pixels fails).")
FAILURE_COUNTING = (
    "Success rate = successful runs / scenes; a run that raised (no pair, no reconstruction) counts as a failure. "
    "The main table averages each strategy's metrics over its own successful runs only: a failed run's PSNR, "
    "SSIM, LPIPS, depth and pose errors are not averaged (a strategy that succeeds rarely is averaged over its "
    "easy scenes, so read the means with the success rate). Two further views are given: the scenes where all "
    "four strategies succeeded (the same scenes for everyone), and every run that completed, successful or not "
    "(runs that raised have no metrics and are left out there too).")
METRICS = (("psnr", "PSNR", True), ("ssim", "SSIM", True), ("lpips", "LPIPS", False),
           ("depth_abs_rel", "Depth AbsRel", False), ("rotation_error_deg", "Rot. err (deg)", False),
           ("translation_error_deg", "Transl. err (deg)", False))
"""(key, label, higher is better) of the two-view metrics compared; the first three are the paper's."""
PAPER_METRICS = ("psnr", "ssim", "lpips")
QUICK = {"scenes": 6, "resolution": "160x90", "frames": 24, "refine_steps": 0, "colmap_scenes": 1}
FULL = {"scenes": 12, "resolution": "256x144", "frames": 32, "refine_steps": ReconstructConfig.refine_steps,
        "colmap_scenes": None}
"""Defaults of the fields left None, for ``quick`` and otherwise; ``colmap_scenes`` None means every scene."""


@dataclass
class AblationConfig:
    """What the ablation runs; None fields take ``QUICK``'s or ``FULL``'s value (``resolved``)."""
    scenes: int | None = None
    """number of scenes (6 quick, 12 otherwise); scene k's shape, trajectory and seed follow from k"""
    quick: bool = False
    """small and fast: 6 scenes at 160x90, 24 frames, no refinement, COLMAP on the first scene only"""
    seed: int = 0
    """scene k uses seed + k (also the seed of its random pair)"""
    resolution: str | None = None
    """WxH of the generated videos (160x90 quick, 256x144 otherwise)"""
    frames: int | None = None
    """frames per scene (24 quick, 32 otherwise)"""
    engine: str = "workbench"
    """workbench (fast, shaded from the truth) or cycles (path traced; slow on a CPU)"""
    degrade: str = "realistic"
    """camera preset of the scenes the four strategies see (synth/degrade.py)"""
    refine_steps: int | None = None
    """Gaussian refinement steps of the reconstruction (0 quick, ReconstructConfig's default otherwise)"""
    colmap: bool = True
    """run the COLMAP peer"""
    colmap_presets: tuple[str, ...] = ("clean", "realistic")
    """camera presets COLMAP runs on (a preset other than ``degrade`` renders the scene again with it)"""
    colmap_scenes: int | None = None
    """COLMAP runs on the first this many scenes (1 quick, all otherwise)"""
    colmap_config: ColmapConfig = field(default_factory=ColmapConfig)

    def resolved(self) -> "AblationConfig":
        """A validated copy without None fields."""
        preset = QUICK if self.quick else FULL
        values = {k: (getattr(self, k) if getattr(self, k) is not None else v) for k, v in preset.items()}
        cfg = replace(self, **values, colmap_presets=tuple(self.colmap_presets))
        if cfg.colmap_scenes is None:
            cfg.colmap_scenes = cfg.scenes
        cfg.validate()
        return cfg

    def validate(self) -> None:
        from ..synth import degrade

        if not isinstance(self.scenes, int) or self.scenes < 1:
            raise ConfigError(f"ablation.scenes must be at least 1, got {self.scenes!r}")
        if not isinstance(self.seed, int) or self.seed < 0:
            raise ConfigError(f"ablation.seed must be a whole number >= 0, got {self.seed!r}")
        if self.engine not in ("workbench", "cycles"):
            raise ConfigError(f"ablation.engine must be workbench or cycles, got {self.engine!r}")
        for preset in (self.degrade, *self.colmap_presets):
            if preset not in degrade.PRESETS:
                raise ConfigError(f"camera preset must be one of {', '.join(degrade.PRESETS)}, got {preset!r}")
        if self.refine_steps < 0:
            raise ConfigError(f"ablation.refine_steps must be >= 0, got {self.refine_steps}")
        if self.colmap_scenes is not None and self.colmap_scenes < 0:
            raise ConfigError(f"ablation.colmap_scenes must be >= 0, got {self.colmap_scenes}")
        self.colmap_config.validate()


@dataclass
class AblationResult:
    """``rows``: one aggregate per strategy and COLMAP preset (``table.csv``'s rows as dicts); ``claim``: lines
    (part, holds True/False/None = not testable, text); ``records``: every run's result.json; ``ran`` and
    ``reused``: runs done now and runs found complete; ``time_s``: this call's wall time."""
    out: Path
    config: AblationConfig
    scenes: list[dict]
    rows: list[dict]
    claim: list[dict]
    records: list[dict]
    table_md: Path
    table_csv: Path
    plot: Path
    ran: int
    reused: int
    time_s: float
    timings: dict
    lpips_note: str | None = None
    """why LPIPS is missing (None when measured)"""


def scene_list(cfg: AblationConfig) -> list[dict]:
    """The scenes of a resolved config: id, index, shape, trajectory, seed."""
    return [{"id": f"scene_{k:04d}", "index": k, "shape": SHAPES[k % len(SHAPES)],
             "trajectory": TRAJECTORIES[(k // len(SHAPES)) % len(TRAJECTORIES)], "seed": cfg.seed + k}
            for k in range(cfg.scenes)]


def scene_config(cfg: AblationConfig, scene: dict, preset: str | None = None):
    """The ``SceneConfig`` of ``scene`` (camera preset ``preset``, default the ablation's)."""
    from ..synth.config import SceneConfig, with_overrides

    return with_overrides(SceneConfig(), dict(shape=scene["shape"], trajectory=scene["trajectory"],
                                              seed=scene["seed"], frames=cfg.frames, resolution=cfg.resolution,
                                              engine=cfg.engine, degrade=preset or cfg.degrade))


def judge(record: dict) -> tuple[bool, list[str]]:
    """(success, why not) of a two-view run's record by ``SUCCESS_DEFINITION``."""
    if not record.get("completed"):
        return False, [record.get("failure") or "the run did not complete"]
    m = record.get("metrics") or {}
    why = []
    checks = (("rotation_error_deg", SUCCESS_MAX_ROTATION_DEG, "rotation error {v:.2f} deg >= {b:g}"),
              ("translation_error_deg", SUCCESS_MAX_TRANSLATION_DEG, "translation error {v:.2f} deg >= {b:g}"),
              ("depth_abs_rel", SUCCESS_MAX_DEPTH_ABS_REL, "depth AbsRel {v:.3f} >= {b:g}"))
    for key, bound, text in checks:
        v = m.get(key)
        if v is None or not math.isfinite(v):
            why.append(f"no {key.replace('_', ' ')} (not measurable)")
        elif v >= bound:
            why.append(text.format(v=v, b=bound))
    return not why, why


# --- running ---------------------------------------------------------------------------------------------------

def _fingerprint(cfg: AblationConfig, scenes: list[dict]) -> dict:
    return json.loads(json.dumps(atomic.plain({"format_version": FORMAT_VERSION, "config": asdict(cfg),
                                               "scenes": scenes})))


def _claim_folder(out: Path, fingerprint: dict) -> None:
    """Refuse a folder that holds something else; write the fingerprint into a new one."""
    marker = out / MARKER
    if out.exists() and not out.is_dir():
        raise OutputExistsError(f"{out} exists and is not a folder")
    if marker.exists():
        try:
            previous = json.loads(marker.read_text())
        except (OSError, json.JSONDecodeError):
            previous = None
        if previous != fingerprint:
            old = (previous or {}).get("config", {}) if isinstance(previous, dict) else {}
            changed = sorted(k for k in set(old) | set(fingerprint["config"])
                             if old.get(k) != fingerprint["config"].get(k))
            detail = f" (different: {', '.join(changed)})" if changed else ""
            raise OutputExistsError(f"{out} holds an ablation made with other settings{detail}; choose another "
                                    f"--out folder (or delete that one) to run these settings")
        return
    if out.exists() and any(out.iterdir()):
        raise OutputExistsError(f"{out} is not empty and holds no ablation; choose an empty or new folder")
    atomic.write_json(marker, fingerprint)


def _read_record(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None  # missing or torn by a crash: the run is redone


def _two_view_run(dataset: Path, folder: Path, scene: dict, strategy: str, cfg: AblationConfig,
                  progress: Progress | None) -> dict:
    from ..cipher_addon.core.run.job import RunConfig, run as run_pipeline

    run_cfg = RunConfig(selection=SelectionConfig(method=strategy, seed=scene["seed"]),
                        reconstruction=replace(ReconstructConfig(), refine_steps=cfg.refine_steps),
                        semantics=False)                              # the ablation measures pair selection
    record = {"scene": scene["id"], "strategy": strategy, "kind": "two-view", "completed": False,
              "failure": None, "pair": None, "metrics": None}
    (folder / "selection.json").unlink(missing_ok=True)  # left by an interrupted attempt: not this run's pair
    clock = time.perf_counter()
    try:
        result = run_pipeline(dataset, folder, run_cfg, overwrite=True, progress=progress)
        record.update(completed=True, pair=list(result.pair), metrics=result.metrics)
    except (ReconstructionError, InputError) as e:
        record["failure"] = f"{type(e).__name__}: {e}"
        selection = _read_record(folder / "selection.json")  # the pair, when the selection got that far
        if selection and selection.get("pair"):
            record["pair"] = list(selection["pair"])
    record["time_s"] = time.perf_counter() - clock
    record["success"], record["why_not"] = judge(record)
    return record


def _colmap_run(dataset: Path, folder: Path, scene: dict, preset: str, cfg: AblationConfig,
                progress: Progress | None) -> dict:
    clock = time.perf_counter()
    r = run_colmap(dataset, folder, cfg.colmap_config, progress)
    return {"scene": scene["id"], "strategy": f"colmap-{preset}", "kind": "colmap", "preset": preset,
            "completed": r.model, "failure": None if r.success else r.reason, "colmap": r.to_dict(),
            "success": r.success, "time_s": time.perf_counter() - clock, "colmap_time_s": r.time_s}


def run_ablation(out: str | Path, config: AblationConfig | None = None,
                 progress: Progress | None = None) -> AblationResult:
    """Run (or resume) the ablation of ``config`` into ``out`` and write its tables (module docstring)."""
    from ..synth.config import resolve
    from ..synth.dataset import generate

    started = time.perf_counter()
    cfg = (config or AblationConfig()).resolved()
    scenes = scene_list(cfg)
    for scene in scenes:  # every scene's settings are checked before anything is rendered
        for preset in {cfg.degrade, *(cfg.colmap_presets if cfg.colmap else ())}:
            resolve(scene_config(cfg, scene, preset))
    out = Path(out)
    _claim_folder(out, _fingerprint(cfg, scenes))

    colmap_scenes = scenes[:cfg.colmap_scenes] if cfg.colmap else []
    total = len(scenes) * (1 + len(STRATEGIES)) + len(colmap_scenes) * len(cfg.colmap_presets) * 2
    state = {"done": 0, "ran": 0, "reused": 0}

    def inner(stage, done, count):  # one bar for the whole ablation; keeps the callback's power to cancel
        return progress("ablation", state["done"], total) if progress is not None else None

    def step():
        state["done"] += 1
        notify(progress, "ablation", state["done"], total)

    def dataset_for(scene, preset):
        path = out / "scenes" / (scene["id"] if preset == cfg.degrade else f"{scene['id']}-{preset}")
        if not (path / "transforms.json").is_file():
            clock = time.perf_counter()
            generate(scene_config(cfg, scene, preset), path, progress=inner)
            atomic.write_json(out / "runs" / scene["id"] / f"generate-{preset}.json",
                              {"dataset": str(path), "time_s": time.perf_counter() - clock})
        else:
            generate(scene_config(cfg, scene, preset), path)  # only checks it is the same, complete dataset
        step()
        return path

    def task(folder, make):
        path = folder / "result.json"
        record = _read_record(path)
        if record is None:
            record = make()
            atomic.write_json(path, record)
            state["ran"] += 1
        else:
            state["reused"] += 1
        step()
        return record

    notify(progress, "ablation", 0, total)
    records = []
    for scene in scenes:
        dataset = dataset_for(scene, cfg.degrade)
        for strategy in STRATEGIES:
            folder = out / "runs" / scene["id"] / strategy
            records.append(task(folder, lambda: _two_view_run(dataset, folder, scene, strategy, cfg, inner)))
    for scene in colmap_scenes:
        for preset in cfg.colmap_presets:
            dataset = dataset_for(scene, preset)
            folder = out / "runs" / scene["id"] / f"colmap-{preset}"
            records.append(task(folder, lambda: _colmap_run(dataset, folder, scene, preset, cfg, inner)))

    for r in records:  # the definition lives here: judge again, whatever an older result.json said
        if r["kind"] == "two-view":
            r["success"], r["why_not"] = judge(r)
    rows, common = aggregate(records, scenes, cfg)
    claim = check_claim(rows, len(scenes), common)
    timings = _timings(records, out, scenes, cfg, time.perf_counter() - started)
    lpips_note = _lpips_note(records)
    md = table_markdown(rows, claim, records, scenes, cfg, common, timings, lpips_note)
    paths = (atomic.write_bytes(out / "table.md", md.encode()),
             atomic.write_bytes(out / "table.csv", table_csv(rows).encode()),
             atomic.write_png(out / "plot.png", plot(rows)))
    atomic.write_json(out / "summary.json", {
        "config": asdict(cfg), "scenes": scenes, "success_definition": SUCCESS_DEFINITION,
        "colmap_success_definition": COLMAP_SUCCESS_DEFINITION, "failure_counting": FAILURE_COUNTING,
        "rows": rows, "common_scenes": common, "claim": claim, "timings": timings, "lpips": lpips_note})
    return AblationResult(out, cfg, scenes, rows, claim, records, *paths, ran=state["ran"],
                          reused=state["reused"], time_s=time.perf_counter() - started, timings=timings,
                          lpips_note=lpips_note)


# --- aggregation -----------------------------------------------------------------------------------------------

def _mean(values) -> float | None:
    vals = [float(v) for v in values if v is not None and math.isfinite(v)]
    return float(np.mean(vals)) if vals else None


def aggregate(records: list[dict], scenes: list[dict], cfg: AblationConfig | None = None
              ) -> tuple[list[dict], list[str]]:
    """-> (rows, common scene ids). A row per strategy (``STRATEGIES`` order) and per COLMAP preset found in
    ``records``: counts, success rate and the metric means over the successful runs (plain keys), over the
    common scenes (``_common``) and over the completed runs (``_completed``)."""
    n = len(scenes)
    by = {}
    for r in records:
        by.setdefault(r["strategy"], []).append(r)
    ok = {s: {r["scene"] for r in by.get(s, []) if r.get("success")} for s in STRATEGIES}
    common = sorted(set.intersection(*ok.values())) if all(s in by for s in STRATEGIES) else []
    rows = []
    for strategy in STRATEGIES:
        runs = by.get(strategy, [])
        row = _counts(strategy, LABELS[strategy], "two-view", runs, n)
        views = {"": [r for r in runs if r.get("success")],
                 "_common": [r for r in runs if r["scene"] in common],
                 "_completed": [r for r in runs if r.get("completed")]}
        for suffix, chosen in views.items():
            for key, _, _ in METRICS:
                row[key + suffix] = _mean((r.get("metrics") or {}).get(key) for r in chosen)
            row["n" + suffix] = len(chosen)
        row["registered_fraction"] = row["ate_fraction"] = None
        rows.append(row)
    for strategy in sorted(s for s in by if s.startswith("colmap-")):
        runs = by[strategy]
        preset = strategy.split("-", 1)[1]
        row = _counts(strategy, f"COLMAP SfM, all frames ({preset})", "colmap", runs, len(runs))
        good = [r["colmap"] for r in runs if r.get("success")]
        done = [r["colmap"] for r in runs if r.get("completed")]
        for suffix, chosen in (("", good), ("_completed", done)):
            for key, _, _ in METRICS:
                row[key + suffix] = None
            row["rotation_error_deg" + suffix] = _mean(c["relative_rotation_error_deg"] for c in chosen)
            row["translation_error_deg" + suffix] = _mean(c["relative_translation_error_deg"] for c in chosen)
            row["ate_fraction" + suffix] = _mean(c["ate_fraction"] for c in chosen)
            row["n" + suffix] = len(chosen)
        row["registered_fraction"] = _mean(r["colmap"]["registered_fraction"] for r in runs)
        row["colmap_time_s"] = _mean(r["colmap"]["time_s"] for r in runs)
        row["n_common"] = None
        rows.append(row)
    return rows, common


def _counts(strategy, label, kind, runs, scenes) -> dict:
    successful = sum(1 for r in runs if r.get("success"))
    return {"strategy": strategy, "label": label, "kind": kind, "scenes": scenes,
            "completed": sum(1 for r in runs if r.get("completed")), "successful": successful,
            "success_rate": successful / scenes if scenes else None,
            "mean_time_s": _mean(r.get("time_s") for r in runs)}


def _better(a: float, b: float, higher: bool) -> bool:
    return a > b if higher else a < b


def check_claim(rows: list[dict], scenes: int, common: list[str]) -> list[dict]:
    """The paper's claim, part by part: "the informative pair beats every baseline on every metric, and
    reconstructs every scene while the baselines succeed in fewer than half". -> lines {part, holds, text};
    holds is None where a part cannot be tested.

    "Beats" is strict (a tie does not beat) and is tested per metric in each of the three views of
    ``aggregate``. In the views "successful runs" and "all completed runs" a baseline without a single run in
    the view (it never succeeded, or never completed) has no mean and is counted as beaten, and the line says so;
    the informative pair needs a value of its own. The common-scenes view needs at least one common scene.
    A metric's line holds when every testable view holds."""
    row = {r["strategy"]: r for r in rows}
    lines = []
    views = (("", "successful runs"), ("_common", f"common scenes (n={len(common)})"),
             ("_completed", "all completed runs"))
    part1 = []
    for key, label, higher in METRICS:
        parts, verdicts = [], []
        for suffix, name in views:
            ours = row["cipher"].get(key + suffix)
            theirs = {b: row[b].get(key + suffix) for b in BASELINES}
            if suffix == "_common" and not common:
                parts.append(f"{name}: not testable (no scene where all four succeeded)")
                continue
            if ours is None:
                parts.append(f"{name}: not testable (no value for ours)")
                continue
            absent = [b for b, v in theirs.items() if v is None and not row[b].get("n" + suffix)]
            missing = [b for b, v in theirs.items() if v is None and b not in absent]
            if missing:  # runs exist but the metric was not measured on them
                parts.append(f"{name}: not testable (no value for {', '.join(missing)})")
                continue
            present = {b: v for b, v in theirs.items() if v is not None}
            beaten = all(_better(ours, v, higher) for v in present.values())
            verdicts.append(beaten)
            text = f"{name}: {'holds' if beaten else 'does not hold'} (ours {ours:.4g}"
            if present:
                best = max(present, key=lambda b: present[b] if higher else -present[b])
                text += f" vs best baseline {best} {present[best]:.4g}"
            if absent:
                text += f"; {', '.join(absent)}: no run in this view, counted as beaten"
            parts.append(text + ")")
        holds = all(verdicts) if verdicts else None
        part1.append(holds)
        arrow = "higher" if higher else "lower"
        paper = "" if key in PAPER_METRICS else " [extra metric]"
        lines.append({"part": f"beats every baseline on {label} ({arrow} is better){paper}", "holds": holds,
                      "text": "; ".join(parts)})
    tested = [h for h in part1 if h is not None]
    untested = [m[1] for m, h in zip(METRICS, part1) if h is None]
    lines.insert(0, {"part": "the informative pair beats every baseline on every metric",
                     "holds": all(tested) if tested else None,
                     "text": (f"{sum(tested)}/{len(tested)} testable metrics hold in every testable view"
                              + (f"; not testable: {', '.join(untested)}" if untested else ""))})
    ours = row["cipher"]
    lines.append({"part": "the informative pair reconstructs every scene",
                  "holds": ours["successful"] == scenes,
                  "text": f"successful on {ours['successful']}/{scenes} scenes (completed {ours['completed']}/"
                          f"{scenes})"})
    for b in BASELINES:
        r = row[b]
        lines.append({"part": f"{LABELS[b]} succeeds in fewer than half of the scenes",
                      "holds": r["success_rate"] < 0.5,
                      "text": f"successful on {r['successful']}/{scenes} = {r['success_rate']:.0%}"})
    for r in rows:
        if r["kind"] == "colmap":
            lines.append({"part": f"[context, not part of the claim] {r['label']}: SfM struggles on this footage",
                          "holds": r["success_rate"] < 0.5 if r["success_rate"] is not None else None,
                          "text": f"COLMAP successful on {r['successful']}/{r['scenes']} scenes, registering "
                                  f"{_fmt(r['registered_fraction'], '.0%')} of the frames on average"})
    return lines


def _timings(records, out: Path, scenes, cfg, wall: float) -> dict:
    per = {}
    for r in records:
        per.setdefault(r["strategy"], []).append(r.get("time_s") or 0.0)
    gen = []
    for scene in scenes:
        for f in sorted((out / "runs" / scene["id"]).glob("generate-*.json")):
            rec = _read_record(f)
            if rec:
                gen.append(rec["time_s"])
    colmap = {f"{r['scene']}/{r['preset']}": r["colmap"]["time_s"] for r in records if r["kind"] == "colmap"}
    return {"this_call_s": wall, "generation_s_total": float(sum(gen)), "generation_s_mean": _mean(gen),
            "runs_s_total": float(sum(sum(v) for v in per.values())),
            "per_strategy_s": {k: {"mean": _mean(v), "max": max(v), "total": float(sum(v))} for k, v in per.items()},
            "colmap_s": colmap}


def _lpips_note(records) -> str | None:
    """None when some run measured LPIPS, else why it is missing."""
    if any((r.get("metrics") or {}).get("lpips") is not None for r in records):
        return None
    for r in records:
        note = (r.get("metrics") or {}).get("lpips_note")
        if note:
            return note
    from ..cipher_addon.core.evaluation.lpips import lpips_available

    ok, why = lpips_available()
    return why or "no run measured it"


# --- output ----------------------------------------------------------------------------------------------------

def _fmt(v, spec: str = ".4g", na: str = "n/a") -> str:
    return na if v is None else format(v, spec)


FORMATS = {"psnr": ".3f", "ssim": ".4f", "lpips": ".4f", "depth_abs_rel": ".4f", "rotation_error_deg": ".3f",
           "translation_error_deg": ".3f"}


def _metric_cells(rows, suffix: str, lpips_note: str | None) -> list[list[str]]:
    """Formatted metric cells per row, the best two-view value of each column in bold."""
    best = {}
    for key, _, higher in METRICS:
        vals = [r.get(key + suffix) for r in rows if r["kind"] == "two-view" and r.get(key + suffix) is not None]
        if vals:
            best[key] = max(vals) if higher else min(vals)
    cells = []
    for r in rows:
        line = []
        for key, _, _ in METRICS:
            v = r.get(key + suffix)
            if v is None:
                text = "n/a¹" if key == "lpips" and lpips_note and r["kind"] == "two-view" else "n/a"
                if r["kind"] == "colmap" and key in ("rotation_error_deg", "translation_error_deg"):
                    text = "n/a"
            else:
                text = format(v, FORMATS[key])
                if r["kind"] == "colmap" and key in ("rotation_error_deg", "translation_error_deg"):
                    text += "²"
                elif best.get(key) == v:
                    text = f"**{text}**"
            line.append(text)
        cells.append(line)
    return cells


def main_table(rows: list[dict], lpips_note: str | None) -> str:
    """The Table 2 layout with the extra columns, over each strategy's successful runs, and its footnotes."""
    out = io.StringIO()
    w = out.write
    w("| Selection Strategy | PSNR ↑ | SSIM ↑ | LPIPS ↓ | Success ↑ | Depth AbsRel ↓ | Rot. err (deg) ↓ | "
      "Transl. err (deg) ↓ | Registered | ATE / path ↓ | Time / run (s) |\n"
      "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n")
    for r, c in zip(rows, _metric_cells(rows, "", lpips_note)):
        success = f"{r['successful']}/{r['scenes']} ({_fmt(r['success_rate'], '.2f')})"
        w(f"| {r['label']} | {c[0]} | {c[1]} | {c[2]} | {success} | {c[3]} | {c[4]} | {c[5]} | "
          f"{_fmt(r.get('registered_fraction'), '.0%')} | {_fmt(r.get('ate_fraction'), '.2%')} | "
          f"{_fmt(r['mean_time_s'], '.1f')} |\n")
    w("\n")
    if lpips_note:
        w(f"¹ LPIPS n/a: {lpips_note}\n\n")
    if any(r["kind"] == "colmap" for r in rows):
        w("² COLMAP: mean rotation and translation-direction errors of the relative poses between consecutive "
          "registered frames (two-view rows: the relative pose of the selected pair; not like for like). COLMAP "
          "has no renderer and no dense depth here: PSNR, SSIM, LPIPS and depth are n/a. Registered: mean "
          "fraction of the frames registered, over all its runs (0 without a model); ATE / path: over its "
          "successful runs. Time / run: COLMAP's includes writing its frames.\n\n")
    w("Bold: the best of the four selection strategies in the column. Time / run: mean wall time over all of the "
      "row's runs (failures included), measured on a shared 2-core CPU.\n\n")
    return out.getvalue()


def table_markdown(rows, claim, records, scenes, cfg: AblationConfig, common, timings, lpips_note) -> str:
    out = io.StringIO()
    w = out.write
    w("# Ablation of the pair selection (paper Table 2) and a COLMAP peer\n\n")
    w(f"{len(scenes)} generated scenes, {cfg.resolution}, {cfg.frames} frames, engine {cfg.engine}, camera "
      f"preset {cfg.degrade} (the video, undistorted onto the true pinhole camera), reconstruction refine steps "
      f"{cfg.refine_steps}, true intrinsics given. Scene k: {'/'.join(SHAPES)}[k % 2] x "
      f"{'/'.join(TRAJECTORIES)}[(k // 2) % 3], seed {cfg.seed} + k.\n\n")
    w("## Definitions\n\n")
    w(f"- {SUCCESS_DEFINITION}\n- {COLMAP_SUCCESS_DEFINITION}\n- {FAILURE_COUNTING}\n\n")
    w("## Table 2 layout, over each strategy's successful runs\n\n")
    w(main_table(rows, lpips_note))
    w(f"## Over the scenes where all four strategies succeeded (n = {len(common)}"
      f"{': ' + ', '.join(common) if common else ''})\n\n")
    two = [r for r in rows if r["kind"] == "two-view"]
    w("| Selection Strategy | PSNR ↑ | SSIM ↑ | LPIPS ↓ | Depth AbsRel ↓ | Rot. err (deg) ↓ | Transl. err (deg) ↓ |\n"
      "|---|---:|---:|---:|---:|---:|---:|\n")
    for r, c in zip(two, _metric_cells(two, "_common", lpips_note)):
        w(f"| {r['label']} | " + " | ".join(c) + " |\n")
    w("\n## Over every run that completed (successful or not)\n\n")
    w("| Selection Strategy | completed | PSNR ↑ | SSIM ↑ | LPIPS ↓ | Depth AbsRel ↓ | Rot. err (deg) ↓ | "
      "Transl. err (deg) ↓ |\n|---|---:|---:|---:|---:|---:|---:|---:|\n")
    for r, c in zip(rows, _metric_cells(rows, "_completed", lpips_note)):
        w(f"| {r['label']} | {r['completed']}/{r['scenes']} | " + " | ".join(c) + " |\n")
    w("\n## The paper's claim\n\n")
    w('"The informative pair beats every baseline on every metric, and reconstructs every scene while the '
      'baselines succeed in fewer than half."\n\n')
    for line in claim:
        w(f"- {line['part']}: **{_verdict(line['holds'])}** — {line['text']}\n")
    w("\n## Per scene\n\n")
    strategies = [r["strategy"] for r in rows]
    w("| scene | shape | trajectory | seed | " + " | ".join(strategies) + " |\n|---|---|---|---:|"
      + "---|" * len(strategies) + "\n")
    cell = {(r["scene"], r["strategy"]): r for r in records}
    for s in scenes:
        w(f"| {s['id']} | {s['shape']} | {s['trajectory']} | {s['seed']} | "
          + " | ".join(_scene_cell(cell.get((s["id"], k))) for k in strategies) + " |\n")
    w("\n## Timings\n\n")
    w(f"- this call: {timings['this_call_s']:.1f} s (reused results cost nothing); scene generation "
      f"{timings['generation_s_total']:.1f} s in all ({_fmt(timings['generation_s_mean'], '.1f')} s per "
      f"dataset); runs {timings['runs_s_total']:.1f} s in all\n")
    for k, v in timings["per_strategy_s"].items():
        w(f"- {k}: {_fmt(v['mean'], '.1f')} s per run on average, at most {v['max']:.1f} s\n")
    for k, v in timings["colmap_s"].items():
        w(f"- COLMAP {k}: {v:.1f} s (extraction + matching + mapping)\n")
    w("\n## Notes\n\n")
    w("- PSNR, SSIM and LPIPS come from `evaluate`: the reconstruction rendered at held-out frames between the "
      "pair (up to 5, else the frames next to it), so each strategy is measured on the frames its own pair "
      "spans: first-last interpolates across the whole video, a random pair of neighbouring frames is measured "
      "just outside it.\n")
    w("- The strategies and COLMAP get the true intrinsics; the two-view method reconstructs two frames, COLMAP "
      f"every frame (max {cfg.colmap_config.max_features} SIFT features, {cfg.colmap_config.matching} matching, "
      f"overlap {cfg.colmap_config.overlap}, {cfg.colmap_config.threads} threads, PINHOLE fixed; see "
      "`colmap_peer`).\n")
    w("- Nothing was tuned to make the claim hold; the thresholds above were fixed before the runs.\n")
    return out.getvalue()


def _verdict(holds) -> str:
    return "not testable" if holds is None else "holds" if holds else "does not hold"


def _scene_cell(r: dict | None) -> str:
    if r is None:
        return ""
    if r["kind"] == "colmap":
        c = r["colmap"]
        state = "ok" if r["success"] else "fail"
        ate = f", ATE {c['ate_fraction']:.1%}" if c.get("ate_fraction") is not None else ""
        return f"{state}: {c['registered']}/{c['total_frames']} reg.{ate}" + (
            "" if r["success"] else f" ({r.get('failure')})")
    if not r.get("completed"):
        pair = f" ({r['pair'][0]},{r['pair'][1]})" if r.get("pair") else ""
        return f"error{pair}: {str(r.get('failure')).split(': ', 1)[-1].split(';')[0][:80]}"
    m = r["metrics"]
    pair = f"({r['pair'][0]},{r['pair'][1]})"
    text = f"{pair} {_fmt(m.get('psnr'), '.1f')} dB"
    return f"ok {text}" if r["success"] else f"fail {text}: {'; '.join(r['why_not'])}"


CSV_KEYS = ("strategy", "label", "kind", "scenes", "completed", "successful", "success_rate", "mean_time_s",
            *(k for k, _, _ in METRICS), "n",
            *(k + "_common" for k, _, _ in METRICS), "n_common",
            *(k + "_completed" for k, _, _ in METRICS), "n_completed",
            "registered_fraction", "ate_fraction", "colmap_time_s")


def table_csv(rows: list[dict]) -> str:
    """One row per strategy and COLMAP preset; empty cells where a value does not apply or is missing."""
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=CSV_KEYS, extrasaction="ignore", lineterminator="\n")
    writer.writeheader()
    for r in rows:
        writer.writerow({k: "" if r.get(k) is None else r.get(k) for k in CSV_KEYS})
    return buf.getvalue()


COLOURS = {"random": (150, 150, 150), "first-last": (80, 160, 230), "q1-q3": (240, 170, 60),
           "cipher": (40, 170, 80), "colmap-clean": (170, 90, 200), "colmap-realistic": (210, 70, 90)}


def plot(rows: list[dict]) -> np.ndarray:
    """(H, W, 3) uint8 RGB: one bar chart per metric (success rate and the means over successful runs), a bar
    per strategy; rows without the value get no bar ("n/a")."""
    import cv2

    panels = [("success_rate", "success rate", True)] + [(k, lab, hi) for k, lab, hi in METRICS]
    panels = [p for p in panels if any(r.get(p[0]) is not None for r in rows)]
    pw, ph, cols = 330, 250, 4
    n_rows = math.ceil(len(panels) / cols)
    legend_h = 26 * math.ceil(len(rows) / 3) + 34
    img = np.full((n_rows * ph + legend_h, cols * pw, 3), 255, np.uint8)
    font = cv2.FONT_HERSHEY_SIMPLEX
    for p, (key, label, higher) in enumerate(panels):
        x0, y0 = (p % cols) * pw, (p // cols) * ph
        cv2.putText(img, f"{label} ({'higher' if higher else 'lower'} is better)", (x0 + 10, y0 + 20), font, 0.45,
                    (0, 0, 0), 1, cv2.LINE_AA)
        vals = [r.get(key) for r in rows]
        top = max([v for v in vals if v is not None] + [1e-9])
        top = 1.0 if key == "success_rate" else top * 1.15
        base, height = y0 + ph - 30, ph - 70
        cv2.line(img, (x0 + 10, base), (x0 + pw - 10, base), (0, 0, 0), 1)
        bw = (pw - 30) // max(len(rows), 1)
        for i, (r, v) in enumerate(zip(rows, vals)):
            bx = x0 + 15 + i * bw
            colour = COLOURS.get(r["strategy"], (100, 100, 100))
            if v is None:
                cv2.putText(img, "n/a", (bx + 4, base - 5), font, 0.35, (120, 120, 120), 1, cv2.LINE_AA)
                continue
            bh = int(round(height * max(v, 0) / top))
            cv2.rectangle(img, (bx + 3, base - bh), (bx + bw - 3, base), colour, -1)
            cv2.putText(img, f"{v:.3g}", (bx + 2, base - bh - 4), font, 0.35, (0, 0, 0), 1, cv2.LINE_AA)
    y = n_rows * ph + 18
    for i, r in enumerate(rows):
        lx, ly = 10 + (i % 3) * 430, y + (i // 3) * 26
        cv2.rectangle(img, (lx, ly - 11), (lx + 16, ly + 3), COLOURS.get(r["strategy"], (100, 100, 100)), -1)
        cv2.putText(img, r["label"], (lx + 22, ly), font, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, "Means over each row's successful runs. COLMAP pose errors: relative poses of consecutive "
                "registered frames (two-view rows: the selected pair).", (10, img.shape[0] - 10), font, 0.42,
                (60, 60, 60), 1, cv2.LINE_AA)
    return img
