"""The paper's claim tested part by part on the aggregated rows: "the informative pair beats every baseline on
every metric, and reconstructs every scene while the baselines succeed in fewer than half"."""
from __future__ import annotations

from .config import BASELINES, LABELS
from .definitions import METRICS, PAPER_METRICS
from .tables import fmt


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
                                  f"{fmt(r['registered_fraction'], '.0%')} of the frames on average"})
    return lines
