"""Every command of the README, run in order in a scratch copy of the repository, as a new user would (issue 21).

The README's ``sh`` blocks are run line by line with bash, its ``python`` blocks with this Python, one test each,
in the README's order, all in one scratch folder: a copy of the tracked files with ``.venv`` (and the OpenCV
``wheels/`` that ``make addon`` bundles) linked to this checkout's. A command that is the same as one run before is
not repeated (it would find its own output). The stand-ins in ``tests/readme/`` (a user's model in
``python my_lsm.py ...``) are copied into the scratch folder first.

HTML comments above a block (after the block before it) mark its commands that need it, one line each, naming the
command by how it starts (the start of exactly one of the block's lines; ``test_markers_name_readme_commands``
checks it, and that no marker is misspelt):

    <!-- readme-test: `make test` skip: it runs every test, this one among them -->   never run here, and why
    <!-- readme-test: `blender` needs blender -->          run only where a `blender` executable is on PATH
    <!-- readme-test: `.venv/bin/cipher synth --out data/many` small: --scenes 20 -->   run with these documented
                                                                                       flags added (sizes made small)
"""
from __future__ import annotations

import re
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
STAND_INS = Path(__file__).resolve().parent / "readme"
MARKER = re.compile(r"<!-- readme-test: `(?P<start>[^`]+)` (?P<action>skip|needs|small):? (?P<value>.+?) -->")
COMMENT = re.compile(r"""^(?P<command>(?:[^#"']|"[^"]*"|'[^']*')*?)\s*(?:#.*)?$""")
"""A shell line -> its command without the trailing comment (a ``#`` outside quotes)."""


@dataclass
class Command:
    text: str
    """the command as the README writes it (a python block: its whole code)"""
    language: str
    """sh or python"""
    section: str
    """the README heading above it"""
    markers: dict[str, str] = field(default_factory=dict)
    """action -> value of the markers that name it"""


@dataclass
class Block:
    """A fenced block of the README and the markers above it (``MARKER``'s groups)."""
    language: str
    section: str
    lines: list[str]
    markers: list[dict]


def readme_blocks(text: str) -> list[Block]:
    """The README's ``sh`` and ``python`` fenced blocks in order, each with the markers just before it."""
    blocks, pending, section, fence = [], [], "", None
    for line in text.splitlines():
        if fence is not None:
            if line.startswith("```"):
                blocks.append(fence)
                fence = None
            else:
                fence.lines.append(line)
        elif line.startswith("```"):
            fence, pending = Block(line[3:].strip(), section, [], pending), []
        elif MARKER.fullmatch(line.strip()):
            pending.append(MARKER.fullmatch(line.strip()).groupdict())
        elif line.startswith("#"):
            section = line.lstrip("# ").strip()
    return [b for b in blocks if b.language in ("sh", "python")]              # not the layout diagram


def commands(blocks: list[Block]) -> list[Command]:
    """Every command of the blocks, with its markers: a python block is one, a shell block one per line."""
    out = []
    for block in blocks:
        if block.language == "python":
            out.append(Command("\n".join(block.lines), "python", block.section))
            continue
        for line in block.lines:
            command = COMMENT.match(line.strip()).group("command")
            if command:
                marks = {m["action"]: m["value"] for m in block.markers if command.startswith(m["start"])}
                out.append(Command(command, "sh", block.section, marks))
    return out


BLOCKS = readme_blocks(README.read_text())
COMMANDS = commands(BLOCKS)


def test_markers_name_readme_commands():
    """Each marker names the start of exactly one command of its block, and every stand-in is used."""
    for line in README.read_text().splitlines():
        assert "readme-test" not in line or MARKER.fullmatch(line.strip()), f"malformed marker: {line}"
    for block in BLOCKS:
        lines = [COMMENT.match(line.strip()).group("command") for line in block.lines]
        for marker in block.markers:
            matches = [line for line in lines if line.startswith(marker["start"])]
            assert len(matches) == 1, f"marker {marker} in '{block.section}' names {len(matches)} commands"
            if marker["action"] == "needs":
                assert re.fullmatch(r"[\w.-]+", marker["value"]), f"needs takes a program's name: {marker}"
    used = " ".join(c.text for c in COMMANDS)
    for stand_in in STAND_INS.iterdir():
        if stand_in.suffix == ".py":
            assert f"python {stand_in.name} " in used, f"{stand_in} stands in for no README command"
    assert len(COMMANDS) > 20 and any(c.language == "python" for c in COMMANDS)


# ---------------------------------------------------------------------------------------------- running them
@pytest.fixture(scope="module")
def scratch(tmp_path_factory) -> dict:
    """The scratch folder (a copy of the tracked files, ``.venv`` and ``wheels`` linked) and what ran in it."""
    folder = tmp_path_factory.mktemp("readme")
    tracked = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, text=True, check=True)
    for name in filter(None, tracked.stdout.split("\0")):
        if (ROOT / name).is_file():
            (folder / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / name, folder / name)           # the times too, so make sees the venv up to date
    (ROOT / "wheels").mkdir(exist_ok=True)
    for name in (".venv", "wheels"):
        (folder / name).symlink_to(ROOT / name, target_is_directory=True)
    for stand_in in STAND_INS.glob("*.py"):
        shutil.copy2(stand_in, folder / stand_in.name)
    return {"folder": folder, "ran": {}, "failed": None}


def _why_not_run(index: int) -> str | None:
    """Why the README's command ``index`` is not run here, or None."""
    cmd = COMMANDS[index]
    if "skip" in cmd.markers:
        return cmd.markers["skip"]
    if "needs" in cmd.markers and shutil.which(cmd.markers["needs"]) is None:
        return f"needs a `{cmd.markers['needs']}` executable on PATH"
    earlier = [i for i in range(index) if COMMANDS[i].text == cmd.text]
    if earlier:
        return f"the same command ran above, in '{COMMANDS[earlier[0]].section}'"
    return None


def _run(index: int, scratch: dict) -> None:
    """Run the README's command ``index`` in the scratch folder (once); AssertionError with its output if it fails."""
    cmd, folder = COMMANDS[index], scratch["folder"]
    if index in scratch["ran"] or _why_not_run(index) is not None:
        return
    if scratch["failed"] is not None:
        pytest.fail(f"not run: an earlier README command failed: {scratch['failed']}")
    if cmd.text.startswith("make "):
        # Up to date, make leaves the linked .venv alone; else it would rebuild it from this scratch copy.
        stale = subprocess.run(["make", "-q", ".venv/bin/cipher"], cwd=folder).returncode
        assert stale == 0, ".venv is older than pyproject.toml: run `make setup` first"
    if cmd.language == "python":
        script = folder / f"readme_{index}.py"
        script.write_text(cmd.text + "\n")
        argv = [sys.executable, str(script)]
    else:
        argv = ["bash", "-c", " ".join([cmd.text, cmd.markers.get("small", "")]).strip()]
    clock = time.perf_counter()
    done = subprocess.run(argv, cwd=folder, capture_output=True, text=True, timeout=1800)
    scratch["ran"][index] = time.perf_counter() - clock
    output = (done.stdout + done.stderr)[-4000:]
    if done.returncode != 0 or "Traceback" in output:
        scratch["failed"] = argv[-1]
        pytest.fail(f"`{argv[-1]}` exited with {done.returncode}:\n{output}")
    print(f"{scratch['ran'][index]:.1f} s: {argv[-1]}")


@pytest.mark.slow
@pytest.mark.parametrize("index", range(len(COMMANDS)),
                         ids=[f"{i:02d} {c.text.splitlines()[0][:70]}" for i, c in enumerate(COMMANDS)])
def test_readme_command(index, scratch):
    """The README's command ``index`` runs (after the ones before it) and exits 0 without a traceback."""
    for earlier in range(index):
        _run(earlier, scratch)
    why = _why_not_run(index)
    if why is not None:
        pytest.skip(f"README '{COMMANDS[index].section}': `{COMMANDS[index].text}`: {why}")
    _run(index, scratch)
