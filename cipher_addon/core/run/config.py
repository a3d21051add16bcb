"""The settings of a job, and settings files.

A settings file is a JSON object whose sections set the steps of a job; each section is optional and each field
left out keeps its default:
- ``selection``: the fields of ``selection.pairs.SelectionConfig``;
- ``reconstruction``: the fields of ``splats.reconstruct.ReconstructConfig`` (its ``dense``: ``DenseConfig``'s);
- ``run``: the fields of ``RunConfig`` that are not sections (``evaluate``, ``semantics``, ``segmenter``).
Every file CIPHER writes that records settings is a settings file: a selection's JSON (``cipher select --json``,
a run's ``selection.json``: section ``selection``), ``reconstruction.json`` (``reconstruction``) and a run's
``config.json`` (all three). Given back (``--config``, the add-on's Settings File) any of them repeats those
settings exactly. Other keys of those files are not settings and are ignored; an unknown field inside a section
is an error that names it.
"""
from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path

from ..base.errors import ConfigError, InputError
from ..base.fields import from_dict
from ..selection.pairs import SelectionConfig
from ..splats.reconstruct import ReconstructConfig

SECTIONS = ("selection", "reconstruction", "run")


@dataclass
class RunConfig:
    """Everything ``cipher run`` does, step by step."""
    selection: SelectionConfig = field(default_factory=SelectionConfig)
    reconstruction: ReconstructConfig = field(default_factory=ReconstructConfig)
    evaluate: bool = True
    """measure against the ground truth when the input is a generated dataset"""
    semantics: bool = True
    """segment the two frames (the shipped segmenter, or ``segmenter``), carry class probabilities and features
    into the Gaussians, list the defects (defects.json)"""
    segmenter: str | None = None
    """your own segmenter instead of the shipped one: "command {image} {out}" writing an (H, W, 9) .npy of class
    probabilities (the contract in core/semantics/segmenter.py)"""
    attempts: int = 3
    """pairs the informative method tries, best first, until one reconstructs; when none does the run ends in a
    refusal that lists them (a baseline method's pair is its definition: it is tried alone)"""

    def validate(self) -> None:
        self.selection.validate()
        self.reconstruction.validate()
        if self.attempts < 1:
            raise ConfigError(f"run.attempts must be at least 1, got {self.attempts}")

    def to_json(self) -> dict:
        """The settings file of this configuration (all three sections)."""
        run = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name not in SECTIONS}
        return {"selection": dataclasses.asdict(self.selection),
                "reconstruction": dataclasses.asdict(self.reconstruction), "run": run}


def from_json(data: dict) -> RunConfig:
    """A ``RunConfig`` from a settings file's JSON object (module docstring); ``ConfigError`` names a bad field."""
    run = data.get("run", {})
    if not isinstance(run, dict) or {"selection", "reconstruction"} & set(run):
        raise ConfigError("section run must be an object of the run's own settings")
    return from_dict(RunConfig, {**{k: data[k] for k in ("selection", "reconstruction") if k in data}, **run})


def read_config(path: str | Path) -> RunConfig:
    """The settings of a settings file (module docstring); ``InputError`` when it cannot be read as one."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except OSError as e:
        raise InputError(f"cannot read the settings file {path}: {e.strerror or e}") from None
    except ValueError as e:
        raise InputError(f"{path} is not a JSON settings file: {e}") from None
    if not isinstance(data, dict):
        raise InputError(f"{path}: a settings file holds a JSON object, got {type(data).__name__}")
    if not set(SECTIONS) & set(data):
        raise InputError(f"{path} holds no settings (none of the sections {', '.join(SECTIONS)})")
    try:
        return from_json(data)
    except ConfigError as e:
        raise ConfigError(f"{path}: {e}") from None
