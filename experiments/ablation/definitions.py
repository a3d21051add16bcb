"""What the ablation compares and what counts as a success: the two-view success definition (``judge``), how
failures are counted, and the metrics of the tables."""
from __future__ import annotations

import math

SUCCESS_MAX_ROTATION_DEG = 2.0
SUCCESS_MAX_TRANSLATION_DEG = 10.0
SUCCESS_MAX_DEPTH_ABS_REL = 0.10
SUCCESS_DEFINITION = (
    f"Two-view success: the run completes (a pair is selected, reconstructed and evaluated: the run raises no "
    f"expected failure, such as a refused selection or a pair that does not reconstruct) and, measured against "
    f"the truth, the relative rotation error "
    f"is < {SUCCESS_MAX_ROTATION_DEG:g} deg, the translation-direction error is < "
    f"{SUCCESS_MAX_TRANSLATION_DEG:g} deg and the depth AbsRel of the verified pixels of both input views is < "
    f"{SUCCESS_MAX_DEPTH_ABS_REL:.0%} (a run without verified depth pixels fails).")
FAILURE_COUNTING = (
    "Success rate = successful runs / scenes; a run that raised (no pair, no reconstruction, a scene that could "
    "not be generated) counts as a failure. "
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
