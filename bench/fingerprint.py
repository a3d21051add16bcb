"""Fingerprint of a fixed set of runs, to show that a refactor left behaviour unchanged.

    python bench/fingerprint.py OUT [--compare BEFORE.json]

Runs through the `cipher` command (so the runs do not depend on the code's layout): a Workbench and a Cycles
dataset, a selection with its plot and exported pair, a reconstruction with refinement, an evaluation, a whole
`cipher run` and a quick ablation without COLMAP. Writes ``OUT/fingerprint.json``: the md5 of every output file
(the output folder's path in a file read as ``<OUT>``) and, for JSON files, the md5 of the file without its measured times (keys ending in ``seconds``, ``_s`` or named
``timings_s``, which differ from run to run). ``--compare`` lists the files whose content differs.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import shutil
import subprocess
import sys
from pathlib import Path

CIPHER = str(Path(sys.executable).with_name("cipher"))


def runs(out: Path):
    """The commands, in order (a generator: the reconstruction's frames exist once the selection ran)."""
    wb, cy = out / "workbench", out / "cycles"
    yield from [
        ["synth", "--out", str(wb), "--engine", "workbench", "--frames", "16", "--seed", "1"],
        ["synth", "--out", str(cy), "--frames", "3", "--seed", "2", "--resolution", "128x72"],
        ["select", str(wb), "--json", str(out / "sel.json"), "--plot", str(out / "sel.png"),
         "--export", str(out / "pair"), "--quiet"]]
    yield from [
        ["reconstruct", *sorted(str(p) for p in (out / "pair").glob("*.png")), "--out", str(out / "rec"),
         "--transforms", str(wb / "transforms.json"), "--refine-steps", "3", "--quiet"],
        ["run", str(wb), "--out", str(out / "run"), "--quiet"],
        ["ablation", "--out", str(out / "abl"), "--quick", "--scenes", "2", "--no-colmap", "--quiet"],
    ]


def _timeless(value):
    if isinstance(value, dict):
        return {k: _timeless(v) for k, v in value.items()
                if not (k in ("timings", "timings_s") or k.endswith("seconds") or k.endswith("_s"))}
    if isinstance(value, list):
        return [_timeless(v) for v in value]
    return value


def fingerprint(out: Path) -> dict[str, str]:
    prints = {}
    for path in sorted(p for p in out.rglob("*") if p.is_file() and p.name != "fingerprint.json"):
        data = path.read_bytes().replace(str(out).encode(), b"<OUT>")
        digest = hashlib.md5(data).hexdigest()
        if path.suffix == ".json":
            try:
                digest = hashlib.md5(json.dumps(_timeless(json.loads(data)), sort_keys=True).encode()).hexdigest()
            except ValueError:
                pass
        prints[str(path.relative_to(out))] = digest
    return prints


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", type=Path)
    parser.add_argument("--compare", type=Path, help="an earlier fingerprint.json")
    args = parser.parse_args()
    if args.out.exists():
        shutil.rmtree(args.out)
    args.out.mkdir(parents=True)
    for command in runs(args.out):
        print("cipher", " ".join(command), flush=True)
        subprocess.run([CIPHER, *command], check=True, stdout=subprocess.DEVNULL)
    prints = fingerprint(args.out)
    (args.out / "fingerprint.json").write_text(json.dumps(prints, indent=1))
    print(f"{len(prints)} files")
    if args.compare:
        before = json.loads(args.compare.read_text())
        differ = sorted(k for k in before.keys() | prints.keys() if before.get(k) != prints.get(k))
        for name in differ:
            print(f"differs: {name}")
        print(f"{len(prints) - len(differ)} of {len(before.keys() | prints.keys())} files identical")
    return 0


if __name__ == "__main__":
    sys.exit(main())
