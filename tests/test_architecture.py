"""The rooms of the package and the one-way arrows between them.

Each module belongs to a room (the longest prefix in `ROOMS`); a module may import
from its own room and from the rooms its room lists. JAX and its libraries appear in
the fitting room's bridge and solvers alone, and no module imports another module's
private name (`_name`) or a private module of another package.
"""

import ast
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parent.parent
# The package's folders: `plugins/` is installed as `lumo.plugins`.
SOURCES = {"lumo": ROOT / "lumo", "lumo.plugins": ROOT / "plugins"}

FOUNDATION = ("lumo.errors", "lumo.io")
# room -> the rooms it may import from (its own included).
ROOMS = {
    "lumo.errors": (),
    "lumo.io": ("lumo.errors",),
    "lumo.models": (),
    "lumo.plugins": ("lumo.models", *FOUNDATION),
    "lumo.render": ("lumo.plugins", "lumo.models", *FOUNDATION),
    "lumo.fitting": ("lumo.render", "lumo.plugins", "lumo.models", *FOUNDATION),
    "lumo.batch": ("lumo.fitting", "lumo.render", *FOUNDATION),
    "lumo.studies": ("lumo.batch", "lumo.fitting", "lumo.render", "lumo.models",
                     *FOUNDATION),
    "lumo.cli": ("lumo.studies", "lumo.batch", "lumo.fitting", "lumo.render", *FOUNDATION),
    # The public surface: what `import lumo` offers.
    "lumo": ("lumo.fitting", "lumo.render", *FOUNDATION),
}
JAX = ("jax", "jaxlib", "optimistix", "equinox", "lineax")
JAX_ALLOWED = ("lumo.fitting.bridge", "lumo.fitting.solvers")


def modules() -> dict[str, pathlib.Path]:
    out = {}
    for package, folder in SOURCES.items():
        for path in folder.rglob("*.py"):
            parts = list(path.relative_to(folder).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            name = ".".join([package, *parts])
            if package == "lumo" and name.startswith("lumo.plugins"):
                continue
            out[name] = path
    return out


def room(module: str) -> str:
    return max((r for r in ROOMS if module == r or module.startswith(r + ".")), key=len)


def package_of(module: str, path: pathlib.Path) -> str:
    return module if path.name == "__init__.py" else module.rpartition(".")[0]


def imports(module: str, path: pathlib.Path):
    """`(line, imported module, imported name or None)` for every import in the file."""
    tree = ast.parse(path.read_text(), filename=str(path))
    package = package_of(module, path)
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield node.lineno, alias.name, None
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parent = package.split(".")
                base = ".".join(parent[:len(parent) - node.level + 1] + ([base] if base else []))
            for alias in node.names:
                yield node.lineno, base, alias.name


def violations(module: str, path: pathlib.Path) -> list[str]:
    out = []
    own = room(module)
    package = package_of(module, path)
    for line, target, name in imports(module, path):
        where = f"{path.relative_to(ROOT) if path.is_relative_to(ROOT) else path}:{line}"
        full = f"{target}.{name}" if name else target
        top = target.split(".")[0]
        if top in JAX and module not in JAX_ALLOWED:
            out.append(f"{where}: imports {target} (JAX belongs in {', '.join(JAX_ALLOWED)})")
        if top != "lumo":
            continue
        # `from lumo.render import backend` names a module: judge that module.
        imported = full if name and full in MODULES else target
        if imported != "lumo" or name is None:
            other = room(imported)
            if other != own and other not in ROOMS[own]:
                out.append(f"{where}: {own} imports {imported} ({other} is above it)")
        private = [part for part in imported.split(".") if part.startswith("_")
                   and not part.startswith("__")]
        if private and not imported.startswith(package + "."):
            out.append(f"{where}: imports the private module {imported}")
        if name and name.startswith("_") and imported != full and target != module:
            out.append(f"{where}: imports the private name {name} from {target}")
    return list(dict.fromkeys(out))


MODULES = modules()


def test_every_module_has_a_room():
    for module in MODULES:
        assert room(module) in ROOMS, module


@pytest.mark.parametrize("module", sorted(MODULES))
def test_imports_follow_the_arrows(module):
    assert violations(module, MODULES[module]) == []


def test_a_forbidden_arrow_is_caught(tmp_path):
    """The rules above fail on what they forbid: an arrow up, JAX in the rendering
    room, a private name and a private module imported from elsewhere."""
    path = tmp_path / "renderer.py"
    path.write_text("import jax\n"
                    "from lumo.fitting.problem import Problem\n"
                    "from lumo.fitting.params import _fold\n"
                    "from lumo.plugins._mixture import shares\n")
    found = violations("lumo.render.renderer", path)
    assert len(found) == 5, found
    assert any("imports jax" in v for v in found)
    assert any("lumo.fitting.problem" in v and "above" in v for v in found)
    assert any("lumo.fitting.params" in v and "above" in v for v in found)
    assert any("private name _fold" in v for v in found)
    assert any("private module lumo.plugins._mixture" in v for v in found)


def test_import_lumo_loads_neither_the_solvers_nor_jax():
    """`import lumo` reads and checks fit files without the solvers (the fit file's
    names are the schema's) and without JAX."""
    import subprocess
    import sys

    code = ("import sys, lumo; loaded = [m for m in ('lumo.fitting.solvers', 'jax') "
            "if m in sys.modules]; assert not loaded, loaded")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
