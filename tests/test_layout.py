"""The layout's rule, read from the source: every import points down (the README's Layout section)."""
import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CORE_LAYERS = ("base", "io", "geometry", "selection", "splats", "evaluation", "semantics", "run", "mapping")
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


TESTS = ROOT / "tests"
NEEDS_BLENDER = ("cipher.synth", "cipher.experiments", "cipher.cipher_addon.blender", *sorted(BLENDER_ONLY))
"""Modules that load Blender: the generator, the experiments (they use it), the add-on and Blender's own."""
BLENDER_HELPERS = {"dataset_helpers", "blender_helpers"}
"""Test helpers that need Blender (blender_helpers reads Blender's data, though it imports no bpy itself); any
other helper in tests/ that imports one of NEEDS_BLENDER, or one of these, is found from its source."""


def _absolute_imports(path: Path):
    """(line, dotted name) of every absolute import in ``path`` (``from cipher import synth`` -> cipher.synth), and
    of every ``importorskip`` or ``import_module`` of a constant name."""
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield node.lineno, a.name
        elif isinstance(node, ast.ImportFrom) and not node.level:
            for a in node.names:
                yield node.lineno, f"{node.module}.{a.name}"
        elif isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant):
            name = node.func.attr if isinstance(node.func, ast.Attribute) else getattr(node.func, "id", "")
            if name in ("importorskip", "import_module") and isinstance(node.args[0].value, str):
                yield node.lineno, node.args[0].value


def _loads_blender(name: str, helpers: set[str]) -> bool:
    """Whether importing the dotted ``name`` loads Blender: one of NEEDS_BLENDER or inside one, or a helper."""
    return name.split(".")[0] in helpers or any(name == m or name.startswith(m + ".") for m in NEEDS_BLENDER)


def _blender_helpers() -> set[str]:
    """BLENDER_HELPERS and every helper module in tests/ that imports Blender, directly or through another."""
    sources = {p.stem: p for p in TESTS.glob("*.py") if not p.stem.startswith("test_") and p.stem != "conftest"}
    found = set(BLENDER_HELPERS)
    while True:
        more = {stem for stem, p in sources.items() if stem not in found
                and any(_loads_blender(name, found) for _, name in _absolute_imports(p))}
        if not more:
            return found
        found |= more


def test_core_tests_need_neither_blender_nor_the_generator():
    """tests/core/ (and the conftest.py above it) imports no generator, no Blender module and no test helper that
    does: the core's tests run without bpy; what needs the generator's truth lives in tests/generated/."""
    helpers = _blender_helpers()
    wrong = []
    for path in [TESTS / "conftest.py", *sorted((TESTS / "core").rglob("*.py"))]:
        for line, name in _absolute_imports(path):
            if _loads_blender(name, helpers):
                wrong.append(f"{path.relative_to(ROOT)}:{line} imports {name}")
    assert not wrong, "\n".join(wrong)


def test_every_package_is_installed():
    """pyproject.toml lists the packages one by one: a package missing there is missing from a wheel."""
    import tomllib

    listed = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    found = {"cipher"} | {"cipher." + ".".join(p.parent.relative_to(ROOT).parts)
                          for folder in ("cipher_addon", "synth", "experiments")
                          for p in (ROOT / folder).rglob("__init__.py")}
    assert listed == found, (sorted(found - listed), sorted(listed - found))
