"""The settings' flags, generated from the settings dataclasses, so that ``cipher select``, ``cipher reconstruct``
and ``cipher run`` take the same flag for the same setting and its help is the field's docstring.

A flag is the field's name with dashes (``t_baseline`` -> ``--t-baseline``). Where two sections share a name, the
first section in ``SECTIONS`` keeps it and the later one's flag starts with its prefix (``--recon-max-features``);
the dense-depth settings all start with ``--dense-``. ``--config FILE`` starts from a settings file
(``core/run/config.py``); flags given on the command line override it.
"""
from __future__ import annotations

import argparse
import dataclasses

from ..core.base.errors import ConfigError
from ..core.base.fields import field_docs, field_types
from ..core.geometry.dense import DenseConfig
from ..core.run.config import RunConfig, read_config
from ..core.selection.pairs import SelectionConfig
from ..core.splats.reconstruct import ReconstructConfig

SECTIONS = (("selection", SelectionConfig, "select-", ""), ("reconstruction", ReconstructConfig, "recon-", ""),
            ("dense", DenseConfig, "dense-", "dense-"), ("run", RunConfig, "run-", ""))
"""(section, its dataclass, prefix when its name is taken, prefix always) in order of precedence."""
METAVARS = {int: "N", float: "X", str: "TEXT"}


def _fields(cls: type) -> list[dataclasses.Field]:
    """The settings of a section: its fields that are not sections themselves."""
    return [f for f in dataclasses.fields(cls) if not dataclasses.is_dataclass(field_types(cls)[f.name])]


def _flags() -> dict[tuple[str, str], str]:
    """{(section, field): flag} over every section."""
    flags, taken = {}, set()
    for section, cls, prefix, always in SECTIONS:
        for f in _fields(cls):
            flag = "--" + (always + f.name).replace("_", "-")
            if flag in taken:
                flag = "--" + (prefix + f.name).replace("_", "-")
            flags[section, f.name] = flag
            taken.add(flag)
    return flags


def _numbers(text: str, count: int, flag: str) -> tuple[float, ...]:
    """``count`` comma-separated numbers; ``ConfigError`` naming ``flag`` otherwise."""
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        values = ()
    if len(values) != count:
        raise ConfigError(f"{flag} takes {count} comma-separated numbers, got {text!r}")
    return values


def add_config_arguments(parser: argparse.ArgumentParser, sections: tuple[str, ...]) -> None:
    """``--config`` and one flag per setting of ``sections`` (names from ``SECTIONS``), grouped by section."""
    parser.add_argument("--config", metavar="FILE", help="start from the settings of this file: a run's "
                        "config.json, a selection's JSON or a reconstruction.json (flags given here override it)")
    flags = _flags()
    for section, cls, _, _ in SECTIONS:
        if section not in sections:
            continue
        group = parser.add_argument_group(f"{section} settings")
        docs, types, choices = field_docs(cls), field_types(cls), getattr(cls, "CHOICES", {})
        for f in _fields(cls):
            flag, kind = flags[section, f.name], types[f.name]
            help_text = f"{docs.get(f.name, '')} (default {f.default})".replace("%", "%%")
            dest = f"{section}.{f.name}"
            if kind is bool:
                group.add_argument(flag, dest=dest, action=argparse.BooleanOptionalAction, default=None,
                                   help=help_text)
            elif getattr(kind, "__origin__", None) is tuple:
                group.add_argument(flag, dest=dest, default=None, metavar=",".join(["X"] * len(kind.__args__)),
                                   help=help_text)
            else:
                group.add_argument(flag, dest=dest, type=kind, default=None, choices=choices.get(f.name),
                                   metavar=None if f.name in choices else METAVARS[kind], help=help_text)


def config_from_args(args: argparse.Namespace) -> RunConfig:
    """The settings of a command line: ``--config``'s file (or the defaults), then every flag given, checked."""
    cfg = read_config(args.config) if args.config else RunConfig()
    parts = {"selection": cfg.selection, "reconstruction": cfg.reconstruction,
             "dense": cfg.reconstruction.dense, "run": cfg}
    classes = {section: cls for section, cls, _, _ in SECTIONS}
    for dest, value in vars(args).items():
        section, _, name = dest.partition(".")
        if name and value is not None and section in parts:
            kind = field_types(classes[section])[name]
            if getattr(kind, "__origin__", None) is tuple:
                value = _numbers(value, len(kind.__args__), _flags()[section, name])
            setattr(parts[section], name, value)
    try:
        cfg.validate()
    except ConfigError as e:
        raise ConfigError(f"{e} (from {args.config})" if args.config else str(e)) from None
    return cfg

