"""`cipher synth`: generate culvert datasets. Also runs inside Blender:
``blender -b --python-exit-code 1 --python synth/cli.py -- --out DIR ...``"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

if __package__ in (None, ""):  # run as a script (by a Blender executable): import the repository as `cipher`
    import importlib.util

    _root = Path(__file__).resolve().parent.parent
    _spec = importlib.util.spec_from_file_location("cipher", _root / "__init__.py",
                                                   submodule_search_locations=[str(_root)])
    sys.modules["cipher"] = _module = importlib.util.module_from_spec(_spec)
    _spec.loader.exec_module(_module)
    __package__ = "cipher.synth"
    _missing = [name for name, module in (("opencv-python-headless", "cv2"), ("av", "av"))
                if importlib.util.find_spec(module) is None]
    if _missing:  # Blender's own Python ships numpy only
        print(f"cipher synth: error: this Python ({sys.executable}) lacks {', '.join(_missing)}; install them "
              f"into it with: {sys.executable} -m pip install numpy==1.26.4 opencv-python-headless==4.11.0.86 "
              f"av==18.1.1", file=sys.stderr)
        sys.exit(2)

from ..cipher_addon.core.base.errors import ConfigError, run_cli_command  # noqa: E402
from ..cipher_addon.core.base.progress import ProgressBar  # noqa: E402
from ..cipher_addon.core.base.shard import SHARD_HELP, parse_shard  # noqa: E402
from .config import SceneConfig, flat_fields, with_overrides  # noqa: E402

ALIASES = {"corrosion_patches": ["--corrosion"], "trajectory": ["--path"]}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", required=True, type=Path, help="dataset folder (with --scenes: parent folder)")
    parser.add_argument("--config", type=Path, help="JSON of parameters (e.g. the 'config' of a scene.json); "
                                                    "flags override it")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing dataset of other settings "
                                                                 "(never a folder that is not a dataset)")
    parser.add_argument("--truth-init-points", action="store_true",
                        help="name gt_points.ply, the TRUE surface, as transforms.json's ply_file_path, where "
                             "nerfstudio's splatfacto takes its initial points from: ground truth handed to the "
                             "method trained on the dataset (off by default)")
    parser.add_argument("--scenes", type=int, default=None, help="generate M scenes, seeds SEED..SEED+M-1, "
                                                                 "in OUT/scene_0000 ...")
    parser.add_argument("--shard", default="0/1", help="with --scenes, " + SHARD_HELP)
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    for section, name, f in flat_fields():
        typ = str(f.type)
        flags = ["--" + name.replace("_", "-")] + ALIASES.get(name, [])
        kwargs = {"dest": name, "default": None, "help": f.metadata["help"].replace("%", "%%")}
        if "bool" in typ:
            parser.add_argument(*flags, action=argparse.BooleanOptionalAction, **kwargs)
            continue
        kind = int if "int" in typ and "float" not in typ else float if "float" in typ else str
        parser.add_argument(*flags, type=kind, choices=f.metadata.get("choices"), **kwargs)


def config_from_args(args: argparse.Namespace) -> SceneConfig:
    base = SceneConfig()
    if args.config is not None:
        try:
            data = json.loads(args.config.read_text())
        except (OSError, json.JSONDecodeError) as e:
            raise ConfigError(f"--config {args.config}: {e}") from None
        base = SceneConfig.from_dict(data.get("config", data))
    return with_overrides(base, {name: getattr(args, name) for _, name, _ in flat_fields()})


def run(args: argparse.Namespace) -> int:
    from .dataset import generate
    from .config import validate

    config = config_from_args(args)
    validate(config)  # before anything is rendered
    progress = None if args.quiet else ProgressBar()
    if args.scenes is None:
        ds = generate(config, args.out, overwrite=args.overwrite, progress=progress,
                      truth_init_points=args.truth_init_points)
        print(f"dataset: {ds.path} ({len(ds.poses)} frames)")
        return 0
    if args.scenes < 1:
        raise ConfigError(f"--scenes must be at least 1, got {args.scenes}")
    shard = parse_shard(args.shard)
    for k in range(args.scenes):
        if k not in shard:
            continue
        scene_config = with_overrides(config, {"seed": config.seed + k})
        ds = generate(scene_config, args.out / f"scene_{k:04d}", overwrite=args.overwrite, progress=progress,
                      truth_init_points=args.truth_init_points)
        print(f"dataset {k + 1}/{args.scenes}: {ds.path}")
    return 0


def main(argv: list[str] | None = None) -> int:
    if argv is None:
        argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:]
    parser = argparse.ArgumentParser(prog="cipher synth", description=__doc__.splitlines()[0])
    add_arguments(parser)
    args = parser.parse_args(argv)
    return run_cli_command("cipher synth", lambda: run(args))

if __name__ == "__main__":
    sys.exit(main())
