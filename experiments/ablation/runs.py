"""Running the ablation (``run_ablation``): claim the output folder, generate the scenes, run every strategy and
COLMAP once (a run with a ``result.json`` is reused), then write the tables; one share of the scenes per machine
(``shard``) and the shares' folders joined into one table (``merge_ablation``) (the package docstring)."""
from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

from ..colmap_peer import SUCCESS_DEFINITION as COLMAP_SUCCESS_DEFINITION
from ..colmap_peer import ColmapConfig, run_colmap
from ...cipher_addon.core.base import atomic
from ...cipher_addon.core.base.claim import claim_folder, read_json
from ...cipher_addon.core.base.errors import Cancelled, CipherError, InputError
from ...cipher_addon.core.base.progress import Progress, notify
from ...cipher_addon.core.base.shard import Shard, parse_shard
from ...cipher_addon.core.selection.pairs import SelectionConfig
from ...cipher_addon.core.splats.reconstruct import ReconstructConfig
from .aggregate import aggregate, lpips_note, mean
from .config import STRATEGIES, AblationConfig, scene_config, scene_list
from .definitions import FAILURE_COUNTING, SUCCESS_DEFINITION, judge
from .paper_claim import check_claim
from .plot import plot
from .tables import table_csv, table_markdown

FORMAT_VERSION = 2
MARKER = "ablation.json"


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
    shard: Shard = Shard()
    """the share of the scenes this folder holds (0/1: all of them)"""


def run_ablation(out: str | Path, config: AblationConfig | None = None, progress: Progress | None = None,
                 shard: Shard = Shard()) -> AblationResult:
    """Run (or resume) the ablation of ``config`` into ``out`` and write its tables (the package docstring);
    ``shard``: only the scenes k in it (``merge_ablation`` joins the shares' folders)."""
    started = time.perf_counter()
    cfg = (config or AblationConfig()).resolved()
    scenes = scene_list(cfg)
    mine = [s for s in scenes if s["index"] in shard]
    _check_scenes(cfg, mine)
    out = Path(out)
    claim_folder(out, MARKER, _fingerprint(cfg, scenes, shard), what="an ablation",
                 remedy="choose a new or empty --out folder (or delete this one) to run these settings")
    runs = _Runs(out, cfg, mine, progress)
    records = _judged(runs.records())
    return _write_results(out, cfg, mine, records, {s["id"]: out for s in mine}, runs.ran, runs.reused, started,
                          shard)


def merge_ablation(out: str | Path, shards: list[str | Path]) -> AblationResult:
    """Join the folders of an ablation's shares (``run_ablation(..., shard=I/N)`` for every I of one N, all run
    to the end) into one table in ``out``; refused (``InputError``, naming the folder) when a folder is not a
    share of the same ablation, a share is missing or twice, or a run in one is not finished."""
    started = time.perf_counter()
    if not shards:
        raise InputError("--merge needs the folders of the ablation's shares")
    prints = []
    for folder in map(Path, shards):
        fingerprint = read_json(folder / MARKER)
        if not isinstance(fingerprint, dict) or "config" not in fingerprint:
            raise InputError(f"{folder} is not an ablation's folder (no readable {MARKER})")
        prints.append((folder, fingerprint))
    first_folder, first = prints[0]
    for folder, fingerprint in prints[1:]:
        if _settings_of(fingerprint) != _settings_of(first):
            raise InputError(f"{folder} and {first_folder} are shares of ablations with different settings")
    count = _share_of(first).count
    held = {}
    for folder, fingerprint in prints:
        shard = _share_of(fingerprint)
        if shard.count != count:
            raise InputError(f"{folder} holds share {shard} and {first_folder} one of {count}: not one split")
        if shard.index in held:
            raise InputError(f"{folder} and {held[shard.index]} both hold share {shard}")
        held[shard.index] = folder
    missing = [f"{i}/{count}" for i in range(count) if i not in held]
    if missing:
        raise InputError(f"--merge lacks the share(s) {', '.join(missing)} of {count}")
    cfg = AblationConfig(**{**first["config"], "colmap_presets": tuple(first["config"]["colmap_presets"]),
                            "colmap_config": ColmapConfig(**first["config"]["colmap_config"])})
    scenes = first["scenes"]
    where = {s["id"]: held[s["index"] % count] for s in scenes}
    records = []
    for scene, strategy, _ in _plan(cfg, scenes):
        path = where[scene["id"]] / "runs" / scene["id"] / strategy / "result.json"
        record = read_json(path)
        if record is None:
            raise InputError(f"{where[scene['id']]}: the {strategy} run on {scene['id']} is not finished "
                             f"(no {path.relative_to(where[scene['id']])}); run that share to its end first")
        records.append(record)
    out = Path(out)
    claim_folder(out, MARKER, {**first, "shard": None, "merged": count}, what="an ablation",
                 remedy="choose a new or empty --out folder for the merged table")
    return _write_results(out, cfg, scenes, _judged(records), where, 0, len(records), started)


def _share_of(fingerprint: dict) -> Shard:
    """The share a folder's fingerprint records (a whole ablation's records none: 0/1)."""
    return parse_shard(fingerprint.get("shard", "0/1"), environ={})


def _settings_of(fingerprint: dict) -> dict:
    """A fingerprint without its share: what the shares of one ablation have in common."""
    return {k: v for k, v in fingerprint.items() if k != "shard"}


def _judged(records: list[dict]) -> list[dict]:
    """The records, two-view runs judged again: the definition lives here, whatever an older result.json said."""
    for r in records:
        if r["kind"] == "two-view":
            r["success"], r["why_not"] = judge(r)
    return records


def _plan(cfg: AblationConfig, scenes: list[dict]):
    """(scene, run name, camera preset) of every run, in order: the strategies on each scene, then COLMAP on the
    first ``colmap_scenes`` scenes of the list at each of its presets."""
    for scene in scenes:
        for strategy in STRATEGIES:
            yield scene, strategy, cfg.degrade
    for scene in (s for s in scenes if cfg.colmap and s["index"] < cfg.colmap_scenes):
        for preset in cfg.colmap_presets:
            yield scene, f"colmap-{preset}", preset


def _check_scenes(cfg: AblationConfig, scenes: list[dict]) -> None:
    """Every scene's settings, at every camera preset it is rendered with, are checked before anything is."""
    from ...synth.config import resolve

    for scene in scenes:
        for preset in {cfg.degrade, *(cfg.colmap_presets if cfg.colmap else ())}:
            resolve(scene_config(cfg, scene, preset))


def _fingerprint(cfg: AblationConfig, scenes: list[dict], shard: Shard) -> dict:
    """What decides the folder's results: the format, the settings, the whole scene list and the share of it (a
    whole ablation's folder records no share)."""
    share = {} if shard == Shard() else {"shard": str(shard)}
    return json.loads(json.dumps(atomic.plain({"format_version": FORMAT_VERSION, "config": asdict(cfg),
                                               "scenes": scenes, **share})))


class _Runs:
    """The ablation's datasets and runs in order, under one progress bar; what is found complete is reused."""

    def __init__(self, out: Path, cfg: AblationConfig, scenes: list[dict], progress: Progress | None):
        self.out, self.cfg, self.scenes, self.progress = out, cfg, scenes, progress
        self.plan = list(_plan(cfg, scenes))
        self.total = len(self.plan) + len({(s["id"], preset) for s, _, preset in self.plan})
        self.done = self.ran = self.reused = 0

    def records(self) -> list[dict]:
        """Every run's ``result.json`` in ``_plan``'s order, each scene generated at a preset before its first run."""
        cfg, out = self.cfg, self.out
        notify(self.progress, "ablation", 0, self.total)
        records, datasets = [], {}
        for scene, strategy, preset in self.plan:
            if (scene["id"], preset) not in datasets:
                datasets[scene["id"], preset] = self.dataset(scene, preset)
            dataset = datasets[scene["id"], preset]
            folder = out / "runs" / scene["id"] / strategy
            if strategy.startswith("colmap-"):
                make = lambda: _colmap_run(dataset, folder, scene, preset, cfg, self.inner)  # noqa: E731
            else:
                make = lambda: _two_view_run(dataset, folder, scene, strategy, cfg, self.inner)  # noqa: E731
            records.append(self.task(folder, make, dataset, scene, strategy))
        return records

    def inner(self, stage, done, count):
        """The runs' progress callback: one bar for the whole ablation that keeps the callback's power to cancel."""
        return self.progress("ablation", self.done, self.total) if self.progress is not None else None

    def _step(self) -> None:
        self.done += 1
        notify(self.progress, "ablation", self.done, self.total)

    def dataset(self, scene: dict, preset: str) -> Path | str:
        """The scene's dataset at camera preset ``preset``, generated (and its time recorded) unless complete, or
        why it could not be (an expected failure or Blender's: the runs on it count as failed, the ablation goes
        on; a cancel or a bug stops it)."""
        from ...synth.dataset import generate

        out, cfg = self.out, self.cfg
        path = out / "scenes" / (scene["id"] if preset == cfg.degrade else f"{scene['id']}-{preset}")
        try:
            if not (path / "transforms.json").is_file():
                clock = time.perf_counter()
                generate(scene_config(cfg, scene, preset), path, progress=self.inner)
                atomic.write_json(out / "runs" / scene["id"] / f"generate-{preset}.json",
                                  {"dataset": str(path), "time_s": time.perf_counter() - clock})
            else:
                generate(scene_config(cfg, scene, preset), path)  # only checks it is the same, complete dataset
        except Cancelled:
            raise
        except (CipherError, OSError, RuntimeError) as e:     # RuntimeError: what Blender raises when it fails
            path = f"the scene could not be generated: {type(e).__name__}: {e}"
        self._step()
        return path

    def task(self, folder: Path, make, dataset: Path | str, scene: dict, strategy: str) -> dict:
        """``folder / result.json``: read when complete (missing or torn by a crash: ``make()`` it again); a run
        on a scene that could not be generated (``dataset`` says why) is a failure that is not saved, so that a
        later call tries the scene again."""
        if isinstance(dataset, str):
            self._step()
            return _not_generated(scene, strategy, dataset)
        path = folder / "result.json"
        record = read_json(path)
        if record is None:
            record = make()
            atomic.write_json(path, record)
            self.ran += 1
        else:
            self.reused += 1
        self._step()
        return record


def _two_view_run(dataset: Path, folder: Path, scene: dict, strategy: str, cfg: AblationConfig,
                  progress: Progress | None) -> dict:
    from ...cipher_addon.core.run.config import RunConfig
    from ...cipher_addon.core.run.job import run as run_pipeline

    run_cfg = RunConfig(selection=SelectionConfig(method=strategy, seed=scene["seed"]),
                        reconstruction=replace(ReconstructConfig(), refine_steps=cfg.refine_steps),
                        semantics=False, attempts=1)                  # the ablation measures pair selection
    record = {"scene": scene["id"], "strategy": strategy, "kind": "two-view", "completed": False,
              "failure": None, "pair": None, "metrics": None}
    (folder / "selection.json").unlink(missing_ok=True)  # left by an interrupted attempt: not this run's pair
    clock = time.perf_counter()
    try:
        result = run_pipeline(dataset, folder, run_cfg, overwrite=True, progress=progress)
        record.update(completed=True, pair=list(result.pair), metrics=result.metrics.to_json())
    except Cancelled:
        raise
    except CipherError as e:           # a refused selection, a failed reconstruction, unreadable input: a failure
        record["failure"] = f"{type(e).__name__}: {e}"
        selection = read_json(folder / "selection.json") or {}   # the pair, when the selection got that far
        pair = selection.get("pair") or next((t["pair"] for t in selection.get("tried", [])), None)
        if pair:
            record["pair"] = list(pair)
    record["time_s"] = time.perf_counter() - clock
    record["success"], record["why_not"] = judge(record)
    return record


def _not_generated(scene: dict, strategy: str, why: str) -> dict:
    """The record of a run on a scene that could not be generated: failed, with the reason."""
    colmap = strategy.startswith("colmap-")
    record = {"scene": scene["id"], "strategy": strategy, "kind": "colmap" if colmap else "two-view",
              "completed": False, "failure": why, "pair": None, "metrics": None, "time_s": 0.0}
    if colmap:
        record.update(preset=strategy[len("colmap-"):], success=False, colmap_time_s=0.0,
                      colmap={"registered": 0, "total_frames": 0, "registered_fraction": 0.0, "ate_fraction": None,
                              "time_s": 0.0})
    else:
        record["success"], record["why_not"] = judge(record)
    return record


def _colmap_run(dataset: Path, folder: Path, scene: dict, preset: str, cfg: AblationConfig,
                progress: Progress | None) -> dict:
    clock = time.perf_counter()
    r = run_colmap(dataset, folder, cfg.colmap_config, progress)
    return {"scene": scene["id"], "strategy": f"colmap-{preset}", "kind": "colmap", "preset": preset,
            "completed": r.model, "failure": None if r.success else r.reason, "colmap": r.to_dict(),
            "success": r.success, "time_s": time.perf_counter() - clock, "colmap_time_s": r.time_s}


def _write_results(out: Path, cfg: AblationConfig, scenes: list[dict], records: list[dict], where: dict[str, Path],
                   ran: int, reused: int, started: float, shard: Shard = Shard()) -> AblationResult:
    """Aggregate the records, test the claim, write ``table.md``, ``table.csv``, ``plot.png`` and
    ``summary.json`` into ``out``; ``where``: each scene's ablation folder (its generation times)."""
    rows, common = aggregate(records, scenes)
    claim = check_claim(rows, len(scenes), common)
    timings = _timings(records, where, scenes, time.perf_counter() - started)
    note = lpips_note(records)
    md = table_markdown(rows, claim, records, scenes, cfg, common, timings, note, shard)
    paths = (atomic.write_bytes(out / "table.md", md.encode()),
             atomic.write_bytes(out / "table.csv", table_csv(rows).encode()),
             atomic.write_png(out / "plot.png", plot(rows)))
    atomic.write_json(out / "summary.json", {
        "config": asdict(cfg), "scenes": scenes, "success_definition": SUCCESS_DEFINITION,
        "colmap_success_definition": COLMAP_SUCCESS_DEFINITION, "failure_counting": FAILURE_COUNTING,
        "rows": rows, "common_scenes": common, "claim": claim, "timings": timings, "lpips": note,
        "shard": str(shard)})
    return AblationResult(out, cfg, scenes, rows, claim, records, *paths, ran=ran, reused=reused,
                          time_s=time.perf_counter() - started, timings=timings, lpips_note=note, shard=shard)


def _timings(records: list[dict], where: dict[str, Path], scenes: list[dict], wall: float) -> dict:
    """Seconds: this call, the scenes' generation (as recorded when they were made), the runs per strategy."""
    per = {}
    for r in records:
        per.setdefault(r["strategy"], []).append(r.get("time_s") or 0.0)
    gen = []
    for scene in scenes:
        for f in sorted((where[scene["id"]] / "runs" / scene["id"]).glob("generate-*.json")):
            rec = read_json(f)
            if rec:
                gen.append(rec["time_s"])
    colmap = {f"{r['scene']}/{r['preset']}": r["colmap"]["time_s"] for r in records if r["kind"] == "colmap"}
    return {"this_call_s": wall, "generation_s_total": float(sum(gen)), "generation_s_mean": mean(gen),
            "runs_s_total": float(sum(sum(v) for v in per.values())),
            "per_strategy_s": {k: {"mean": mean(v), "max": max(v), "total": float(sum(v))} for k, v in per.items()},
            "colmap_s": colmap}
