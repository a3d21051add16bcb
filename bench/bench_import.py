"""Benchmark of the Gaussian splat import into Blender (prints figures; not a test).

    .venv/bin/python bench/bench_import.py                  # 1,000,000 Gaussians, SH degree 3
    .venv/bin/python bench/bench_import.py --count 200000 --sh-degree 0

Writes a random splat PLY with ``write_gaussians`` in a temporary folder (not timed), then times, in one
process: ``read_gaussians`` alone, and ``import_gaussians`` for the ELLIPSOIDS and the POINTS display, each
including one evaluation of the object (``evaluated_depsgraph_get`` + ``evaluated_get``: what the viewport
needs before it can draw). The second import of the same file replaces the first, as re-import does, so the
removal of the earlier object is in the second figure. Target: under 5 s for a million Gaussians. The import
includes the Solid shading's colour palette (``colour_palette``), also timed alone on the file's colours with its
colour error (Oklab distance: 0.01 is about one just-noticeable difference).

Then the export: an import with Keep File Values (``keep_sh``: every SH coefficient and the file's stored
opacity, scale and rotation as attributes; timed, without evaluation), and ``export_gaussians`` of that object
to a new PLY, every value bit for bit (checked against the source file after the timing). Target: at most 3 s
for a million Gaussians at SH degree 3.
"""
from __future__ import annotations

import argparse
import os
import resource
import shutil
import tempfile
import time
from pathlib import Path

_TMP = Path(tempfile.mkdtemp(prefix="cipher_bench_"))
os.environ.setdefault("BLENDER_USER_RESOURCES", str(_TMP / "blender-user"))

import numpy as np  # noqa: E402

from cipher.cipher_addon.core.io import ply  # noqa: E402
from cipher.cipher_addon.core.io.gaussians import Gaussians  # noqa: E402
from cipher.cipher_addon.core.io.gaussians_ply import read_gaussians, write_gaussians  # noqa: E402


def random_gaussians(n: int, sh_degree: int, seed: int = 0) -> Gaussians:
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(n, 4)).astype(np.float32)
    k = (sh_degree + 1) ** 2
    return Gaussians(means=rng.normal(size=(n, 3)).astype(np.float32),
                     scales=rng.uniform(0.002, 0.02, (n, 3)).astype(np.float32),
                     rotations=q / np.linalg.norm(q, axis=1, keepdims=True),
                     opacities=rng.uniform(0.01, 1.0, n).astype(np.float32),
                     sh=(rng.normal(size=(n, k, 3)) * 0.3).astype(np.float32))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--count", type=int, default=1_000_000)
    ap.add_argument("--sh-degree", type=int, default=3)
    args = ap.parse_args()

    import bpy

    from cipher.cipher_addon.blender.export_gaussians import export_gaussians
    from cipher.cipher_addon.blender.import_gaussians import ImportOptions, import_gaussians
    from cipher.cipher_addon.core.splats.display import colour_palette, oklab_from_linear, srgb_to_linear

    try:
        path = _TMP / "splats.ply"
        write_gaussians(path, random_gaussians(args.count, args.sh_degree))
        print(f"{args.count:,} Gaussians, SH degree {args.sh_degree}, file {path.stat().st_size / 1e6:.0f} MB; "
              f"Blender {bpy.app.version_string}, {os.cpu_count()} CPUs")
        bpy.ops.wm.read_factory_settings(use_empty=True)

        t = time.perf_counter()
        srgb = read_gaussians(path).colours
        print(f"  read_gaussians alone            {time.perf_counter() - t:6.2f} s")
        t = time.perf_counter()
        palette, entries = colour_palette(srgb)
        t_palette = time.perf_counter() - t
        error = np.linalg.norm(oklab_from_linear(palette)[entries] - oklab_from_linear(srgb_to_linear(srgb)), axis=1)
        print(f"  colour_palette alone            {t_palette:6.2f} s  ({len(palette)} colours, Oklab error mean "
              f"{error.mean():.3f}, 95th percentile {np.percentile(error, 95):.3f})")
        for display in ("ELLIPSOIDS", "POINTS"):
            t = time.perf_counter()
            result = import_gaussians(path, ImportOptions(display=display))
            t_import = time.perf_counter() - t
            depsgraph = bpy.context.evaluated_depsgraph_get()
            result.object.evaluated_get(depsgraph)
            total = time.perf_counter() - t
            print(f"  import {display:<10} + evaluation {total:6.2f} s  (import {t_import:.2f} s, evaluation "
                  f"{total - t_import:.2f} s)  {result.count / total / 1e6:.2f} M Gaussians/s")
        t = time.perf_counter()
        result = import_gaussians(path, ImportOptions(keep_sh=True))
        print(f"  import keeping the file's values  {time.perf_counter() - t:6.2f} s  (no evaluation)")
        t = time.perf_counter()
        export_gaussians(result.object, _TMP / "exported.ply")
        total = time.perf_counter() - t
        print(f"  export_gaussians                {total:6.2f} s  {result.count / total / 1e6:.2f} M Gaussians/s  "
              f"(target <= 3 s for 1M at SH degree 3)")
        src, out = ply.read_vertices(path)[0], ply.read_vertices(_TMP / "exported.ply")[0]
        exact = all(np.array_equal(src[name].view(np.uint32), out[name].view(np.uint32)) for name in src.dtype.names)
        print(f"  exported file bit-identical to the source: {exact}")
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6
        print(f"  peak memory (resident) {peak:.1f} GB")
    finally:
        shutil.rmtree(_TMP, ignore_errors=True)


if __name__ == "__main__":
    main()
