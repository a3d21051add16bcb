"""Benchmark of pair selection (prints figures; not a test).

    .venv/bin/python bench/bench_select.py            # full run, about 4 minutes on 2 cores (+ 3-4 min for the data, once)
    .venv/bin/python bench/bench_select.py --quick    # about 1.5 minutes, rougher figures
    .venv/bin/python bench/bench_select.py --long-only   # (e) alone: 4 minutes on 2 shared cores (load 11-15)
    .venv/bin/python bench/bench_select.py --a-only      # (c) on (a) alone, 5 runs: about 2 minutes (load 7)
    .venv/bin/python bench/bench_select.py --skip-long   # everything but (e), whose video takes 30 minutes to make

(e) adds about 8 minutes to the full run on 2 shared cores (load 11-15), and its video took 30 minutes to make
there, once.

The data is made on first use and kept in ``--data`` (default /tmp/cipher_bench_select); a complete copy is
reused:
- (a) ``cipher synth --engine workbench --frames 300 --resolution 512x288 --seed 1 --trajectory dolly``: its
  ``video.mp4`` (H.264, as a robot delivers it);
- (b) a 1000-frame 1920x1080 H.264 video (PyAV, libx264, CRF 20, preset veryfast, yuv420p): (a)'s decoded
  frames upscaled with ``cv2.resize`` (bilinear), played forward, backward, forward... (0..299, 298..1, 0..).

- (e) a 3000-frame 1920x1080 H.264 crawler run (same encoding): (a)'s frames upscaled and played as a crawler
  drives (``crawler_schedule``: drives at 0.3-1.5 of (a)'s frame step, stops of 1-10 s, short reverses).

What it measures, all in one run so that the ratios are fair on a shared machine:
- (c) decoding alone: a full sequential decode of each video with ``cv2.VideoCapture`` in this process, against
  the whole ``cipher select VIDEO --quiet`` process (wall clock, start-up included; and its CPU time, steadier
  on a shared machine); best of a few runs each, interleaved, with the load average printed (the target on (a):
  at most 3x); ``--a-only`` also times ``select_pair`` in this process beside them;
- (d) the straightforward implementation: every pair (i < j) scored with dense DIS flow at full resolution,
  forward and backward: F = mean DIS magnitude; consistent pixels = those whose backward flow at the forward
  target returns within 0.002 of the diagonal; reliable = at least half the pixels consistent and at least
  ``min_inliers`` fundamental-matrix inliers (RANSAC) among the consistent pixels of an 8-pixel grid;
  beta = median flow magnitude over consistent pixels; theta from ``estimateAffinePartial2D`` on those inliers;
  parallax as in ``selection.pairs._parallax`` (homography transfer error against epipolar distance) and travel
  as in ``_turn_residual`` (focal length fitted) on them; the
  same thresholds and score formula as ``select_pair`` (the thresholds ``select_pair`` used on the same frames).
  All 44,850 pairs of (a) take too long: a random sample is timed and the full time extrapolated. (d) also runs
  exhaustively on every ``--step``-th frame of (a) and its best pair is compared with ``select_pair``'s choice
  on the same frames;
- (e) ``select_pair`` on the 3000-frame run against one decode of it with ``cv2.VideoCapture``, in this process
  (the target: at most 2x), with the process's peak memory (``--long-only``: this row alone).
"""
from __future__ import annotations

import argparse
import os
import random
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

_TMP = Path(tempfile.gettempdir())
os.environ.setdefault("BLENDER_USER_RESOURCES", str(_TMP / "cipher_bench_select_blender-user"))
os.environ.setdefault("MESA_SHADER_CACHE_DIR", str(_TMP / "cipher_bench_select_mesa-cache"))

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from cipher.cipher_addon.core.io.frames import open_source  # noqa: E402
from cipher.cipher_addon.core.selection.pairs import SelectionConfig, _judge, _turn_residual, select_pair  # noqa: E402

SYNTH_ARGS = ["--engine", "workbench", "--frames", "300", "--resolution", "512x288", "--seed", "1",
              "--trajectory", "dolly"]
B_FRAMES, B_SIZE = 1000, (1920, 1080)
E_FRAMES = 3000
FB_TOL = 0.002        # forward-backward consistency, fraction of the diagonal
MIN_CONSISTENT = 0.5  # reliable pairs have at least this fraction of consistent pixels
GRID = 8              # pixel step of the correspondences handed to RANSAC
EQUAL_TOL = 0.01      # "equal score": 0.01 of score is 0.0012 of beta (under a pixel at 512x288)


def cipher_cmd() -> list[str]:
    exe = Path(sys.executable).parent / "cipher"
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "cipher.cipher_addon.cli"]


# --------------------------------------------------------------------------------------------------- data
def ensure_a(data: Path) -> Path:
    """(a)'s dataset folder, generated when it is not complete (``transforms.json`` is written last)."""
    out = data / "a_512x288_300"
    if not (out / "transforms.json").exists():
        print(f"generating (a) in {out} (cipher synth, Workbench; about 1-3 minutes) ...", flush=True)
        t = time.perf_counter()
        subprocess.run(cipher_cmd() + ["synth", "--out", str(out)] + SYNTH_ARGS, check=True,
                       stdout=subprocess.DEVNULL)
        print(f"  done in {time.perf_counter() - t:.0f} s", flush=True)
    return out / "video.mp4"


def read_rgb(video: Path) -> list[np.ndarray]:
    cap = cv2.VideoCapture(str(video))
    frames = []
    while True:
        ok, bgr = cap.read()
        if not ok:
            break
        frames.append(bgr[..., ::-1].copy())
    cap.release()
    return frames


def ensure_b(data: Path, frames_a: list[np.ndarray], fps: float) -> Path:
    """(b): 1000 frames of (a) upscaled to 1920x1080, forward and backward, H.264 through PyAV."""
    n, period = len(frames_a), 2 * len(frames_a) - 2
    order = [i if i < n else period - i for i in (k % period for k in range(B_FRAMES))]
    return _upscaled_video(data / f"b_{B_SIZE[0]}x{B_SIZE[1]}_{B_FRAMES}.mp4", frames_a, order, fps)


def _upscaled_video(out: Path, frames_a: list[np.ndarray], order: list[int], fps: float) -> Path:
    """``out``: the frames ``frames_a[i]`` for i in ``order``, upscaled to ``B_SIZE``, H.264 through PyAV (made
    once: an existing file is returned)."""
    import av

    if out.exists():
        return out
    print(f"making {out} (PyAV libx264; a few minutes) ...", flush=True)
    t = time.perf_counter()
    tmp = out.with_name(out.stem + ".partial.mp4")
    with av.open(str(tmp), "w") as container:
        stream = container.add_stream("libx264", rate=round(fps))
        stream.width, stream.height, stream.pix_fmt = B_SIZE[0], B_SIZE[1], "yuv420p"
        stream.options = {"crf": "20", "preset": "veryfast"}
        for i in order:
            big = cv2.resize(frames_a[i], B_SIZE, interpolation=cv2.INTER_LINEAR)
            container.mux(stream.encode(av.VideoFrame.from_ndarray(big, format="rgb24")))
        container.mux(stream.encode(None))
    os.replace(tmp, out)
    print(f"  done in {time.perf_counter() - t:.0f} s", flush=True)
    return out


def crawler_schedule(n_source: int, frames: int, fps: float, seed: int = 0) -> list[int]:
    """Indices into ``n_source`` frames of a forward move played as a crawler's run of ``frames`` frames: drives at
    0.3-1.5 source frames per frame for 2-8 s, stops of 1-10 s, a short reverse after one stop in four; it turns
    back at either end."""
    rng = random.Random(seed)
    out, position, direction = [], 0.0, 1
    while len(out) < frames:
        speed = rng.uniform(0.3, 1.5) * direction
        for _ in range(int(rng.uniform(2, 8) * fps)):
            position += speed
            if not 0 <= position <= n_source - 1:
                direction, speed = -direction, -speed
                position = min(max(position, 0), n_source - 1)
            out.append(round(position))
        out += [round(position)] * int(rng.uniform(1, 10) * fps)
        if rng.random() < 0.25:
            for _ in range(int(rng.uniform(1, 3) * fps)):
                position = min(max(position - 0.5 * direction, 0), n_source - 1)
                out.append(round(position))
    return out[:frames]


def ensure_e(data: Path, frames_a: list[np.ndarray], fps: float) -> Path:
    """(e): the 3000-frame 1920x1080 crawler run made from (a), H.264 through PyAV."""
    return _upscaled_video(data / f"e_{B_SIZE[0]}x{B_SIZE[1]}_{E_FRAMES}_crawler.mp4", frames_a,
                           crawler_schedule(len(frames_a), E_FRAMES, fps), fps)


def long_video_row(video: Path, reps: int) -> tuple[str, bool]:
    """(e): ``select_pair`` on the long run against one decode of it, in this process, best of ``reps`` each,
    interleaved -> (its line, whether selection took at most 2x the decode)."""
    import resource

    dec, sel = [], []
    for _ in range(reps):
        d, n = time_decode(video)
        t = time.perf_counter()
        chosen = select_pair(open_source(video), SelectionConfig())
        sel.append(time.perf_counter() - t)
        dec.append(d)
        print(f"  (e) decode {d:6.2f} s ({n} frames), select_pair {sel[-1]:6.2f} s -> pair {chosen.pair}", flush=True)
    ratio = min(sel) / min(dec)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    line = (f"(e) {B_SIZE[0]}x{B_SIZE[1]} crawler run, {n} frames: decode {min(dec):.2f} s, select_pair "
            f"{min(sel):.2f} s in this process, {ratio:.2f}x decode (pair {chosen.pair}, {len(chosen.candidates)} "
            f"candidates, stride {chosen.stride}); peak memory of this process {peak:.0f} MB")
    return line, ratio <= 2.0


# ----------------------------------------------------------------------------------------------- timings
def time_decode(video: Path) -> tuple[float, int]:
    t = time.perf_counter()
    cap = cv2.VideoCapture(str(video))
    n = 0
    while cap.read()[0]:
        n += 1
    cap.release()
    return time.perf_counter() - t, n


def time_decode_cpu(video: Path) -> tuple[float, float, int]:
    """(wall s, CPU s of this process, frames) of a full sequential decode with ``cv2.VideoCapture``."""
    cpu = time.process_time()
    wall, n = time_decode(video)
    return wall, time.process_time() - cpu, n


def time_select_process(video: Path) -> tuple[float, tuple[int, int] | None, str, float]:
    """(wall s, pair, first output line, CPU s) of a whole ``cipher select VIDEO --quiet`` process."""
    import resource

    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    run = subprocess.run(cipher_cmd() + ["select", str(video), "--quiet"], capture_output=True, text=True)
    wall = time.perf_counter() - t
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = after.ru_utime - before.ru_utime + after.ru_stime - before.ru_stime
    m = re.search(r"pair: (\d+) (\d+)", run.stdout)
    line = run.stdout.strip().splitlines()[0] if run.stdout.strip() else run.stderr.strip()[-200:]
    return wall, (int(m[1]), int(m[2])) if m else None, line, cpu


def a_row(video: Path, reps: int) -> tuple[str, bool]:
    """(c) on (a): decode-only in this process against the whole ``cipher select`` process and against
    ``select_pair`` in this process, interleaved, best of ``reps`` each, wall and CPU, with the load average ->
    (its line, whether the whole process took at most 3x decode)."""
    dec, sel, inproc = [], [], []
    for _ in range(reps):
        dec.append(time_decode_cpu(video))
        sel.append(time_select_process(video))
        cpu, t = time.process_time(), time.perf_counter()
        chosen = select_pair(open_source(video), SelectionConfig())
        inproc.append((time.perf_counter() - t, time.process_time() - cpu))
        print(f"  (a) decode {dec[-1][0]:5.2f} s ({dec[-1][1]:.2f} s CPU), select {sel[-1][0]:5.2f} s "
              f"({sel[-1][3]:.2f} s CPU) -> {sel[-1][2]}; select_pair {inproc[-1][0]:5.2f} s ({inproc[-1][1]:.2f} s "
              f"CPU) -> pair {chosen.pair}; load {os.getloadavg()[0]:.1f}", flush=True)
    d, dc = min(x[0] for x in dec), min(x[1] for x in dec)
    w, c = min(x[0] for x in sel), min(x[3] for x in sel)
    iw, ic = min(x[0] for x in inproc), min(x[1] for x in inproc)
    line = (f"(a) {video}: {dec[0][2]} frames; decode {d:.2f} s ({dc:.2f} s CPU), `cipher select` whole process "
            f"{w:.2f} s ({c:.2f} s CPU): {w / d:.2f}x decode wall, {c / dc:.2f}x its CPU; select_pair in this "
            f"process {iw:.2f} s ({ic:.2f} s CPU): {iw / d:.2f}x decode wall, {ic / dc:.2f}x its CPU (best of {reps}; "
            f"load {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs)")
    return line, w <= 3 * d


class ArraySource:
    """Frames already in memory, as ``select_pair`` reads a ``FrameSource``."""

    def __init__(self, frames: list[np.ndarray], name: str):
        self.frames_, self.path, self.count, self.fps = frames, Path(name), len(frames), None

    def frames(self, grey: bool = False):
        for index, rgb in enumerate(self.frames_):
            yield index, cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY) if grey else rgb

    def frame_time(self, index):
        return None


# ------------------------------------------------------------------------------------- (d) the baseline
class Dense:
    """The straightforward scorer: dense DIS flow, forward and backward, at full resolution, on every pair."""

    def __init__(self, rgb: list[np.ndarray], cfg: SelectionConfig):
        clahe = cv2.createCLAHE(clipLimit=cfg.clahe_clip, tileGridSize=(8, 8))
        self.grey = [clahe.apply(cv2.cvtColor(f, cv2.COLOR_RGB2GRAY)) for f in rgb]
        h, w = self.grey[0].shape
        self.diag = float(np.hypot(h, w))
        self.xs, self.ys = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
        self.dis = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)
        self.cfg = cfg

    def measure(self, i: int, j: int) -> dict:
        ga, gb, diag, cfg = self.grey[i], self.grey[j], self.diag, self.cfg
        h, w = ga.shape
        fwd = self.dis.calc(ga, gb, None)
        bwd = self.dis.calc(gb, ga, None)
        mag = np.linalg.norm(fwd, axis=2)
        mx, my = self.xs + fwd[..., 0], self.ys + fwd[..., 1]
        back = cv2.remap(bwd, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        inside = (mx >= 0) & (mx <= w - 1) & (my >= 0) & (my <= h - 1)
        ok = inside & (np.linalg.norm(fwd + back, axis=2) < FB_TOL * diag)
        r = dict(a=i, b=j, flow=float(mag.mean() / diag), consistent=float(ok.mean()), inliers=0, beta=0.0,
                 theta=0.0, parallax=0.0, parallax_ratio=0.0, travel=0.0, score=None, rejected=None)
        if r["consistent"] < MIN_CONSISTENT:
            r["rejected"] = "too few consistent pixels"
            return r
        r["beta"] = float(np.median(mag[ok]) / diag)
        g = ok[::GRID, ::GRID]
        pa = np.stack([self.xs[::GRID, ::GRID][g], self.ys[::GRID, ::GRID][g]], 1).astype(np.float32)
        pb = np.stack([mx[::GRID, ::GRID][g], my[::GRID, ::GRID][g]], 1).astype(np.float32)
        if len(pa) < max(cfg.min_inliers, 8):
            r["rejected"] = "too few inliers"
            return r
        F, inl = cv2.findFundamentalMat(pa, pb, cv2.FM_RANSAC, 0.004 * diag, 0.99, 200)
        r["inliers"] = 0 if inl is None else int(inl.sum())
        if r["inliers"] < cfg.min_inliers or F is None or F.shape != (3, 3):
            r["rejected"] = "too few inliers"
            return r
        pa, pb = pa[inl.ravel() > 0], pb[inl.ravel() > 0]
        A, _ = cv2.estimateAffinePartial2D(pa, pb, method=cv2.RANSAC, ransacReprojThreshold=0.01 * diag)
        r["theta"] = 0.0 if A is None else float(abs(np.degrees(np.arctan2(A[1, 0], A[0, 0]))))
        H, _ = cv2.findHomography(pa, pb, cv2.LMEDS)
        if H is None:
            r["parallax"] = r["parallax_ratio"] = float("inf")
        else:
            transfer = np.linalg.norm(cv2.perspectiveTransform(pa.reshape(-1, 1, 2).astype(np.float64), H)[:, 0]
                                      - pb, axis=1)
            lines = cv2.computeCorrespondEpilines(pa.reshape(-1, 1, 2), 1, F).reshape(-1, 3)
            epi = np.abs(np.sum(lines[:, :2] * pb, axis=1) + lines[:, 2]) / np.linalg.norm(lines[:, :2], axis=1)
            r["parallax"] = float(np.median(transfer) / diag)
            r["parallax_ratio"] = float(np.median(transfer) / max(np.median(epi), 1e-3))
        r["travel"] = _turn_residual(pa, pb, None, (h, w)) / diag
        return r


def judge(r: dict, thresholds: dict) -> dict:
    """The thresholds and score formula of ``select_pair`` (its own ``_judge``) applied to a dense measurement."""
    from cipher.cipher_addon.core.selection.pairs import Candidate

    c = Candidate(r["a"], r["b"], inliers=r["inliers"], flow=r["flow"], beta=r["beta"], theta=r["theta"],
                  parallax=r["parallax"], parallax_ratio=r["parallax_ratio"], travel=r["travel"],
                  rejected=r["rejected"])
    if c.rejected == "too few consistent pixels":
        c.rejected = "too few inliers"  # _judge leaves unreliable pairs unscored
    _judge(c, thresholds)
    return {**r, "score": c.score, "rejected": r["rejected"] or c.rejected}


def fmt(r: dict | None) -> str:
    if r is None:
        return "-"
    s = "unscored" if r["score"] is None else f"score {r['score']:.3f}"
    why = f" ({r['rejected']})" if r["rejected"] else ""
    return (f"{s}{why}: F {r['flow']:.4f}, beta {r['beta']:.4f}, theta {r['theta']:.2f} deg, parallax "
            f"{r['parallax']:.4f} / {r['parallax_ratio']:.1f}, travel {r['travel']:.4f}")


# --------------------------------------------------------------------------------------------------- main
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="fewer repeats, a smaller sample, a sparser subset")
    ap.add_argument("--data", type=Path, default=Path("/tmp/cipher_bench_select"), help="cache of the videos")
    ap.add_argument("--sample", type=int, help="pairs of (a) timed with the dense baseline (300; quick 60)")
    ap.add_argument("--step", type=int, help="every step-th frame of (a) for the exhaustive comparison (5; quick 10)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the pair sample")
    ap.add_argument("--long-only", action="store_true", help="only (e): selection on the 3000-frame 1080p run")
    ap.add_argument("--skip-long", action="store_true", help="leave out (e) (its video takes 30 minutes to make)")
    ap.add_argument("--a-only", action="store_true", help="only (c) on (a): decode against `cipher select`")
    ap.add_argument("--reps", type=int, default=5, help="runs of each for --a-only")
    args = ap.parse_args(argv)
    q = args.quick
    sample = args.sample or (60 if q else 300)
    step = args.step or (10 if q else 5)
    reps_a, reps_b = (2, 1) if q else (3, 2)
    t_start = time.perf_counter()
    print(f"CIPHER select benchmark ({'quick' if q else 'full'}); {os.cpu_count()} CPUs, OpenCV {cv2.__version__}, "
          f"{cv2.getNumThreads()} OpenCV threads", flush=True)
    args.data.mkdir(parents=True, exist_ok=True)
    video_a = ensure_a(args.data)
    if args.a_only:
        line, met = a_row(video_a, args.reps)
        print(line)
        print(f"  [{'met' if met else 'NOT met'}] `cipher select` on (a), whole process, <= 3x decode-only")
        return 0
    rgb_a = read_rgb(video_a)
    fps = open_source(video_a).fps or 30.0
    if args.skip_long:
        long_line, long_met = "(e) skipped (--skip-long)", None
    else:
        video_e = ensure_e(args.data, rgb_a, fps)
        print("timing (e): decode-only and select_pair on the 3000-frame 1080p run, in this process ...", flush=True)
        long_line, long_met = long_video_row(video_e, 1 if q or args.long_only else 2)
    if args.long_only:
        print(long_line)
        print(f"  [{'met' if long_met else 'NOT met'}] select_pair on (e) <= 2x decode-only")
        return 0
    video_b = ensure_b(args.data, rgb_a, fps)

    # (c) decoding alone against the whole `cipher select` process, interleaved.
    print("timing decode-only and `cipher select --quiet` (whole process) ...", flush=True)
    res = {}
    for name, video, reps in (("a", video_a, reps_a), ("b", video_b, reps_b)):
        dec, sel = [], []
        for _ in range(reps):
            d, n = time_decode(video)
            s, pair, line, _ = time_select_process(video)
            dec.append(d)
            sel.append(s)
            print(f"  ({name}) decode {d:6.2f} s ({n} frames), select {s:6.2f} s -> {line}", flush=True)
        h, w = rgb_a[0].shape[:2] if name == "a" else B_SIZE[::-1]
        res[name] = dict(decode=min(dec), select=min(sel), pair=pair, frames=n, size=f"{w}x{h}")

    # select_pair in this process on (a): its own time and choice.
    cfg = SelectionConfig()
    t = time.perf_counter()
    sel_a = select_pair(open_source(video_a), cfg)
    t_sel_a = time.perf_counter() - t

    # (d) on a random sample of (a)'s pairs; its full time is extrapolated.
    print(f"timing the dense baseline on {sample} random pairs of (a) ...", flush=True)
    t = time.perf_counter()
    dense_a = Dense(rgb_a, cfg)
    t_prep = time.perf_counter() - t
    n_a = len(rgb_a)
    all_pairs = n_a * (n_a - 1) // 2
    rng = random.Random(args.seed)
    pairs = rng.sample([(i, j) for i in range(n_a) for j in range(i + 1, n_a)], sample)
    t = time.perf_counter()
    for i, j in pairs:
        dense_a.measure(i, j)
    per_pair = (time.perf_counter() - t) / sample
    d_full = res["a"]["decode"] + t_prep + per_pair * all_pairs
    speedup = d_full / res["a"]["select"]

    # (d) exhaustively on every step-th frame of (a), against select_pair on the same frames.
    sub_idx = list(range(0, n_a, step))
    sub = [rgb_a[k] for k in sub_idx]
    n_sub = len(sub)
    print(f"dense baseline on all {n_sub * (n_sub - 1) // 2} pairs of every {step}th frame ({n_sub} frames) ...",
          flush=True)
    t = time.perf_counter()
    sel_sub = select_pair(ArraySource(sub, f"(a) every {step}th frame"), SelectionConfig())
    t_sel_sub = time.perf_counter() - t
    t = time.perf_counter()
    dense = Dense(sub, cfg)
    raw = [dense.measure(i, j) for i in range(n_sub) for j in range(i + 1, n_sub)]
    t_dense_sub = time.perf_counter() - t
    scored = [judge(r, sel_sub.thresholds) for r in raw]
    by_pair = {(r["a"], r["b"]): r for r in scored}
    ok = [r for r in scored if r["score"] is not None]
    best = max(ok, key=lambda r: (r["score"], r["inliers"])) if ok else None
    mine = by_pair[sel_sub.pair]
    ranked = sorted(ok, key=lambda r: -r["score"])
    rank = next((k + 1 for k, r in enumerate(ranked) if (r["a"], r["b"]) == sel_sub.pair), None)
    cand = {(c.a, c.b): c for c in sel_sub.candidates}
    best_in_sel = cand.get((best["a"], best["b"])) if best else None
    same = best is not None and (best["a"], best["b"]) == sel_sub.pair
    rel = (mine["score"] / best["score"]) if best and mine["score"] is not None else 0.0
    gap = (best["score"] - mine["score"]) if best and mine["score"] is not None else float("inf")
    # select's pair on the whole of (a), scored by the dense baseline with the thresholds select used there.
    mine_a = judge(dense_a.measure(*sel_a.pair), sel_a.thresholds)
    best_sub_a = max((judge(r, sel_a.thresholds)["score"] or -1.0 for r in raw), default=-1.0)

    # ------------------------------------------------------------------------------------------- report
    def orig(p):
        return f"({sub_idx[p[0]]}, {sub_idx[p[1]]})"

    print()
    print(f"{'video':<28} {'frames':>6} {'decode s':>9} {'select s':>9} {'select/decode':>13}  pair")
    for name in ("a", "b"):
        r = res[name]
        print(f"({name}) {r['size']:<24} {r['frames']:>6} {r['decode']:9.2f} {r['select']:9.2f} "
              f"{r['select'] / r['decode']:13.2f}  {r['pair']}")
    print(f"(select s: whole `cipher select VIDEO --quiet` process, wall clock; decode s: cv2.VideoCapture in this "
          f"process; best of {reps_a} (a) / {reps_b} (b) runs)")
    print(long_line)
    print(f"select_pair in-process on (a): {t_sel_a:.2f} s, pair {sel_a.pair}, score {sel_a.score:.3f}, "
          f"{len(sel_a.candidates)} candidate pairs measured, thresholds {sel_a.thresholds_mode}")
    print()
    print(f"(d) dense baseline on (a) ({res['a']['size']}, DIS medium forward + backward, RANSAC on an "
          f"{GRID}-px grid): {per_pair * 1000:.1f} ms per pair over {sample} random pairs; frames prepared in "
          f"{t_prep:.2f} s")
    print(f"    all {all_pairs} pairs: about {d_full:.0f} s ({d_full / 60:.1f} min) = decode + preparation + "
          f"{all_pairs} x per pair")
    print(f"    speed-up of `cipher select` (whole process, {res['a']['select']:.2f} s): {speedup:.0f}x"
          f" (against select_pair in-process, {t_sel_a:.2f} s: {d_full / t_sel_a:.0f}x)")
    print()
    print(f"exhaustive comparison on every {step}th frame of (a) ({n_sub} frames, {len(raw)} pairs; indices below are "
          f"frames of (a)): dense {t_dense_sub:.1f} s, select_pair {t_sel_sub:.2f} s "
          f"({len(sel_sub.candidates)} candidates); thresholds ({sel_sub.thresholds_mode}) "
          + ", ".join(f"{k} {v:.4g}" for k, v in sel_sub.thresholds.items()))
    print(f"    dense baseline: {len(ok)} of {len(raw)} pairs pass; best {orig((best['a'], best['b'])) if best else '-'} "
          f"{fmt(best)}")
    if ok:
        sc = np.array([r["score"] for r in ok])
        print(f"    dense scores of the passing pairs: min {sc.min():.3f}, median {np.median(sc):.3f}, max {sc.max():.3f}")
    print(f"    select_pair:    {orig(sel_sub.pair)}, its score {sel_sub.score:.3f}; under the dense scoring "
          f"{fmt(mine)}; rank {rank if rank else '-'} of {len(ok)}")
    if best and not same:
        c = best_in_sel
        print(f"    the dense best pair under select_pair's measurement: "
              + ("not among its candidates" if c is None else
                 f"score {c.score:.3f}" if c.score is not None else f"unscored ({c.rejected})"))
    print(f"    select's pair on the whole of (a), {sel_a.pair}, under the dense scoring: {fmt(mine_a)}; best dense "
          f"score among the {len(raw)} subset pairs (a lower bound of (d)'s best on (a)) with those thresholds: "
          f"{best_sub_a:.3f}")
    # The same scoring without any shortcut: every pair, dense DIS flow, no window, no stride, no early stop;
    # on all of (a) (full run) or on the subset (quick run).
    frames_x, name_x = (sub, "the subset") if q else (rgb_a, "all of (a)")
    sel_x = sel_sub if q else sel_a
    n_x = len(frames_x)
    t = time.perf_counter()
    full = select_pair(ArraySource(frames_x, name_x), SelectionConfig(flow="dis", window=n_x, offset_growth=1.0,
                                                                      patience=n_x + 1, max_candidates=n_x))
    t_full = time.perf_counter() - t
    full_scores = {(c.a, c.b): c.score for c in full.candidates}
    mine_full = full_scores.get(sel_x.pair)
    same_full = full.pair == sel_x.pair
    gap_full = full.score - mine_full if mine_full is not None else float("inf")
    show = orig if q else (lambda p: f"({p[0]}, {p[1]})")
    print(f"    exhaustive version of select_pair's own scoring on {name_x} ({len(full.candidates)} pairs, dense "
          f"DIS flow, {t_full:.1f} s): best {show(full.pair)} score {full.score:.3f}; select_pair's pair "
          f"{show(sel_x.pair)} scores {'-' if mine_full is None else f'{mine_full:.3f}'} there")
    print()
    checks = [(f"`cipher select` on (a), whole process, <= 3x decode-only ({res['a']['select'] / res['a']['decode']:.2f}x)",
               res["a"]["select"] <= 3 * res["a"]["decode"]),
              (f"`cipher select` on (b) < 20 s ({res['b']['select']:.2f} s)", res["b"]["select"] < 20),
              ("select_pair on (e), the 3000-frame 1080p run, <= 2x decode-only (in this process)", long_met),
              (f">= 50x faster than the dense baseline on (a) ({speedup:.0f}x, estimated)", speedup >= 50),
              (f"for information: same pair as the alternative dense scorer (beta over all pixels) on the subset, "
               f"or one of equal dense score (within {EQUAL_TOL}; "
               + ("same pair)" if same else f"{gap:.3f} below its best, {rel * 100:.1f}% of it, rank {rank or '-'} "
                  f"of {len(ok)})"), same or gap <= EQUAL_TOL),
              (f"same pair as the exhaustive dense-flow version of the same scoring on {name_x}, or one of equal "
               f"score (within {EQUAL_TOL}; " + ("same pair)" if same_full else f"{gap_full:.3f} below its best)"),
               same_full or gap_full <= EQUAL_TOL)]
    for text, passed in checks:
        if passed is not None:                                      # None: not measured (--skip-long)
            print(f"  [{'met' if passed else 'NOT met'}] {text}")
    print(f"total benchmark time {time.perf_counter() - t_start:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
