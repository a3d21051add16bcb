"""`cipher ablation`: the pair-selection ablation of the paper's Table 2 on generated culverts, with a COLMAP peer.

Interrupting (Ctrl-C) keeps every finished run; the same command resumes where it stopped. ``--shard I/N`` runs
one share of the scenes (one machine of N), ``--merge`` joins the shares' folders into the whole table."""
from __future__ import annotations

import argparse
from pathlib import Path

from ...experiments.ablation.config import PATHS, AblationConfig
from ...experiments.ablation.definitions import SUCCESS_DEFINITION
from ...experiments.colmap_peer import SUCCESS_DEFINITION as COLMAP_SUCCESS_DEFINITION
from ..core.base.errors import ConfigError
from ..core.base.fields import field_docs
from ..core.base.progress import ProgressBar
from ..core.base.shard import SHARD_HELP, parse_shard


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, required=True,
                        help="output folder (the same arguments resume in it; other arguments are refused)")
    parser.add_argument("--scenes", type=int, help=_help("scenes"))
    parser.add_argument("--quick", action="store_true", help=_help("quick"))
    parser.add_argument("--paths", choices=PATHS, default="inspection", help=_help("paths"))
    parser.add_argument("--no-colmap", action="store_true", help="skip the COLMAP peer")
    parser.add_argument("--seed", type=int, default=0, help="scene k uses seed + k")
    parser.add_argument("--resolution", help=_help("resolution"))
    parser.add_argument("--frames", type=int, help=_help("frames"))
    parser.add_argument("--engine", choices=("workbench", "cycles"), default="workbench", help=_help("engine"))
    parser.add_argument("--degrade", help=_help("degrade"))
    parser.add_argument("--refine-steps", type=int, help=_help("refine_steps"))
    parser.add_argument("--colmap-scenes", type=int, help=_help("colmap_scenes"))
    parser.add_argument("--shard", default="0/1", help=SHARD_HELP + "; each share into its own --out")
    parser.add_argument("--merge", type=Path, nargs="+", metavar="SHARE_DIR",
                        help="join the --out folders of every share of one ablation (all finished) into the "
                             "whole table in --out; the settings are the shares' own")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")

SETTINGS = ("scenes", "quick", "paths", "no_colmap", "seed", "resolution", "frames", "engine", "degrade", "refine_steps",
            "colmap_scenes")
"""The flags that choose the ablation's settings (refused with --merge, which reads the shares')."""


def _help(name: str) -> str:
    """The help of ``AblationConfig.<name>``: its docstring (argparse-escaped)."""
    return field_docs(AblationConfig)[name].replace("%", "%%")


def run(args: argparse.Namespace) -> int:
    from ...experiments.ablation.runs import merge_ablation, run_ablation

    if args.merge:
        defaults = _defaults()
        given = [f"--{k.replace('_', '-')}" for k in (*SETTINGS, "shard") if getattr(args, k) != defaults[k]]
        if given:
            raise ConfigError(f"--merge reads the settings from the shares; leave out {', '.join(given)}")
        result = merge_ablation(args.out, args.merge)
        print(f"merged {len(args.merge)} shares: {len(result.scenes)} scenes, {result.reused} runs")
        return _report(result)
    shard = parse_shard(args.shard)
    cfg = AblationConfig(scenes=args.scenes, quick=args.quick, paths=args.paths, seed=args.seed, resolution=args.resolution,
                         frames=args.frames, engine=args.engine, degrade=args.degrade,
                         refine_steps=args.refine_steps, colmap=not args.no_colmap,
                         colmap_scenes=args.colmap_scenes)
    print(SUCCESS_DEFINITION)
    if cfg.colmap:
        print(COLMAP_SUCCESS_DEFINITION)
    result = run_ablation(args.out, cfg, progress=None if args.quiet else ProgressBar(), shard=shard)
    print()
    if shard.count > 1:
        print(f"share {shard}: {len(result.scenes)} of the scenes; join the shares with --merge")
    return _report(result, times=True)


def _defaults() -> dict:
    """The default of every settings flag and of --shard."""
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    return {k: parser.get_default(k) for k in (*SETTINGS, "shard")}


def _report(result, times: bool = False) -> int:
    """Print the table, the claim and (``times``) this call's runs and time."""
    from ...experiments.ablation.tables import main_table, verdict

    print(main_table(result.rows, result.lpips_note).strip())
    print("\nThe paper's claim:")
    for line in result.claim:
        print(f"- {line['part']}: {verdict(line['holds'])} — {line['text']}")
    t = result.timings
    if times:
        print(f"\n{result.ran} runs done now, {result.reused} reused; {result.time_s:.1f} s in this call "
              f"(generation {t['generation_s_total']:.1f} s, runs {t['runs_s_total']:.1f} s in all)")
    print(f"table: {result.table_md}\ncsv: {result.table_csv}\nplot: {result.plot}")
    return 0
