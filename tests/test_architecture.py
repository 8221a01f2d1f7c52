"""The rooms of the package and the one-way arrows between them.

Each module belongs to a room (the longest prefix in `ROOMS`); a module may import
from its own room and from the rooms its room lists. JAX and its libraries appear in
the fitting room's bridge and solvers alone, and no module imports another module's
private name (`_name`) or a private module of another package, nor reads one
(`module._name`, `getattr(x, "_name")`). Inside a room the imports make no circle.

What a room offers is its `__init__.py`: its docstring names every module of the
package, and nothing else, in a `Modules:` section (`docstring_map` gives the format),
and where it re-exports names they are its `__all__`. The README's Layout names them
too (`layout` gives its format).
"""

import ast
import itertools
import pathlib
import re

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


def room(module: str) -> str | None:
    """The longest room that `module` is in, or None: the room `lumo` is the package's
    `__init__` alone (a module `lumo.x` outside the rooms below it is in none)."""
    rooms = [r for r in ROOMS if module == r or (r != "lumo" and module.startswith(r + "."))]
    return max(rooms, key=len, default=None)


def package_of(module: str, path: pathlib.Path) -> str:
    return module if path.name == "__init__.py" else module.rpartition(".")[0]


def parse(path: pathlib.Path) -> ast.Module:
    return ast.parse(path.read_text(), filename=str(path))


def source(node: ast.ImportFrom, package: str) -> str:
    """The module a `from ... import` reads from, its dots resolved in `package`."""
    base = node.module or ""
    if node.level:
        parent = package.split(".")
        base = ".".join(parent[:len(parent) - node.level + 1] + ([base] if base else []))
    return base


def imports(module: str, path: pathlib.Path):
    """`(line, imported module, imported name or None)` for every import in the file,
    those inside functions included."""
    package = package_of(module, path)
    for node in ast.walk(parse(path)):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield node.lineno, alias.name, None
        elif isinstance(node, ast.ImportFrom):
            for alias in node.names:
                yield node.lineno, source(node, package), alias.name


def imported_module(target: str, name: str | None) -> str:
    """What an import names: `from lumo.render import backend` names a module."""
    full = f"{target}.{name}" if name else target
    return full if name and full in MODULES else target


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
        imported = imported_module(target, name)
        if imported != "lumo" or name is None:
            other = room(imported)
            if other is None:
                out.append(f"{where}: imports {imported}, which is in no room")
            elif own is not None and other != own and other not in ROOMS[own]:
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
    assert [m for m in MODULES if room(m) is None] == []
    # ... which a module outside them would fail: a stray file, a package of no room.
    assert room("lumo.stray") is None and room("lumo.newroom.thing") is None
    assert room("lumo") == "lumo" and room("lumo.fitting.bridge") == "lumo.fitting"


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


# The maps: each room's `__init__` and the README's Layout name the room's modules.

PACKAGES = {m: p for m, p in MODULES.items() if p.name == "__init__.py"}
MAP_ENTRY = re.compile(r"    ([A-Za-z_]\w*): \S")


def children(package: str) -> set[str]:
    """The names of a package's modules one level down, its subpackages included."""
    return {m.removeprefix(package + ".") for m in MODULES
            if m.startswith(package + ".") and "." not in m.removeprefix(package + ".")}


def docstring_map(path: pathlib.Path) -> tuple[list[str], list[str]]:
    """The modules an `__init__.py`'s docstring names, and the lines that break the format.

    The format: a line `Modules:` alone, then one line per module, four spaces, its name
    as Python imports it (`texture_fit`, `__main__`, a subpackage's `real`), a colon, a
    space and what it offers, up to the first blank line or the docstring's end.
    """
    lines = (ast.get_docstring(parse(path)) or "").splitlines()
    if "Modules:" not in lines:
        return [], ["no `Modules:` section"]
    names, bad = [], []
    for line in lines[lines.index("Modules:") + 1:]:
        if not line.strip():
            break
        match = MAP_ENTRY.match(line)
        if match:
            names.append(match.group(1))
        else:
            bad.append(line)
    return names, bad


def unmapped(named: list[str], package: str) -> dict[str, list[str]]:
    return {"not named": sorted(children(package) - set(named)),
            "no such module": sorted(set(named) - children(package)),
            "named twice": sorted({n for n in named if named.count(n) > 1})}


NOTHING_UNMAPPED = {"not named": [], "no such module": [], "named twice": []}


@pytest.mark.parametrize("package", sorted(PACKAGES))
def test_each_room_names_its_modules(package):
    named, bad = docstring_map(PACKAGES[package])
    assert bad == []
    assert unmapped(named, package) == NOTHING_UNMAPPED


def bound(tree: ast.Module) -> set[str]:
    """The names a module binds at its top level."""
    out = set()
    for node in tree.body:
        if isinstance(node, ast.Import | ast.ImportFrom):
            out |= {a.asname or a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
            out.add(node.name)
        elif isinstance(node, ast.Assign | ast.AnnAssign):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            out |= {n.id for t in targets for n in ast.walk(t) if isinstance(n, ast.Name)}
    return out


def reexported(package: str, tree: ast.Module) -> set[str]:
    """The public names, not modules, an `__init__` imports from behind it (its package's
    own modules) at its top level: what it offers."""
    out = set()
    for node in tree.body:
        if isinstance(node, ast.ImportFrom):
            target = source(node, package)
            if target.startswith(package + "."):
                out |= {a.asname or a.name for a in node.names
                        if imported_module(target, a.name) == target
                        and not (a.asname or a.name).startswith("_")}
    return out


def declared(tree: ast.Module) -> list[str] | None:
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(
                isinstance(t, ast.Name) and t.id == "__all__" for t in node.targets):
            return list(ast.literal_eval(node.value))
    return None


@pytest.mark.parametrize("package", sorted(PACKAGES))
def test_a_face_declares_what_it_offers(package):
    """Where a room's `__init__` re-exports names, `__all__` lists them, and every name in
    `__all__` is there."""
    tree = parse(PACKAGES[package])
    offered = declared(tree)
    if offered is None:
        assert reexported(package, tree) == set(), "re-exports without `__all__`"
        return
    assert sorted(set(offered)) == sorted(offered), "a name twice in `__all__`"
    assert sorted(set(offered) - bound(tree)) == [], "in `__all__`, not in the module"
    assert sorted(reexported(package, tree) - set(offered)) == [], "re-exported, not in `__all__`"


def layout() -> dict[str, str]:
    """The README's Layout: each path and its text.

    The format: in the `## Layout` section, a line of four spaces then a path (`lumo/io.py`,
    `lumo/render/`) starts an entry, and the lines indented further continue its text. A
    package's text names its modules after its first colon outside parentheses, separated
    by commas or "and", each with an optional note in parentheses; a subpackage may be
    written `real/`. The root package's modules each have an entry of their own.
    """
    section = (ROOT / "README.md").read_text().split("\n## Layout\n", 1)[1].split("\n## ")[0]
    entries: dict[str, str] = {}
    path = None
    for line in section.splitlines():
        if re.match(r"    \S", line):
            path, _, text = line.strip().partition(" ")
            entries[path] = text.strip()
        elif re.match(r"     +\S", line) and path is not None:
            entries[path] += " " + line.strip()
    return entries


def listed(text: str) -> list[str]:
    """The module names of a Layout entry's text (`layout` gives the format)."""
    depth, plain = 0, ""
    for char in text:
        depth += (char == "(") - (char == ")")
        plain += char if depth == 0 and char != ")" else ""
    if ":" not in plain:
        return []
    return [n.strip().rstrip("/") for n in re.split(r",|\band\b", plain.partition(":")[2])
            if n.strip()]


def folder(module: str) -> str:
    path = MODULES[module].relative_to(ROOT)
    return f"{path.parent.as_posix()}/" if path.name == "__init__.py" else path.as_posix()


def test_the_readme_layout_matches_the_code():
    entries = layout()
    assert [p for p in entries if not (ROOT / p).exists()] == [], "no such path"
    for package in PACKAGES:
        if package == "lumo":
            missing = {folder(f"lumo.{c}") for c in children("lumo")} - set(entries)
            assert sorted(missing) == [], "the root's modules without an entry"
        else:
            assert folder(package) in entries, f"{package} has no entry"
            named = listed(entries[folder(package)])
            assert unmapped(named, package) == NOTHING_UNMAPPED, folder(package)


# Circles: inside a room, no module imports one that imports it back, however far round.

def arrows_inside(own: str) -> dict[str, dict[str, int]]:
    """`module -> {module of the same room it imports: the line}`, the imports inside
    functions included (they only put a circle off until the call)."""
    out: dict[str, dict[str, int]] = {}
    for module, path in MODULES.items():
        if room(module) != own:
            continue
        for line, target, name in imports(module, path):
            imported = imported_module(target, name)
            if imported in MODULES and imported != module and room(imported) == own:
                out.setdefault(module, {}).setdefault(imported, line)
    return out


def circles(arrows: dict[str, dict[str, int]]) -> list[list[str]]:
    """The shortest circle through each module that has one, each circle once: a list
    of modules that starts and ends with the same one."""
    found = []
    for start in sorted(arrows):
        paths, seen = [[start]], {start}
        while paths:  # breadth first: the first way back is a shortest one
            path = paths.pop(0)
            step = sorted(arrows.get(path[-1], {}))
            if start in step:
                circle = path + [start]
                if not any(set(c) == set(circle) and len(c) == len(circle) for c in found):
                    found.append(circle)
                break
            for nxt in step:
                if nxt not in seen:
                    seen.add(nxt)
                    paths.append(path + [nxt])
    return found


def described(circle: list[str], arrows: dict[str, dict[str, int]]) -> str:
    return " -> ".join([circle[0]] + [f"{b} ({MODULES[a].relative_to(ROOT)}:{arrows[a][b]})"
                                      for a, b in itertools.pairwise(circle)])


@pytest.mark.parametrize("own", sorted(ROOMS))
def test_no_circle_inside_a_room(own):
    arrows = arrows_inside(own)
    assert [described(c, arrows) for c in circles(arrows)] == []


# Private names: no module reads another's `_name`, by attribute or by `getattr`.

ATTRIBUTE_CALLS = ("getattr", "hasattr", "setattr", "delattr")


def private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def dotted(node: ast.expr) -> str | None:
    if isinstance(node, ast.Name):
        return node.id
    if isinstance(node, ast.Attribute):
        base = dotted(node.value)
        return f"{base}.{node.attr}" if base else None
    return None


def private_reads(module: str, path: pathlib.Path) -> list[str]:
    """Where the file reads a private name of one of lumo's other modules
    (`backend._cache`, `lumo.render.backend._cache`), or any object's private attribute
    by name (`getattr(integrator, "_ambient_on")`; on `self` or `cls`, its own, allowed)."""
    tree = parse(path)
    package = package_of(module, path)
    # The names that imports bind to lumo's modules, anywhere in the file.
    aliases = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name.split(".")[0] == "lumo":
                    aliases[a.asname or "lumo"] = a.name if a.asname else "lumo"
        elif isinstance(node, ast.ImportFrom):
            for a in node.names:
                target = source(node, package)
                if imported_module(target, a.name) != target:
                    aliases[a.asname or a.name] = f"{target}.{a.name}"
    where = path.relative_to(ROOT) if path.is_relative_to(ROOT) else path
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and private(node.attr):
            base = dotted(node.value)
            head, _, rest = (base or "").partition(".")
            owner = ".".join(filter(None, [aliases.get(head), rest])) if head in aliases else None
            if owner in MODULES and owner != module:
                out.append(f"{where}:{node.lineno}: reads {owner}'s private {node.attr}")
        elif (isinstance(node, ast.Call) and isinstance(node.func, ast.Name)
              and node.func.id in ATTRIBUTE_CALLS and len(node.args) >= 2
              and isinstance(node.args[1], ast.Constant) and isinstance(node.args[1].value, str)
              and private(node.args[1].value)
              and not (isinstance(node.args[0], ast.Name) and node.args[0].id in ("self", "cls"))):
            out.append(f"{where}:{node.lineno}: {node.func.id} of the private "
                       f"{node.args[1].value} of {ast.unparse(node.args[0])}")
    return out


@pytest.mark.parametrize("module", sorted(MODULES))
def test_no_module_reads_another_modules_private_names(module):
    assert private_reads(module, MODULES[module]) == []


def test_the_faces_and_circles_rules_catch_what_they_forbid(tmp_path):
    """A map that names a missing module and leaves one out, a circle of three, and
    the private reads are caught; dunder names, one's own privates and other
    libraries' names are not."""
    init = tmp_path / "__init__.py"
    init.write_text('"""A room.\n\nModules:\n    backend: the variant.\n    targets: none.\n'
                    '    badly formed\n"""\n')
    named, bad = docstring_map(init)
    assert bad == ["    badly formed"]
    assert unmapped(named, "lumo.render")["no such module"] == ["targets"]
    assert "sums" in unmapped(named, "lumo.render")["not named"]
    assert listed("rendering: backend (variant, LLVM: check), scene and sums (Dr.Jit), "
                  "real/ (lumo real)") == ["backend", "scene", "sums", "real"]
    arrows = {"a": {"b": 1}, "b": {"c": 2}, "c": {"a": 3, "d": 4}, "d": {}}
    assert circles(arrows) == [["a", "b", "c", "a"]]
    assert circles({"a": {"b": 1}, "b": {}}) == []
    path = tmp_path / "sums.py"
    path.write_text("import os\nimport lumo.render.film\nfrom lumo.render import backend\n"
                    "from lumo.render import backend as b\n"
                    "backend._cache, b._cache, lumo.render.film._splat, backend.__name__\n"
                    "getattr(integrator, '_ambient_on'), getattr(self, '_own')\n"
                    "os._exit, getattr(x, '__len__')\n")
    found = private_reads("lumo.render.sums", path)
    assert len(found) == 4, found
    assert sum("lumo.render.backend's private _cache" in f for f in found) == 2
    assert any("lumo.render.film's private _splat" in f for f in found)
    assert any("getattr of the private _ambient_on of integrator" in f for f in found)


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
