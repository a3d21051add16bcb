"""The ablation's runs summed up: a row per strategy and COLMAP preset (counts, success rate, metric means in
three views, bootstrap confidence intervals), and why LPIPS is missing where it is."""
from __future__ import annotations

import math

import numpy as np

from .config import LABELS, STRATEGIES
from .definitions import METRICS


def mean(values) -> float | None:
    """The mean of the finite values that are not None; None when there are none."""
    vals = [float(v) for v in values if v is not None and math.isfinite(v)]
    return float(np.mean(vals)) if vals else None


BOOTSTRAP_RESAMPLES = 2000
CONFIDENCE = 0.95
BOOTSTRAP_DEFINITION = (
    f"Confidence intervals: {CONFIDENCE:.0%} percentile bootstrap over scenes ({BOOTSTRAP_RESAMPLES} resamples of "
    "the scenes with replacement, seed 0): the success rate's over all of the row's scenes, the mean PSNR's "
    "over its successful runs (resamples without one left out).")


def bootstrap_ci(scene_values: list[float | None], statistic=np.mean) -> tuple[float, float] | None:
    """The ``CONFIDENCE`` percentile bootstrap interval (low, high) of ``statistic`` over the finite values of
    ``scene_values`` (one per scene, None where a scene has none), resampling the scenes; None without values."""
    values = np.array([np.nan if v is None else float(v) for v in scene_values], dtype=float)
    if not np.isfinite(values).any():
        return None
    picks = np.random.default_rng(0).integers(0, len(values), size=(BOOTSTRAP_RESAMPLES, len(values)))
    stats = [statistic(row[np.isfinite(row)]) for row in values[picks] if np.isfinite(row).any()]
    tail = (1 - CONFIDENCE) / 2 * 100
    low, high = np.percentile(stats, [tail, 100 - tail])
    return float(low), float(high)


def aggregate(records: list[dict], scenes: list[dict]) -> tuple[list[dict], list[str]]:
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
                row[key + suffix] = mean((r.get("metrics") or {}).get(key) for r in chosen)
            row["n" + suffix] = len(chosen)
        row["registered_fraction"] = row["ate_fraction"] = None
        row["success_rate_ci"] = bootstrap_ci([1.0 if r.get("success") else 0.0 for r in runs])
        row["psnr_ci"] = bootstrap_ci([(r.get("metrics") or {}).get("psnr") if r.get("success") else None
                                       for r in runs])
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
            row["rotation_error_deg" + suffix] = mean(c["relative_rotation_error_deg"] for c in chosen)
            row["translation_error_deg" + suffix] = mean(c["relative_translation_error_deg"] for c in chosen)
            row["ate_fraction" + suffix] = mean(c["ate_fraction"] for c in chosen)
            row["n" + suffix] = len(chosen)
        row["registered_fraction"] = mean(r["colmap"]["registered_fraction"] for r in runs)
        row["colmap_time_s"] = mean(r["colmap"]["time_s"] for r in runs)
        row["n_common"] = None
        row["success_rate_ci"] = bootstrap_ci([1.0 if r.get("success") else 0.0 for r in runs])
        row["psnr_ci"] = None
        rows.append(row)
    return rows, common


def _counts(strategy, label, kind, runs, scenes) -> dict:
    successful = sum(1 for r in runs if r.get("success"))
    return {"strategy": strategy, "label": label, "kind": kind, "scenes": scenes,
            "completed": sum(1 for r in runs if r.get("completed")), "successful": successful,
            "success_rate": successful / scenes if scenes else None,
            "mean_time_s": mean(r.get("time_s") for r in runs)}


def lpips_note(records: list[dict]) -> str | None:
    """None when some run measured LPIPS, else why it is missing."""
    if any((r.get("metrics") or {}).get("lpips") is not None for r in records):
        return None
    for r in records:
        note = (r.get("metrics") or {}).get("lpips_note")
        if note:
            return note
    from ...cipher_addon.core.evaluation.lpips import lpips_available

    ok, why = lpips_available()
    return why or "no run measured it"
