"""The model card (markdown) of a training record (``training.json``): what the network is, how it was trained,
its held-out scores in 2D and 3D, and its limitations."""
from __future__ import annotations

from ...cipher_addon.core.base.labels import CLASS_NAMES
from .real_boxes import MATCHING, MIN_SHARE
from .scenes import CRAWLER_FPS, SEED_BASE
from .scoring import MIN_INSTANCE_PX

LIMITATIONS = ["## Limitations", "",
               "- Trained on generated culverts only. On real footage the only measure is the share of boxes found "
               "on 8 real stills (`real_boxes.py`, above where the stills were present): boxes, not pixel labels, "
               "and few of them.",
               "- Workbench frames have flat, label-coloured albedo; a quarter of the training scenes are path "
               "traced, and the Cycles column measures what remains of the gap between the engines.",
               "- The held-out scenes' joints are the generator's 3 cm grooves: 1-3 pixels near the camera at 256x144, "
               "less than a pixel (and a dotted line in the truth) further away, which bounds their IoU.",
               "- Deformation has no colour of its own; the network sees it only through shading.", ""]


def model_card(record: dict) -> str:
    """The model card (markdown) of a training record (``training.json``)."""
    return "\n".join([*_training_lines(record), "", *_heldout_lines(record), *_real_boxes_lines(record),
                      *_defects_3d_lines(record), "", *LIMITATIONS])


def _f(v, digits=3) -> str:
    return "n/a" if v is None else f"{v:.{digits}f}"


def _calibration_lines(calibration: dict | None, cfg: dict) -> list[str]:
    if not calibration:
        return ["- No logit calibration" + (" of its own (the offsets of the weights it started from are in their "
                                            "head's bias, and were trained on)." if cfg.get("init") else ".")]
    runs = cfg.get("val_crawler_scenes", 0)
    return [f"- Calibration: per-class offsets added to the logits (folded into the head's bias), chosen by "
            f"coordinate ascent on the mIoU of {cfg['val_scenes']} validation scenes x {cfg['val_frames']} frames of "
            f"the training recipe (seeds {SEED_BASE['val']}+, one in four Cycles"
            + (f"; and {runs} CCTV crawler runs of the crawler recipe, seeds {SEED_BASE['crawler_val']}+, "
               f"{cfg['crawler_frames']} frames each" if runs else "") + "; not the held-out scenes): "
            + ", ".join(f"{n} {o:+.2f}" for n, o in zip(CLASS_NAMES, calibration["offsets"]))
            + f"; validation mIoU {calibration['val_miou_before']:.3f} before, {calibration['val_miou_after']:.3f} "
              "after."]


_APPEARANCE = ("; and, for real footage, in {share:.0%} of the samples the appearance randomised widely: zoom 1-2x in half the samples, in four "
               "in five the wall tinted as a real pipe (orange clay, brown, grey, blue-grey, green liner, cream; "
               "x 0.67-1.5) and each other surface class its own brightness (x 0.4-3) and tint, an off-centre lamp "
               "(hotspot up to 2.5x) in half, exposure up to 1.8x clipped, chroma blur (sigma 1-3 px) and JPEG "
               "(quality 15-70) each in half.")


def _crawler_lines(cfg: dict) -> list[str]:
    """The crawler runs of the training set (none without them)."""
    n = cfg.get("crawler_scenes", 0)
    if not n:
        return []
    return [f"- And {n} CCTV crawler runs (seeds {SEED_BASE['crawler']}-{SEED_BASE['crawler'] + n - 1}, "
            f"{cfg['crawler_frames']} frames of each, evenly spaced): the `inspection` path (drives, stops at "
            "joints and defects with the head turned toward them, reverses) over 2-3.5 m, filmed at "
            f"{CRAWLER_FPS:g} fps with the `cctv` camera (4:3 head stretched to 16:9, AGC pumping, chroma bleed, "
            "600 kbit/s, burnt-in OSD, its pixels ignored by the loss; progressive, 28 ms exposure), Workbench, "
            "circular / box alternating, joints 3-10 cm wide, 2-6 debris rocks, 0-2 poles, 0-3 corrosion patches."]


def _joint_lines(cfg: dict) -> list[str]:
    """The wide-joint scenes of the training set (none without them)."""
    n = cfg.get("joint_scenes", 0)
    if not n:
        return []
    return [f"- And {n} scenes of the same recipe with wide, varied joints (seeds {SEED_BASE['joints']}-"
            f"{SEED_BASE['joints'] + n - 1}, {cfg['frames']} frames each, one in four Cycles): joints 5-15 cm wide, "
            "0.5-3 cm deep, 1-2.5 m apart (the generator's default: 3 cm grooves), as real joints are."]


def _real_boxes_lines(record: dict) -> list[str]:
    """The share of the real stills' boxes found (none without the stills)."""
    r = record["metrics"].get("real_boxes")
    if not r:
        return []
    rows = [f"| {k} ({' or '.join(MATCHING[k])}) | {r[k]['found']} of {r[k]['boxes']} | {_f(r[k]['share'], 2)} |"
            for k in MATCHING]
    return ["", "## Real footage: boxes on 8 sewer stills", "",
            "The 8 real CCTV stills (352x288) with boxes in `../shared/data/real/sewer_stills/` (Co-UDlabs "
            "sewer_defects, `coudlabs/data/coudlab_example`; see its LICENSE), segmented at their own size: a box "
            f"counts as found when at least {MIN_SHARE:.0%} of its pixels carry a matching class "
            "(`experiments/segmenter_training/real_boxes.py`). A test set only: nothing in the recipe was chosen "
            "on these boxes.", "", "| box class | found | share |", "|---|---|---|", *rows]


def _training_lines(record: dict) -> list[str]:
    """The title, the training data and the settings."""
    cfg, t = record["config"], record["timings_s"]
    lines = ["# CIPHER segmenter: model card", "",
             f"A compact U-Net (plain torch, {record['parameters']:,} parameters, widths "
             "16-32-48-64-96, 8 features per pixel, 9 classes) trained from scratch on generated culverts by "
             "`cipher train-segmenter`. Classes: " + ", ".join(f"{i} {n}" for i, n in enumerate(CLASS_NAMES)) + ".",
             "", "## Training data", "",
             f"- {cfg['scenes']} scenes x {cfg['frames']} frames = {record['training_frames']} frames at "
             f"{cfg['resolution']}, seeds {SEED_BASE['train']}-{SEED_BASE['train'] + cfg['scenes'] - 1}; three "
             "scenes in four rendered by Workbench (fast mode: flat albedo per label with procedural stains, direct "
             "lamp light), one in four (k % 8 in 1, 6) path traced by Cycles with the generator's default settings; "
             "realistic camera preset (noise, vignetting, motion blur, particles), pinhole images.",
             "- Recipe per scene (`scene_overrides` in `experiments/segmenter_training/scenes.py`): circular / box "
             "alternating, dolly / pan / tilt cycling, 2-4 corrosion patches and 1-3 poles (none in one scene of "
             "eight each), 0-2 dents, 0-3 debris, start 1-12 m, lamp 25-80 W, uneven light in half, 0-2 hanging "
             "lights, open ends in a fifth; frames 1/3 s apart with the realistic 50 ms exposure.",
             *_joint_lines(cfg),
             *_crawler_lines(cfg),
             "", "## Settings", "",
             f"- {cfg['epochs']} epochs, batch {cfg['batch']}, AdamW (lr {cfg['lr']}, weight decay "
             f"{cfg['weight_decay']}) with a one-cycle schedule, seed {cfg['seed']}; crops of "
             f"{cfg['crop_width'] or 'all'} columns at full height; augmentations: horizontal flip, gamma 0.7-1.4, "
             "brightness 0.6-1.5, per-channel gain 0.92-1.08, Gaussian noise up to 0.03, blur in a fifth"
             + (_APPEARANCE.format(share=float(cfg["appearance"])) if cfg.get("appearance") else ".")
             + (f" In {cfg['joint_tone']:.0%} of the samples the joints' pixels get a brightness of their own "
                "(x 0.4-2.5, tinted by up to 10 %): the darker or lighter band of a real joint."
                if cfg.get("joint_tone") else "")
             + (f" In {cfg['debris_tone']:.0%} the debris' pixels get a brightness (x 0.4-3) and tint (+-25 % per "
                "channel) of their own: real obstacles are white stones and yellow-orange lumps."
                if cfg.get("debris_tone") else "")
             + (f" Initialised from `{cfg['init']}` (weights trained before, by the recipe they record), not at "
                "random." if cfg.get("init") else ""),
             f"- Loss: cross-entropy with class weights (pixel frequency to the power -{cfg['weight_power']}, "
             "normalised, clipped to [0.05, 30]): " + ", ".join(
                 f"{n} {w:.2f}" for n, w in zip(CLASS_NAMES, record["class_weights"])) +
             f"; plus {cfg['jaccard']} x a soft-Jaccard loss (1 - mean soft IoU over the classes in the batch), "
             "which optimises what the scores measure.",
             *_calibration_lines(record.get("calibration"), cfg),
             f"- Timings: generating the training scenes {t.get('generate_train_s', 0):.0f} s, training "
             f"{t.get('train_s', 0):.0f} s ({t.get('epochs_timed', 0)} epochs), calibration "
             f"{t.get('calibrate_s', 0):.0f} s; the latest evaluation: 2D "
             f"{t.get('evaluate_2d_s', 0):.0f} s, 3D {t.get('evaluate_3d_s', 0):.0f} s (held-out scenes generated "
             "before are reused); on "
             f"{record['software']['machine']} ({record['software']['threads']} torch thread(s), a 2-core CPU shared "
             f"with other jobs), torch {record['software']['torch']}; evaluated {record.get('evaluated', '')}.",
             "- Loss per epoch: " + ", ".join(f"{e['loss']:.3f}" for e in record["log"]) + "."]
    if record.get("stopped_early"):
        lines.append(f"- **Training {record['stopped_early']}.**")
    return lines


def _heldout_lines(record: dict) -> list[str]:
    """The 2D scores on the held-out splits and a sample of the training frames."""
    cfg, m = record["config"], record["metrics"]
    lines = ["## Held-out scores", "",
             "IoU = TP / (TP + FP + FN) over every pixel of every held-out frame (one confusion matrix). **mIoU**: "
             "the mean over the classes present in the held-out truth, except deformation; deformation is "
             "geometry without colour (a dent keeps the wall's albedo and shows only through shading), so its IoU "
             "is given on its own and **mIoU (all)** includes it. 2D instance recall: a true defect with at least "
             f"{MIN_INSTANCE_PX} pixels in a frame is found when a third of its pixels get its class.", ""]
    sets = [("Workbench, held-out seeds", m.get("heldout_workbench"),
             f"{cfg['heldout_scenes']} scenes x {cfg['heldout_frames']} frames, seeds {SEED_BASE['heldout']}+"),
            ("Cycles, held-out seeds", m.get("heldout_cycles"),
             f"{cfg['cycles_scenes']} scenes x {cfg['cycles_frames']} frames, seeds {SEED_BASE['cycles']}+ "
             "(path traced: the render-engine gap)"),
            ("Training frames (a sample)", m.get("training_frames"), "for comparison")]
    header = "| class | " + " | ".join(name for name, s, _ in sets if s) + " |"
    lines += [header, "|---" * (1 + sum(1 for _, s, _ in sets if s)) + "|"]
    for c in CLASS_NAMES:
        cells = []
        for _, s, _ in sets:
            if s:
                cells.append(_f(s["per_class_iou"][c]) + ("" if c in s["present"] else " (absent)"))
        lines.append(f"| {c} | " + " | ".join(cells) + " |")
    for key, title in (("miou", "**mIoU**"), ("miou_all", "mIoU (all)"), ("pixel_accuracy", "pixel accuracy")):
        lines.append(f"| {title} | " + " | ".join(_f(s[key]) for _, s, _ in sets if s) + " |")
    lines += [""] + [f"- {name}: {desc}." for name, s, desc in sets if s]
    wb = m.get("heldout_workbench")
    if wb:
        lines += ["", "Per held-out scene (Workbench) mIoU: " + ", ".join(
            f"{r['scene']} {_f(r['miou'])}" for r in wb["per_scene"]) + "."]
        lines += ["", f"Held-out scene 0 (seed {SEED_BASE['heldout']}, workbench, {cfg['heldout_frames']} frames at "
                      f"{cfg['resolution']}): mIoU {_f(wb['per_scene'][0]['miou'])} (the test "
                      "`tests/core/test_semantics.py` regenerates this scene and checks the shipped weights on it)."]
        if "instance_recall_2d" in wb:
            lines += ["", "2D defect instance recall (Workbench held-out): " + ", ".join(
                f"{k} {_f(v)} (of {wb['instances_2d'][k]})" for k, v in wb["instance_recall_2d"].items()) + "."]
    cy = m.get("heldout_cycles")
    if cy and "instance_recall_2d" in cy:
        lines += ["", "2D defect instance recall (Cycles held-out): " + ", ".join(
            f"{k} {_f(v)} (of {cy['instances_2d'][k]})" for k, v in cy["instance_recall_2d"].items()) + "."]
    return lines


def _defects_3d_lines(record: dict) -> list[str]:
    """The 3D defect scores on the reconstructed held-out videos (none without them)."""
    cfg, d3 = record["config"], record["metrics"].get("defects_3d")
    if not d3:
        return []
    lines = ["", "## Defects in 3D (held-out reconstructions)", "",
             f"{cfg['defect_scenes']} scenes (seeds {SEED_BASE['defects3d']}+, dolly and tilt, 17 frames at the "
             "realistic preset's 10 fps); in each, the pair CIPHER's selection chooses ("
             + ", ".join(f"{r['scene']} {r['pair'][0]}-{r['pair'][1]}" for r in d3.get("per_scene", [])
                         if "pair" in r) +
             ") reconstructed (true intrinsics, no refinement), both frames "
             "segmented, fused, clustered (`semantics.defects`) and scored with `semantics.defect_scores` "
             "(same type within 0.3 m along the axis and 1 h of the true defect's extent; recall over the true "
             f"defects with at least {MIN_INSTANCE_PX} pixels in either frame). The clustering's two rules (a "
             "defect's mean probability at least 0.6; an unverified pole placed at its base) were chosen on "
             f"other scenes of the same recipe (seeds {SEED_BASE['defects3d'] + 100}-"
             f"{SEED_BASE['defects3d'] + 107}), not on these. Reconstructed: {d3.get('reconstructed', '?')} of "
             f"{d3.get('scenes', '?')} pairs" + "".join(f"; {r['scene']} failed: {r['error']}"
                                                       for r in d3.get("failed", [])) + ".", "",
             "| type | found | true (visible) | precision | recall |", "|---|---|---|---|---|"]
    for k, v in d3["per_type"].items():
        lines.append(f"| {k} | {v['found']} | {v['true_visible']} | {_f(v['precision'])} | {_f(v['recall'])} |")
    lines += ["", f"3D label accuracy (each Gaussian's fused label against the nearest true surface point's): "
                  f"{_f(d3['label_accuracy_3d'])}; median error of the matched defects: "
                  f"{_f(d3['axis_error_m_median'])} m along the axis, {_f(d3['clock_error_h_median'], 2)} h."]
    return lines
