"""A chain of informative pairs along the video: each stretch of frames (starting at the previous pair's second
frame) gives its informative pair (``selection.pairs``), reconstructed by the two-view method and joined to the
previous pair (``link.join``); a stretch whose pairs fail grows, and the chain ends where none can be found. A
pair whose join ``link.untrusted`` doubts fails like one that does not join, whichever of the two pairs it blames
(one already in the chain stays: a later candidate may join it better); where it blames the first pair, that pair
is dropped and the chain starts at the next. So does a pair whose camera would travel more than
``link.MAX_SPEED_OVER_MEDIAN`` times as far per frame as the median pair's so far (``too_fast``).
The pairs are reconstructed without the refinement, which nothing in the chain uses (the links read depths and
cameras); ``refine_pairs`` then refines the pairs the chain kept, not those tried and refused."""
from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Callable, Iterator

import cv2
import numpy as np

from ..base.conventions import intrinsics_params
from ..base.errors import InputError
from ..base.progress import Progress, notify
from ..geometry.align import Sim3
from ..geometry.two_view import ReconstructionError
from ..io.frames import FrameSource
from ..selection.pairs import NoPairReconstructed, SelectionRefused, first_reconstructed, select_pair
from ..splats.reconstruct import ReconstructConfig, Reconstruction, reconstruct, refine, working_size
from .config import MapConfig
from .link import (MAX_SPEED_OVER_MEDIAN, SPEED_MEDIAN_MIN_PAIRS, Features, Link, detect, join, turn_without_travel,
                   untrusted)

IDENTITY = Sim3(1.0, np.eye(3), np.zeros(3))


@dataclass
class HeldFrames(FrameSource):
    """Frames of a stretch held in memory ({index: (H, W, 3) uint8 RGB}), as a ``FrameSource`` for the selection."""
    held: dict = field(default_factory=dict)

    def frames(self, grey: bool = False) -> Iterator[tuple[int, np.ndarray]]:
        for index in sorted(self.held):
            image = self.held[index]
            yield index, cv2.cvtColor(image, cv2.COLOR_RGB2GRAY) if grey else image

    def read(self, indices) -> dict[int, np.ndarray]:
        missing = [i for i in indices if i not in self.held]
        if missing:
            raise InputError(f"{self.path}: frame {missing[0]} is not in the stretch")
        return {int(i): self.held[i] for i in indices}


class FrameStream:
    """The input's frames decoded once, in order, each passed through ``prepare`` (onto the map's camera);
    only the frames from the current stretch on are held."""

    def __init__(self, source: FrameSource, prepare: Callable[[np.ndarray], np.ndarray]):
        self.source, self.prepare = source, prepare
        self._frames = source.frames()
        self.held: dict[int, np.ndarray] = {}
        self.ended = False

    def until(self, end: int) -> None:
        """Decode up to frame ``end`` (excluded) or the end of the input."""
        while not self.ended and (not self.held or max(self.held) < end - 1):
            try:
                index, rgb = next(self._frames)
            except StopIteration:
                self.ended = True
                return
            self.held[index] = self.prepare(rgb)

    def stretch(self, start: int, end: int) -> HeldFrames:
        self.until(end)
        for index in [i for i in self.held if i < start]:
            del self.held[index]
        held = {i: im for i, im in self.held.items() if i < end}
        return HeldFrames(self.source.path, fps=self.source.fps, count=len(held), held=held)


@dataclass
class ChainPair:
    """A pair of the chain: its frames, its stretch (first frame, frame after the last), its selection score (None:
    a short pair from the stretch's first frame, which the selection measured but did not pass), reconstruction,
    the link to the previous pair (None for the first), its place in the first pair's world (``to_first``),
    the pairs of its stretch tried or passed over before it ({"pair", "reason"} each) and the shorter stretches
    from the same first frame that gave no pair before the stretch grew ({"stretch", "reason"} each)."""
    frames: tuple[int, int]
    stretch: tuple[int, int]
    score: float | None
    rec: Reconstruction
    link: Link | None
    to_first: Sim3
    tried: list[dict]
    shorter: list[dict] = field(default_factory=list)

    def to_json(self) -> dict:
        info = self.rec.info
        return {"frames": list(self.frames), "stretch": list(self.stretch), "selection_score": self.score,
                "gaussians": len(self.rec.gaussians), "verified_fraction": list(info.verified_fraction),
                "pipe": info.pipe, "warnings": info.warnings,
                **({"tried_first": self.tried} if self.tried else {}),
                **({"shorter_stretches": self.shorter} if self.shorter else {}),
                **({} if self.link is None else {"link": self.link.to_json()})}


@dataclass
class Chain:
    """The pairs in order, the chosen frames' features and images ({frame: ...}), the intrinsics every pair used
    ((3, 3), 'given' / 'estimated' / 'default'), why the chain ended where it did (None: at the end of the input)
    and the stretches given up on the way ({"stretch", "reason"} each)."""
    pairs: list[ChainPair]
    features: dict[int, Features]
    images: dict[int, np.ndarray]
    K: np.ndarray
    intrinsics_source: str
    ended: str | None
    skipped: list[dict] = field(default_factory=list)


def build_chain(stream: FrameStream, cfg: MapConfig, K: np.ndarray | None, progress: Progress | None) -> Chain:
    """The chain along ``stream`` (``cfg``'s stretches, attempts and links); ``K`` the map's intrinsics at the
    frames' size, or None to take the first pair's (estimated or default) for all. ``InputError`` when not even a
    first pair is found."""
    pairs: list[ChainPair] = []
    features: dict[int, Features] = {}
    images: dict[int, np.ndarray] = {}
    intrinsics = {"K": K, "source": "given" if K is not None else None}
    total = stream.source.count or 1
    start, ended, skipped = 0, None, []

    def attempt(stretch: HeldFrames, ignore, score_of, span):
        def one(pair):
            rgb = [stretch.held[i] for i in pair]
            recon_cfg = cfg.reconstruction if intrinsics["K"] is None else _with_intrinsics(cfg.reconstruction,
                                                                                            intrinsics["K"])
            rec = reconstruct(rgb[0], rgb[1], replace(recon_cfg, refine_steps=0), None, ignore=ignore)
            for i, im in zip(pair, rgb):
                if i not in features:
                    features[i] = detect(im, cfg.features_per_frame, ignore)
            link, to_first = None, IDENTITY
            if pairs:
                prev = pairs[-1]
                link = join((prev.frames, prev.rec), (pair, rec), features, cfg.link_min_points, cfg.link_tolerance)
                doubt = untrusted(link, (prev.frames, prev.rec), (pair, rec))
                if doubt is not None and (doubt[0] == "later" or len(pairs) > 1):   # an earlier pair stays
                    raise ReconstructionError(f"frames {pair[0]} and {pair[1]} do not join the previous pair: "
                                              f"{doubt[1]}")
                if doubt is not None:                               # the first pair is the doubtful one: drop it
                    skipped.append({"stretch": list(prev.stretch), "reason": f"frames {prev.frames[0]} and "
                                    f"{prev.frames[1]} dropped as the first pair: the next pair's join: {doubt[1]}"})
                    pairs.clear()
                    images.clear()
                    link = None
                else:
                    to_first = compose(prev.to_first, link.sim3)
            chain_pair = ChainPair(pair, span, score_of[pair], rec, link, to_first, [])
            fast = too_fast(pairs, chain_pair)
            if fast is not None:
                raise ReconstructionError(f"frames {pair[0]} and {pair[1]} do not join the previous pair: {fast}")
            return chain_pair, rgb
        return one

    while True:
        length, shorter = cfg.stretch_frames, []
        while True:
            notify(progress, "chain", min(start, total), total)
            stretch = stream.stretch(start, start + length)
            reaches_end = stream.ended and (not stream.held or start + length > max(stream.held))
            span = (start, start + min(length, len(stretch.held)))
            reason = None
            if len(stretch.held) < 2:
                reason = "fewer than two frames left"
            else:
                try:
                    given = intrinsics_params(intrinsics["K"]) if intrinsics["source"] == "given" else None
                    selection = select_pair(stretch, cfg.selection, intrinsics=given)       # its travel test
                    passed = selection.ranked(len(selection.candidates))
                    ranked = passed[:1] + sorted(passed[1:], key=lambda c: (c.a != start, c.a, -c.score))
                    ignore = selection.overlay_at(*next(iter(stretch.held.values())).shape[1::-1])
                    score_of, turns = _travelling(ranked, stretch, ignore, features, intrinsics["K"], cfg,
                                                  cfg.attempts)
                    if pairs:                           # last, a short pair from the frame the previous one holds
                        short, short_turns = _travelling(_short_from(selection.candidates, start, cfg), stretch,
                                                         ignore, features, intrinsics["K"], cfg, 1)
                        score_of.update(short)
                        turns += short_turns
                    if not score_of:
                        raise NoPairReconstructed("every pair that passed turns without travel: " + "; ".join(
                            f"frames {t['pair'][0]} and {t['pair'][1]}: {t['reason']}" for t in turns[:3]), turns)
                    _, (chain_pair, rgb), tried = first_reconstructed(score_of, attempt(stretch, ignore, score_of,
                                                                                           span))
                    chain_pair.tried = turns + tried
                except (SelectionRefused, NoPairReconstructed, InputError, ReconstructionError) as e:
                    reason = str(e)
            if reason is None:
                break
            if reaches_end or length >= cfg.max_stretch_frames:
                if reaches_end and span[1] - span[0] < cfg.stretch_frames:        # the video's last few frames
                    skipped.append({"stretch": list(span), "reason": reason})
                else:
                    ended = f"frames {span[0]}-{span[1] - 1}: {reason}"
                break
            shorter.append({"stretch": list(span), "reason": reason})
            length = min(2 * length, cfg.max_stretch_frames)
        if reason is not None:
            break
        chain_pair.shorter = shorter
        if intrinsics["K"] is None:
            intrinsics["K"], intrinsics["source"] = chain_pair.rec.K, chain_pair.rec.intrinsics_source
        pairs.append(chain_pair)
        for i, im in zip(chain_pair.frames, rgb):
            images[i] = im
        start = chain_pair.frames[1]
        for i in [i for i in features if i < start and i not in images]:    # checked, passed over, behind us
            del features[i]
    if not pairs:
        raise InputError(f"{stream.source.path}: no pair of frames could be chosen and reconstructed at the start "
                         f"({ended or reason})")
    notify(progress, "chain", total, total)
    return Chain(pairs, {i: features[i] for i in images}, images, intrinsics["K"], intrinsics["source"], ended,
                 skipped)


def speeds_per_frame(frames: list[tuple[int, int]], centres: dict[int, np.ndarray]) -> np.ndarray:
    """(P,) how far the camera travels per video frame over each pair (a, b) of ``frames``: |centres[b] -
    centres[a]| / (b - a), ``centres`` {frame: (3,)} camera centres in one world."""
    return np.array([np.linalg.norm(centres[b] - centres[a]) / max(b - a, 1) for a, b in frames])


def placed_centres(pairs: list[ChainPair]) -> dict[int, np.ndarray]:
    """{frame: (3,) camera centre in the first pair's world} of the pairs' frames as the chain places them (a frame
    two pairs hold: the earlier pair's, as the map's initial cameras)."""
    centres: dict[int, np.ndarray] = {}
    for p in pairs:
        for frame, c2w in zip(p.frames, p.rec.c2w_gl):
            centres.setdefault(frame, p.to_first.apply_c2w(c2w)[:3, 3])
    return centres


def too_fast(accepted: list[ChainPair], candidate: ChainPair) -> str | None:
    """Why ``candidate`` has the camera travel implausibly fast (``link.MAX_SPEED_OVER_MEDIAN`` times the median
    per frame of the ``accepted`` pairs, once there are ``SPEED_MEDIAN_MIN_PAIRS``; from its first frame's camera
    as the map already holds it, so that a join that moves the frame both pairs hold counts), or None."""
    if len(accepted) < SPEED_MEDIAN_MIN_PAIRS:
        return None
    pairs = [*accepted, candidate]
    speeds = speeds_per_frame([p.frames for p in pairs], placed_centres(pairs))
    median = float(np.median(speeds[:-1]))
    if median <= 0 or speeds[-1] <= MAX_SPEED_OVER_MEDIAN * median:
        return None
    return (f"it has the camera travel {speeds[-1] / median:.0f} times as far per frame as the median of the "
            f"{len(accepted)} pairs before it (from frame {candidate.frames[0]} as the map holds it)")


def refine_pairs(chain: Chain, recon_cfg: ReconstructConfig) -> float:
    """The refinement ``reconstruct`` runs (``recon_cfg.refine_steps``), on the chain's pairs in place, as it would
    have run inside their reconstructions (the same frames at the working size, the pair's K and cameras: the same
    Gaussians) -> seconds."""
    clock = time.perf_counter()
    for p in chain.pairs if recon_cfg.refine_steps else []:
        started = time.perf_counter()
        rgb = working_size([chain.images[f] for f in p.frames], None, recon_cfg.max_size)[0]
        p.rec.info.refine_loss = refine(p.rec.gaussians, rgb, p.rec.K, p.rec.w2c, recon_cfg)
        p.rec.info.timings_s["refine"] = time.perf_counter() - started
    return time.perf_counter() - clock


def _short_from(candidates, start: int, cfg: MapConfig) -> list:
    """The candidates from frame ``start`` that the selection measured but did not pass, with a baseline within its
    largest, widest first: in a dark culvert the frames match over a shorter stretch than the selection's smallest
    baseline, and such a pair still joins the previous pair through the frame both hold."""
    largest = cfg.selection.alpha * cfg.selection.t_baseline
    short = [c for c in candidates if c.a == start and c.score is None and c.beta is not None and c.beta <= largest]
    return sorted(short, key=lambda c: -c.beta)


def _travelling(ranked, stretch: HeldFrames, ignore, features: dict[int, Features], K: np.ndarray | None,
                cfg: MapConfig, limit: int) -> tuple[dict, list[dict]]:
    """The first ``limit`` of the ``ranked`` candidates (in order) that do not turn without travel
    (``link.turn_without_travel`` with the map's ``K``; every candidate when K is not known yet) ->
    ({(a, b): selection score}, the candidates passed over before them: {"pair", "reason"} each). Detects (and
    keeps in ``features``) the features of the frames it checks."""
    kept, turns = {}, []
    for c in ranked:
        if len(kept) == limit:
            break
        why = None
        if K is not None:
            for i in (c.a, c.b):
                if i not in features:
                    features[i] = detect(stretch.held[i], cfg.features_per_frame, ignore)
            why = turn_without_travel(features[c.a], features[c.b], K)
        if why is None:
            kept[(c.a, c.b)] = c.score
        else:
            turns.append({"pair": [c.a, c.b], "reason": why})
    return kept, turns


def _with_intrinsics(recon_cfg, K: np.ndarray):
    """``recon_cfg`` with the intrinsics of (3, 3) ``K``."""
    return replace(recon_cfg, intrinsics=intrinsics_params(K))


def compose(outer: Sim3, inner: Sim3) -> Sim3:
    """x -> outer(inner(x))."""
    return Sim3(outer.scale * inner.scale, outer.R @ inner.R, outer.apply(inner.t[None])[0])
