"""The whole job (``cipher run``): choose the pair, reconstruct it, measure it when ground truth exists, report.

Output folder:
- ``config.json``: the settings of the run (``run.config``: give it back with ``--config`` to repeat them);
- ``selection.json`` (the choice, parameters, every candidate) and ``score_plot.png``;
- ``frames/``: the two chosen frames as PNG. From a generated dataset's video the lens distortion is removed
  first, onto the dataset's pinhole camera (so the frames line up with the truth);
- ``reconstruction/``: the reconstruction folder of ``splats.folder`` (``reconstruction.json`` names the source
  frames);
- ``evaluation/``: per held-out frame, render | truth | error (datasets with ground truth only);
- ``metrics.json``: selection, reconstruction and (when measurable) the metrics of ``evaluate``, and
  ``unavailable``: what could not be measured and why;
- ``report.html``: all of it on one page that works offline (images embedded).
"""
from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ..base import atomic
from ..io.cameras import read_cameras, undistort, video_lens
from ..base.errors import InputError, OutputExistsError
from ..io.frames import open_source
from ..base.progress import Progress
from ..splats.folder import write_reconstruction
from ..splats.reconstruct import ReconstructConfig, reconstruct
from ..selection.pairs import select_pair
from .config import RunConfig

OUTPUTS = ("config.json", "metrics.json", "report.html", "selection.json", "reconstruction")


@dataclass
class RunResult:
    out: Path
    pair: tuple[int, int]
    metrics: dict
    report: Path


def _frames(source, wanted: tuple[int, int]) -> list[np.ndarray]:
    got = {}
    for index, rgb in source.frames():
        if index in wanted:
            got[index] = rgb
        if len(got) == 2:
            break
    if len(got) != 2:
        raise InputError(f"{source.path}: frames {wanted} could not be read back")
    return [got[i] for i in wanted]


def run(input_path: str | Path, out: str | Path, config: RunConfig | None = None, overwrite: bool = False,
        progress: Progress | None = None) -> RunResult:
    """Select, reconstruct, evaluate and report ``input_path`` (video, image folder or dataset) into ``out``."""
    cfg = config or RunConfig()
    cfg.validate()
    out = Path(out)
    if not overwrite and any((out / name).exists() for name in OUTPUTS):
        raise OutputExistsError(f"{out} already holds a run (use --overwrite to replace it)")
    timings = {}
    source = open_source(input_path)
    atomic.write_json(out / "config.json", cfg.to_json())
    dataset = Path(input_path) if (Path(input_path) / "transforms.json").is_file() else None
    clock = time.perf_counter()
    selection = select_pair(source, cfg.selection, progress)
    timings["selection"] = time.perf_counter() - clock
    atomic.write_json(out / "selection.json", selection.to_dict())
    from ..selection.plot import score_map
    atomic.write_png(out / "score_plot.png", score_map(selection))
    a, b = selection.pair
    rgb = _frames(source, (a, b))

    recon_cfg = cfg.reconstruction
    if dataset is not None:
        transforms = json.loads((dataset / "transforms.json").read_text())
        pinhole = read_cameras(dataset / "transforms.json")[0]
        lens = video_lens(transforms)
        if source.kind == "video" and lens is not None:
            rgb = [undistort(im, lens[0], lens[1], pinhole.K) for im in rgb]
        if recon_cfg.intrinsics is None:
            recon_cfg = _with_intrinsics(recon_cfg, (pinhole.fl_x, pinhole.fl_y, pinhole.cx, pinhole.cy))
    names = []
    for tag, index, im in zip("ab", (a, b), rgb):
        names.append(f"frames/frame_{tag}_{index:05d}.png")
        atomic.write_png(out / names[-1], im)
    sem = None
    if cfg.semantics:
        from .semantic_step import segment_frames
        sem = segment_frames(rgb, cfg.segmenter, [out / n for n in names])
    clock = time.perf_counter()
    rec = reconstruct(rgb[0], rgb[1], recon_cfg, progress,
                      **({"features": sem.gaussian_features()} if sem is not None else {}))
    timings["reconstruction"] = time.perf_counter() - clock
    write_reconstruction(rec, out / "reconstruction", tuple(names), rgb,
                         {"reconstruction": asdict(recon_cfg), "intrinsics_source": rec.intrinsics_source,
                          "source": str(input_path), "source_frames": [a, b]})

    metrics = {"input": str(input_path), "pair": [a, b], "selection_score": selection.score,
               "selection_method": selection.method, "gaussians": len(rec.gaussians),
               "intrinsics_source": rec.intrinsics_source, "pose_rms_deg": rec.info["pose_rms_deg"],
               "warnings": rec.info["warnings"], "unavailable": {}}
    evaluation = None
    if dataset is not None and cfg.evaluate:
        from ..evaluation.evaluate import error_image, evaluate
        clock = time.perf_counter()
        evaluation = evaluate(dataset, out / "reconstruction", progress=progress)
        timings["evaluation"] = time.perf_counter() - clock
        for index, render, truth in evaluation.views:
            atomic.write_png(out / "evaluation" / f"view_{index:05d}.png", error_image(render, truth))
        metrics.update(evaluation.metrics)
    else:
        metrics["unavailable"]["ground_truth"] = "the input is not a generated dataset: nothing to compare with" \
            if dataset is None else "evaluation was switched off"
    if sem is not None:
        from .semantic_step import add_semantics
        clock = time.perf_counter()
        add_semantics(sem, rec, rgb, out, dataset, evaluation, metrics)
        timings["semantics"] = sem.seconds + time.perf_counter() - clock
    metrics["timings_s"] = {**timings, "reconstruction_steps": rec.info["timings_s"]}
    atomic.write_json(out / "metrics.json", metrics)
    from .html_report import write_report
    report = write_report(out, metrics, selection, rec, cfg, evaluation)
    return RunResult(out, (a, b), metrics, report)


def _with_intrinsics(cfg: ReconstructConfig, k) -> ReconstructConfig:
    from dataclasses import replace
    return replace(cfg, intrinsics=tuple(float(v) for v in k))
