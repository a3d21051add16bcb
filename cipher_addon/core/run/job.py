"""The whole job (``cipher run``): choose the pair, reconstruct it, measure it when ground truth exists, report.

Output folder:
- ``config.json``: the settings of the run (``run.config``: give it back with ``--config`` to repeat them);
- ``selection.json`` (the choice, parameters, every candidate) and ``score_plot.png``; ``overlay.png`` (white:
  the burnt-in overlay the selection found, which the reconstruction ignores) when there is one;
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

import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from ..base import atomic
from ..base.claim import refuse_overwriting_inputs
from ..io.cameras import undistort
from ..io.dataset import DatasetFolder, known_intrinsics, read_dataset
from ..base.errors import ConfigError, OutputExistsError
from ..base.optional import import_torch_in_background, torch_available, torch_hint
from ..io.frames import is_dataset, open_source
from ..base.progress import Progress
from ..splats.folder import write_reconstruction
from ..evaluation.evaluate import error_image, evaluate, headline
from ..geometry.two_view import ReconstructionError
from ..selection.pairs import NoPairReconstructed, Selection, SelectionRefused, first_reconstructed, select_pair
from ..selection.plot import score_map
from ..splats.reconstruct import ReconstructConfig, reconstruct, working_size
from .config import RunConfig
from .html_report import write_report
from .semantic_step import SemanticsResult, add_semantics, segment_frames

OUTPUTS = ("config.json", "metrics.json", "report.html", "selection.json", "reconstruction")
"""The files of a finished run (one of them present: ``out`` holds a run)."""
WRITES = (*OUTPUTS, "score_plot.png", "overlay.png", "frames", "evaluation", "semantics", "defects", "defects.json")
"""Everything a run may write into its folder."""


@dataclass
class RunMetrics:
    """What a run measured (``to_json``: ``metrics.json``)."""
    input: str
    """the video, image folder or dataset the run read"""
    pair: tuple[int, int]
    """the chosen frames' indices"""
    selection_score: float | None
    """the pair's score (None for a baseline method)"""
    selection_method: str
    gaussians: int
    intrinsics_source: str
    """given, estimated or default (``ReconstructConfig.intrinsics``)"""
    pose_rms_deg: tuple[float, float]
    """how well the matches fix the pose: RMS over resampled matches of the rotation and of the direction of
    travel, degrees"""
    warnings: list[str]
    """what may be wrong with the reconstruction"""
    unavailable: dict[str, str]
    """what could not be measured (the run's own part), and why"""
    evaluation: dict | None = None
    """the evaluation's metrics table (``evaluation.evaluate``), or None without ground truth"""
    semantics: SemanticsResult | None = None
    """the semantic step's result, or None when it was switched off"""
    timings_s: dict = field(default_factory=dict)
    """seconds per step (``reconstruction_steps``: the reconstruction's own)"""
    tried_first: list[dict] = field(default_factory=list)
    """better-ranked pairs that were tried and did not reconstruct: {"pair", "reason"} each"""

    def headline(self) -> list[tuple[str, float]]:
        """The main measured numbers (``evaluate.headline``), [] without ground truth."""
        return headline(self.evaluation) if self.evaluation is not None else []

    def not_measured(self) -> dict[str, str]:
        """What could not be measured, and why: the run's own reasons, the evaluation's and the semantic step's."""
        semantics = self.semantics.to_json() if self.semantics is not None else {}
        return {**self.unavailable, **(self.evaluation or {}).get("unavailable", {}),
                **semantics.get("unavailable", {})}

    def to_json(self) -> dict:
        evaluation = self.evaluation or {}
        semantics = {k: v for k, v in (self.semantics.to_json() if self.semantics else {}).items()
                     if k != "unavailable"}
        return {"input": self.input, "pair": list(self.pair), "selection_score": self.selection_score,
                "selection_method": self.selection_method,
                **({"tried_first": self.tried_first} if self.tried_first else {}), "gaussians": self.gaussians,
                "intrinsics_source": self.intrinsics_source,
                "pose_rms_deg": {"rotation": self.pose_rms_deg[0], "translation_direction": self.pose_rms_deg[1]},
                "warnings": self.warnings, **evaluation, "unavailable": self.not_measured(), **semantics,
                "timings_s": self.timings_s}


@dataclass
class RunResult:
    out: Path
    pair: tuple[int, int]
    metrics: RunMetrics
    report: Path


def _on_dataset_camera(dataset: DatasetFolder, source, rgb: list[np.ndarray], ignore: np.ndarray | None,
                       cfg: ReconstructConfig):
    """A dataset's frames, overlay mask and reconstruction settings: a video's two frames (and the mask)
    undistorted onto the dataset's pinhole camera, whose intrinsics the reconstruction takes unless it was given
    its own -> (rgb, ignore, cfg)."""
    pinhole, lens = dataset.frames[0].camera, dataset.lens
    if source.kind == "video" and lens is not None:
        rgb = [undistort(im, lens[0], lens[1], pinhole.K) for im in rgb]
        if ignore is not None:
            ignore = undistort(ignore.astype(np.uint8) * 255, lens[0], lens[1], pinhole.K) > 0
    if cfg.intrinsics is None:
        cfg = replace(cfg, intrinsics=(float(pinhole.fl_x), float(pinhole.fl_y), float(pinhole.cx),
                                       float(pinhole.cy)))
    return rgb, ignore, cfg


def _frame_names(pair: tuple[int, int]) -> list[str]:
    """Where a run keeps the frames of ``pair``, relative to its folder."""
    return [f"frames/frame_{tag}_{index:05d}.png" for tag, index in zip("ab", pair)]


def _reconstruct_pair(pair: tuple[int, int], selection: Selection, source, dataset: DatasetFolder | None,
                      out: Path, cfg: RunConfig, progress: Progress | None):
    """Read, save, segment and reconstruct the frames ``pair``, ignoring the overlay the selection found ->
    (rgb, their names in ``out``, the frames' semantics or None, the reconstruction, its settings, seconds); the
    frames stay in ``out/frames`` (the caller removes them when it tries another pair)."""
    frames, recon_cfg = source.read(pair), cfg.reconstruction
    rgb = [frames[i] for i in pair]
    ignore = selection.overlay_at(rgb[0].shape[1], rgb[0].shape[0])
    if dataset is not None:
        rgb, ignore, recon_cfg = _on_dataset_camera(dataset, source, rgb, ignore, recon_cfg)
    rgb, intrinsics, ignore = working_size(rgb, recon_cfg.intrinsics, recon_cfg.max_size, ignore)
    recon_cfg = replace(recon_cfg, intrinsics=intrinsics)       # everything from here on at the working size
    names = _frame_names(pair)
    for name, im in zip(names, rgb):
        atomic.write_png(out / name, im)
    sem = segment_frames(rgb, cfg.segmenter, [out / n for n in names]) if cfg.semantics else None
    clock = time.perf_counter()
    rec = reconstruct(rgb[0], rgb[1], recon_cfg, progress, ignore=ignore,
                      **({"features": sem.gaussian_features()} if sem is not None else {}))
    return rgb, names, sem, rec, recon_cfg, time.perf_counter() - clock


def _first_reconstructed(selection: Selection, source, dataset: DatasetFolder | None, out: Path, cfg: RunConfig,
                         progress: Progress | None):
    """The best-ranked pair that reconstructs: the informative method tries up to ``cfg.attempts`` of the pairs
    that passed, a baseline its own pair -> (the selection with that pair chosen and the pairs tried before it,
    ``_reconstruct_pair``'s result). When none reconstructs, the selection is written as refused (no pair) and
    ``SelectionRefused`` says what was tried."""
    if selection.method != "cipher":
        return selection, _reconstruct_pair(selection.pair, selection, source, dataset, out, cfg, progress)

    def attempt(pair):
        try:
            return _reconstruct_pair(pair, selection, source, dataset, out, cfg, progress)
        except ReconstructionError:
            for name in _frame_names(pair):
                (out / name).unlink(missing_ok=True)
            raise

    ranked = {(c.a, c.b): c for c in selection.ranked(cfg.attempts)}
    try:
        pair, result, tried = first_reconstructed(ranked, attempt)
    except NoPairReconstructed as e:
        refused = replace(selection, pair=None, score=None, times=(None, None), tried=e.tried, refused=str(e))
        atomic.write_json(out / "selection.json", refused.to_json())
        atomic.write_png(out / "score_plot.png", score_map(refused))
        raise SelectionRefused(f"{source.path}: {e}") from None
    return replace(selection, pair=pair, score=ranked[pair].score, tried=tried,
                   times=(source.frame_time(pair[0]), source.frame_time(pair[1]))), result


def run(input_path: str | Path, out: str | Path, config: RunConfig | None = None, overwrite: bool = False,
        progress: Progress | None = None) -> RunResult:
    """Select, reconstruct, evaluate and report ``input_path`` (video, image folder or dataset) into ``out``. The
    inputs are checked before any work (a dataset as a whole: ``io.dataset.read_dataset``); ``out`` may not be
    the input folder, and no output replaces an input."""
    cfg = config or RunConfig()
    cfg.validate()
    if cfg.reconstruction.refine_steps and not torch_available():
        raise ConfigError(f"the refinement needs torch, which is not installed: set refine_steps 0 (--refine-steps "
                          f"0), or install it: {torch_hint()}")
    out = Path(out)
    if not overwrite and any((out / name).exists() for name in OUTPUTS):
        raise OutputExistsError(f"{out} already holds a run (use --overwrite to replace it)")
    refuse_overwriting_inputs(out, WRITES, [Path(input_path)])
    timings = {}
    dataset = read_dataset(input_path) if is_dataset(input_path) else None
    source = open_source(input_path)
    atomic.write_json(out / "config.json", cfg.to_json())
    clock = time.perf_counter()
    if cfg.reconstruction.refine_steps or cfg.semantics:
        import_torch_in_background()             # while the selection decodes: 3 s of a 30 s run at load 6
    known = known_intrinsics(cfg.reconstruction.intrinsics, dataset, source.kind)
    selection = select_pair(source, cfg.selection, progress, known)
    source = selection.source_of(source)                                 # deinterlaced as the selection read it
    timings["selection"] = time.perf_counter() - clock
    atomic.write_json(out / "selection.json", selection.to_json())
    atomic.write_png(out / "score_plot.png", score_map(selection))
    chosen, (rgb, names, sem, rec, recon_cfg, timings["reconstruction"]) = _first_reconstructed(
        selection, source, dataset, out, cfg, progress)
    if chosen.pair != selection.pair:                                    # a better-ranked pair did not reconstruct
        selection = chosen
        atomic.write_json(out / "selection.json", selection.to_json())
        atomic.write_png(out / "score_plot.png", score_map(selection))
    if selection.overlay is not None:
        overlay = selection.overlay_at(rgb[0].shape[1], rgb[0].shape[0])
        atomic.write_png(out / "overlay.png", overlay.astype(np.uint8) * 255)
    a, b = selection.pair
    write_reconstruction(rec, out / "reconstruction", tuple(names), rgb,
                         {"reconstruction": asdict(recon_cfg), "intrinsics_source": rec.intrinsics_source,
                          "source": str(input_path), "source_frames": [a, b],
                          "interlace": selection.interlace.to_json()}, with_preview=torch_available())
    metrics = RunMetrics(str(input_path), (a, b), selection.score, selection.method, len(rec.gaussians),
                         rec.intrinsics_source, (rec.info.pose_rms_rotation_deg, rec.info.pose_rms_direction_deg),
                         rec.info.warnings, {}, tried_first=selection.tried)
    evaluation = None
    if dataset is not None and cfg.evaluate:
        clock = time.perf_counter()
        evaluation = evaluate(dataset, out / "reconstruction", progress=progress)
        timings["evaluation"] = time.perf_counter() - clock
        for index, render, truth in evaluation.views:
            atomic.write_png(out / "evaluation" / f"view_{index:05d}.png", error_image(render, truth))
        metrics.evaluation = evaluation.metrics
    else:
        metrics.unavailable["ground_truth"] = "the input is not a generated dataset: nothing to compare with" \
            if dataset is None else "evaluation was switched off"
    if sem is not None:
        clock = time.perf_counter()
        metrics.semantics = add_semantics(sem, rec, rgb, out, None if dataset is None else dataset.path,
                                          evaluation, (a, b))
        timings["semantics"] = sem.seconds + time.perf_counter() - clock
    metrics.timings_s = {**timings, "reconstruction_steps": rec.info.timings_s}
    atomic.write_json(out / "metrics.json", metrics.to_json())
    report = write_report(out, metrics, selection, rec, cfg, evaluation)
    return RunResult(out, (a, b), metrics, report)
