"""The layout's rule, read from the source: every import points down (the README's Layout section)."""
import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CORE_LAYERS = ("base", "io", "geometry", "selection", "splats", "evaluation", "semantics", "run")
"""The core's packages, lowest first: each may import only from itself and those before it."""
MAY_IMPORT = {
    "core": {"core"},
    "synth": {"core", "synth"},
    "experiments": {"core", "synth", "experiments"},
    "blender": {"core", "synth", "blender"},
    "cli": {"core", "synth", "experiments", "cli"},
}
"""Which parts of the package each part may import."""
BLENDER_ONLY = {"bpy", "mathutils", "bpy_extras", "gpu", "bmesh", "OpenImageIO"}


def _part(module: tuple[str, ...]) -> str | None:
    """The part of the package ('core', 'synth', ...) a module (its path parts below the root) belongs to."""
    if module[:2] == ("cipher_addon", "core"):
        return "core"
    if module[:2] in (("cipher_addon", "blender"), ("cipher_addon", "cli")):
        return module[1]
    return module[0] if module[0] in ("synth", "experiments") else None


def _imports(path: Path):
    """(line, imported module as path parts below the root, or the top-level name of an absolute import)."""
    here = path.relative_to(ROOT).with_suffix("").parts
    package = here[:-1]
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.level:
            base = package[: len(package) - (node.level - 1)]
            target = base + tuple((node.module or "").split(".")) if node.module else base
            targets = [target] if node.module else [target + (a.name,) for a in node.names]
            for t in targets:
                yield node.lineno, t, None
        elif isinstance(node, ast.ImportFrom):
            yield node.lineno, None, node.module.split(".")[0]
        elif isinstance(node, ast.Import):
            for a in node.names:
                yield node.lineno, None, a.name.split(".")[0]


def _sources():
    for folder in ("cipher_addon", "synth", "experiments"):
        yield from sorted((ROOT / folder).rglob("*.py"))


def test_every_import_points_down():
    wrong = []
    for path in _sources():
        here = path.relative_to(ROOT).with_suffix("").parts
        part = _part(here)
        if part is None:
            continue
        for line, target, top in _imports(path):
            where = f"{path.relative_to(ROOT)}:{line}"
            if top is not None:
                if part in ("core", "experiments") and top in BLENDER_ONLY:
                    wrong.append(f"{where} imports {top}")
                if top == "cipher":
                    wrong.append(f"{where}: absolute import of cipher (imports inside the package are relative)")
                continue
            other = _part(target)
            if other is not None and other not in MAY_IMPORT[part]:
                wrong.append(f"{where}: {part} imports {'.'.join(target)}")
            if part == other == "core" and len(here) > 3 and len(target) > 2:
                mine, theirs = CORE_LAYERS.index(here[2]), CORE_LAYERS.index(target[2])
                if theirs > mine:
                    wrong.append(f"{where}: core.{here[2]} imports core.{target[2]}, a layer above it")
    assert not wrong, "\n".join(wrong)


def test_every_core_module_sits_in_a_layer():
    core = ROOT / "cipher_addon" / "core"
    stray = [p.name for p in core.glob("*.py") if p.name != "__init__.py"]
    layers = sorted(p.name for p in core.iterdir() if p.is_dir() and (p / "__init__.py").is_file())
    assert not stray and layers == sorted(CORE_LAYERS)
