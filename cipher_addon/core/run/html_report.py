"""``report.html`` of a run: one self-contained page (images embedded as data URIs, no script, nothing fetched)."""
from __future__ import annotations

import base64
import html
import json
from pathlib import Path

from ..base import atomic
from ..evaluation.summary import format_value

STYLE = """body{font-family:sans-serif;max-width:1100px;margin:2em auto;color:#222}
img{max-width:100%;image-rendering:pixelated}table{border-collapse:collapse;margin:.5em 0}
td,th{border:1px solid #ccc;padding:.25em .6em;text-align:right}th{background:#eee}td:first-child{text-align:left}
.note{color:#666}.warn{color:#a40;font-weight:bold}pre{background:#f6f6f6;padding:.6em;overflow-x:auto;font-size:85%}"""

SECTIONS = (
    ("Pose", ("rotation_error_deg", "translation_error_deg", "camera_b_position_error_m")),
    ("Depth of the two frames", ("depth_abs_rel", "depth_rmse", "depth_delta_1_25", "depth_verified_fraction",
                                 "depth_abs_rel_all", "depth_rmse_all")),
    ("Geometry against the true surface", ("accuracy", "completeness", "chamfer", "precision", "recall", "fscore",
                                          "fscore_threshold_m", "count_pred", "count_true")),
    ("Novel views (mean over the held-out frames)", ("psnr", "ssim", "lpips", "psnr_covered", "coverage")),
)


def image_tag(path: Path, width: int | None = None) -> str:
    """An <img> tag holding the PNG at ``path`` inline (base64; the report stays one offline file), ``width`` px."""
    data = base64.b64encode(path.read_bytes()).decode()
    size = f' width="{width}"' if width else ""
    return f'<img src="data:image/png;base64,{data}"{size} alt="{html.escape(path.name)}">'


def _preview(path: Path) -> str:
    if not path.is_file():
        return "<p class=note>No preview: it is rendered with torch, which is not installed.</p>"
    return ("<p class=note>Top: frame A, frame B, a render halfway between them. Bottom: their depth maps "
            "(unverified pixels completed from the fitted pipe included).</p>" + image_tag(path))


def _value(v) -> str:
    """A table cell: ``format_value`` without thousands separators, escaped."""
    return html.escape(format_value(v, thousands=False))


def html_table(rows, header=("metric", "value")) -> str:
    """An HTML table of ``rows`` (sequences of cells, numbers formatted, text escaped) under ``header``."""
    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{_value(c)}</td>" for c in row) + "</tr>" for row in rows)
    return f"<table><tr>{head}</tr>{body}</table>"


def _defects_section(out: Path, sem) -> str:
    """Semantics and defects (``run.semantic_step.SemanticsResult``): the label overlays, a table of the defects
    with crops, and their scores when the run had ground truth; '' when the run had no semantic step."""
    if sem is None or sem.source is None:
        return ""
    found = sem.defects
    units = found[0]["units"] if found else None
    parts = [f"<h2>Semantics and defects</h2><p class=note>Segmented by {html.escape(sem.source)};"
             " the most likely class of each pixel over frames A and B. Defects: clusters of Gaussians of a defect "
             "class; distance along the culvert axis from camera A, clock position looking along the direction of "
             "travel (12 = camera A's up)" + (", in metres (scale from the alignment to the true cameras)"
                                               if units == "m" else ", in baselines (the scale is unknown)")
             + ".</p>"]
    overlays = [out / "semantics" / f"labels_{t}.png" for t in "ab"]
    parts.append(" ".join(image_tag(p, 480) for p in overlays if p.is_file()))
    rows = []
    for d in found:
        crop = out / d["crop"] if d.get("crop") else None
        rows.append("<tr>" + "".join(f"<td>{c}</td>" for c in (
            html.escape(d["type"]), _value(d["distance_along_axis"]), _value(d["clock_hours"]),
            _value(d["extent_along_axis"]), _value(d["extent_around"]), _value(d["confidence"]),
            _value(d["gaussians"]), {True: "yes", False: "no"}.get(d.get("matches_truth"), "n/a"),
            image_tag(crop) if crop is not None and crop.is_file() else "")) + "</tr>")
    head = "".join(f"<th>{h}</th>" for h in ("type", "distance along axis", "clock (h)", "extent along",
                                              "extent around", "confidence", "Gaussians", "matches truth", "crop"))
    parts.append(f"<table><tr>{head}</tr>{''.join(rows)}</table>" if rows else "<p>No defect found.</p>")
    scores = sem.defect_scores
    if scores:
        parts.append("<h3>Against the truth</h3><p class=note>" + html.escape(
            f"Match: same type within {scores['tolerances']['axis_m']} m along the axis and "
            f"{scores['tolerances']['clock_h']} h of the true defect's extent; recall over the "
            f"{scores['recall_counts']}.") + "</p>" + html_table(
            [(k, v["found"], v["true"], v["precision"], v["recall"]) for k, v in scores.items()
             if isinstance(v, dict) and "found" in v], ("type", "found", "true (visible)", "precision", "recall")))
    measured = [(k, v) for k, v in (("defect_precision", sem.defect_precision), ("defect_recall", sem.defect_recall),
                                    ("label_accuracy_3d", sem.label_accuracy_3d), ("miou_2d", sem.miou_2d))
                if v is not None]
    if measured:
        parts.append(html_table(measured))
    return "".join(parts)


def write_report(out: Path, metrics, selection, rec, cfg, evaluation) -> Path:
    """Write ``out/report.html`` from a run's files and results (``run.job.RunMetrics``, ``Selection``,
    ``Reconstruction``, ``RunConfig``, ``Evaluation`` or None) -> its path."""
    a, b = selection.pair
    info = rec.info
    parts = [f"<h1>CIPHER run</h1><p>Input <code>{html.escape(metrics.input)}</code>: frames {a} and {b} "
             f"chosen by <b>{html.escape(selection.method)}</b>"
             + (f", score {selection.score:.3f}" if selection.score is not None else "") + ".</p>"
             + f"<p>{html.escape(selection.interlace.describe())}.</p>"
             + "".join(f"<p class=warn>Tried first, better ranked: frames {t['pair'][0]} and {t['pair'][1]}, which "
                       f"did not reconstruct: {html.escape(t['reason'])}</p>" for t in metrics.tried_first)]
    frames = sorted((out / "frames").glob("*.png"))
    parts.append("<h2>The chosen frames</h2>" + " ".join(image_tag(p, 480) for p in frames))
    parts.append("<h2>Selection scores</h2><p class=note>Row: first frame, column: second frame; colour: score, "
                 "grey: measured but rejected; the ring marks the choice.</p>" + image_tag(out / "score_plot.png"))
    parts.append("<h2>Reconstruction</h2><p>" + f"{len(rec.gaussians)} Gaussians; prior: {info.prior}; "
                 f"intrinsics {rec.intrinsics_source} (f = {rec.K[0, 0]:.1f} px); verified depth on "
                 + ", ".join(f"{v:.0%}" for v in info.verified_fraction) + " of the two frames. "
                 f"Pose uncertainty (RMS over resampled matches): rotation {info.pose_rms_rotation_deg:.2f}, "
                 f"direction of travel {info.pose_rms_direction_deg:.2f} degrees.</p>"
                 + "".join(f"<p class=warn>Warning: {html.escape(w)}</p>" for w in info.warnings)
                 + _preview(out / "reconstruction" / "preview.png"))
    if metrics.not_measured():
        parts.append("<h2>Not measured</h2><ul>" + "".join(
            f"<li><b>{html.escape(k)}</b>: {html.escape(str(v))}</li>" for k, v in metrics.not_measured().items())
            + "</ul>")
    if evaluation is not None:
        table = evaluation.metrics
        parts.append(f"<h2>Metrics against the ground truth</h2><p class=note>After aligning the two cameras "
                     f"to the true ones (scale {evaluation.sim3.scale:.4g} m per reconstruction unit). Depth "
                     "metrics on verified pixels; the <code>_all</code> rows include the completed ones.</p>")
        for title, keys in SECTIONS:
            parts.append(f"<h3>{title}</h3>" + html_table([(k, table.get(k)) for k in keys if k in table]))
        if table.get("lpips_note"):
            parts.append(f"<p class=note>LPIPS: {html.escape(table['lpips_note'])}</p>")
        if table.get("per_label"):
            rows = [(name, v["accuracy"], v["completeness"], v["fscore"], v["count_pred"], v["count_true"])
                    for name, v in table["per_label"].items()]
            parts.append("<h3>Per label</h3>" + html_table(rows, ("label", "accuracy", "completeness", "fscore",
                                                              "Gaussians", "true points")))
        views = table.get("novel_views", [])
        if views:
            parts.append("<h3>Held-out frames</h3>" + html_table(
                [(v["frame"], "between" if v["between"] else "outside", v["psnr"], v["ssim"], v["coverage"])
                 for v in views], ("frame", "where", "PSNR dB", "SSIM", "covered")))
            pictures = [(v["frame"], out / "evaluation" / f"view_{v['frame']:05d}.png") for v in views]
            parts.append("<p class=note>Render | truth | absolute error x4.</p>" + "".join(
                f"<p>frame {i}<br>{image_tag(p)}</p>" for i, p in pictures if p.is_file()))
    parts.append(_defects_section(out, metrics.semantics))
    timings = metrics.timings_s
    steps = timings.get("reconstruction_steps", {})
    parts.append("<h2>Timings</h2>" + html_table(
        [(k, v) for k, v in timings.items() if k != "reconstruction_steps"]
        + [(f"reconstruction: {k}", v) for k, v in steps.items()], ("step", "seconds")))
    parts.append("<h2>Settings</h2><pre>" + html.escape(json.dumps(atomic.plain(cfg.to_json()), indent=1))
                 + "</pre>")
    page = f"<!doctype html><html><head><meta charset=utf-8><title>CIPHER run</title><style>{STYLE}</style>" \
           f"</head><body>{''.join(parts)}</body></html>\n"
    return atomic.write_bytes(out / "report.html", page.encode())
