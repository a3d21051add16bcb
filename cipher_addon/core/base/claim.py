"""Claiming an output folder for one piece of work, named by its fingerprint (a JSON-ready dict of the settings
that decide the outputs), so that the same work resumes there and other work is refused."""
from __future__ import annotations

import json
from collections.abc import Callable, Iterable
from pathlib import Path

from . import atomic
from .errors import OutputExistsError


def read_json(path: Path):
    """The data in the JSON file ``path`` (a fingerprint, a record); None when it is missing or unreadable
    (torn by a crash, not JSON)."""
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def differences(previous: dict, wanted: dict) -> list[str]:
    """Dotted paths of the settings that differ between two fingerprints, in key order; nested dicts are
    descended into, anything else (lists included) is compared whole."""
    changed = []
    for key in sorted(set(previous) | set(wanted), key=str):
        a, b = previous.get(key), wanted.get(key)
        if isinstance(a, dict) and isinstance(b, dict):
            changed += [f"{key}.{path}" for path in differences(a, b)]
        elif a != b:
            changed.append(str(key))
    return changed


def claim_folder(out: Path, marker: str, fingerprint: dict, *, what: str, remedy: str, overwrite: bool = False,
                 read: Callable[[Path], dict | None] = read_json, write: bool = True) -> bool:
    """Claim folder ``out`` for the work of ``fingerprint``; ``out / marker`` holds the fingerprint of the work
    there. -> True when ``out`` already holds this work (resume), False when it is claimed now.

    Refused (``OutputExistsError``, naming ``what``, e.g. "an ablation"): ``out`` is a file; the marker holds
    another fingerprint (the message lists the settings that differ, and the ``remedy``, e.g. the option to use)
    or cannot be read; ``out`` is not empty and has no marker: someone else's folder, refused even with
    ``overwrite`` (its message offers no option that would write there). ``overwrite``: another fingerprint is
    not refused (the caller removes what it replaces). ``read``: how the marker's fingerprint is read
    (default a JSON file). ``write``: the claim writes the marker as JSON now (creating ``out``); False: the work
    writes it itself later (a checkpoint), so a folder without one may hold this work's unfinished start and
    is not refused."""
    path = out / marker
    if out.exists() and not out.is_dir():
        raise OutputExistsError(f"{out} exists and is not a folder")
    if path.exists():
        previous = read(path)
        if previous == fingerprint:
            return True
        if not overwrite:
            changed = differences(previous, fingerprint) if isinstance(previous, dict) else []
            detail = f" (different: {', '.join(changed)})" if changed else ""
            raise OutputExistsError(f"{out} holds {what} made with other settings{detail}; {remedy}")
    elif write and out.exists() and any(out.iterdir()):
        raise OutputExistsError(f"{out} is not empty and is not {what} (it has no {marker}): nothing there is "
                                "replaced; choose a new or empty folder")
    if write:
        atomic.write_json(path, fingerprint)
    return False


def refuse_overwriting_inputs(out: Path, outputs: Iterable[str], inputs: Iterable[Path | None]) -> None:
    """``OutputExistsError`` when writing ``outputs`` (names of files or folders in folder ``out``) would replace
    one of ``inputs`` (None ignored) or mix with it: an input is one of those outputs or lies inside one, or is
    ``out`` itself. Refused whether or not overwriting was asked for: ``--overwrite`` replaces outputs, never
    inputs."""
    out = Path(out).resolve()
    targets = [out / name for name in outputs]
    for given in inputs:
        if given is None:
            continue
        path = Path(given).resolve()
        if path == out or any(path == t or t in path.parents for t in targets):
            raise OutputExistsError(f"{given} is an input, and writing the outputs into {out} would replace it or "
                                    "mix with it; choose another output folder")
