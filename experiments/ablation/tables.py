"""The ablation's tables: ``table.md`` (Table 2's layout with the extra columns, the definitions, the claim, per
scene results, timings) and ``table.csv``."""
from __future__ import annotations

import csv
import io

from ..colmap_peer import SUCCESS_DEFINITION as COLMAP_SUCCESS_DEFINITION
from ...cipher_addon.core.base.shard import Shard
from .aggregate import BOOTSTRAP_DEFINITION
from .config import MATERIALS, SHAPES, TRAJECTORIES, AblationConfig
from .definitions import FAILURE_COUNTING, METRICS, SUCCESS_DEFINITION


def fmt(v, spec: str = ".4g", na: str = "n/a") -> str:
    """``v`` formatted by ``spec``; ``na`` for None."""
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
    w("| Selection Strategy | PSNR ↑ | PSNR 95% CI | SSIM ↑ | LPIPS ↓ | Success ↑ | Success 95% CI | "
      "Depth AbsRel ↓ | Rot. err (deg) ↓ | Transl. err (deg) ↓ | Registered | ATE / path ↓ | Time / run (s) |\n"
      "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n")
    for r, c in zip(rows, _metric_cells(rows, "", lpips_note)):
        success = f"{r['successful']}/{r['scenes']} ({fmt(r['success_rate'], '.2f')})"
        w(f"| {r['label']} | {c[0]} | {_interval(r.get('psnr_ci'), '.2f')} | {c[1]} | {c[2]} | {success} | "
          f"{_interval(r.get('success_rate_ci'), '.2f')} | {c[3]} | {c[4]} | {c[5]} | "
          f"{fmt(r.get('registered_fraction'), '.0%')} | {fmt(r.get('ate_fraction'), '.2%')} | "
          f"{fmt(r['mean_time_s'], '.1f')} |\n")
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
      f"row's runs (failures included), measured on a shared 2-core CPU. {BOOTSTRAP_DEFINITION}\n\n")
    return out.getvalue()


def _interval(ci: tuple[float, float] | None, spec: str) -> str:
    """A confidence interval as "low-high"; n/a without one."""
    return "n/a" if ci is None else f"{format(ci[0], spec)}-{format(ci[1], spec)}"


def table_markdown(rows, claim, records, scenes, cfg: AblationConfig, common, timings, lpips_note,
                   shard: Shard = Shard()) -> str:
    out = io.StringIO()
    w = out.write
    w("# Ablation of the pair selection (paper Table 2) and a COLMAP peer\n\n")
    if shard != Shard():
        w(f"**Share {shard} of the scenes only** (scene k with k % {shard.count} == {shard.index}); "
          "`cipher ablation --merge` joins the shares into the whole table.\n\n")
    w(f"{len(scenes)} generated scenes, {cfg.resolution}, {cfg.frames} frames, engine {cfg.engine}, camera "
      f"preset {cfg.degrade} (the video, undistorted onto the true pinhole camera), reconstruction refine steps "
      f"{cfg.refine_steps}, true intrinsics given. Scene k: {_recipe(cfg)}, seed {cfg.seed} + k.\n\n")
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
        w(f"- {line['part']}: **{verdict(line['holds'])}** — {line['text']}\n")
    w("\n## Per scene\n\n")
    strategies = [r["strategy"] for r in rows]
    w("| scene | shape | trajectory | material | seed | " + " | ".join(strategies) + " |\n|---|---|---|---|---:|"
      + "---|" * len(strategies) + "\n")
    cell = {(r["scene"], r["strategy"]): r for r in records}
    for s in scenes:
        w(f"| {s['id']} | {s['shape']} | {s['trajectory']} | {s.get('material') or 'from seed'} | {s['seed']} | "
          + " | ".join(_scene_cell(cell.get((s["id"], k))) for k in strategies) + " |\n")
    w("\n## Timings\n\n")
    w(f"- this call: {timings['this_call_s']:.1f} s (reused results cost nothing); scene generation "
      f"{timings['generation_s_total']:.1f} s in all ({fmt(timings['generation_s_mean'], '.1f')} s per "
      f"dataset); runs {timings['runs_s_total']:.1f} s in all\n")
    for k, v in timings["per_strategy_s"].items():
        w(f"- {k}: {fmt(v['mean'], '.1f')} s per run on average, at most {v['max']:.1f} s\n")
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


def _recipe(cfg: AblationConfig) -> str:
    """Scene k's recipe in words."""
    if cfg.paths == "inspection":
        return f"a crawler's run (inspection path) through a {'/'.join(SHAPES)}[k % 2] culvert of " \
               f"{'/'.join(MATERIALS)}[(k // 2) % 2]"
    return f"{'/'.join(SHAPES)}[k % 2] x {'/'.join(TRAJECTORIES)}[(k // 2) % 3]"


def verdict(holds: bool | None) -> str:
    """A claim line's ``holds`` in words."""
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
    text = f"{pair} {fmt(m.get('psnr'), '.1f')} dB"
    return f"ok {text}" if r["success"] else f"fail {text}: {'; '.join(r['why_not'])}"


CSV_KEYS = ("strategy", "label", "kind", "scenes", "completed", "successful", "success_rate", "mean_time_s",
            *(k for k, _, _ in METRICS), "n",
            *(k + "_common" for k, _, _ in METRICS), "n_common",
            *(k + "_completed" for k, _, _ in METRICS), "n_completed",
            "registered_fraction", "ate_fraction", "colmap_time_s",
            "success_rate_ci_low", "success_rate_ci_high", "psnr_ci_low", "psnr_ci_high")


def table_csv(rows: list[dict]) -> str:
    """One row per strategy and COLMAP preset; empty cells where a value does not apply or is missing."""
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=CSV_KEYS, extrasaction="ignore", lineterminator="\n")
    writer.writeheader()
    for r in rows:
        flat = dict(r)
        for key in ("success_rate_ci", "psnr_ci"):
            flat[key + "_low"], flat[key + "_high"] = r.get(key) or (None, None)
        writer.writerow({k: "" if flat.get(k) is None else flat.get(k) for k in CSV_KEYS})
    return buf.getvalue()
