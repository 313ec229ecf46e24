"""The package's shape: imports run down the package's levels (LEVELS) and have no cycle, lazy
in-function imports included; every module has a level; no function is defined twice or is over 80
lines.

The import graph is read from the source with ast, not from sys.modules: a lazy import inside a
function is an edge too, because calling that function needs the module it names.
"""
from __future__ import annotations

import ast
import functools
import hashlib
import io
import re
import tokenize
from pathlib import Path

PACKAGE = "fewshotgait"
ROOT = Path(__file__).resolve().parent.parent / PACKAGE


def module_name(path: Path, root: Path = ROOT) -> str:
    parts = path.relative_to(root.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def modules(root: Path = ROOT) -> dict[str, Path]:
    return {module_name(p, root): p for p in sorted(root.rglob("*.py"))}


def resolve_from(module: str, is_package: bool, node: ast.ImportFrom) -> str:
    """The absolute name of `from <dots><node.module> import ...` inside `module`."""
    if node.level == 0:
        return node.module or ""
    base = module.split(".") if is_package else module.split(".")[:-1]
    base = base[:len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def imports_of(module: str, path: Path, known: set[str]) -> set[str]:
    """The package's modules that `module` imports anywhere in its body."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    is_package = path.name == "__init__.py"
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name in known:
                    found.add(alias.name)
        elif isinstance(node, ast.ImportFrom):
            target = resolve_from(module, is_package, node)
            for alias in node.names:
                # `from . import model` names a submodule; `from . import __version__` the package.
                sub = f"{target}.{alias.name}"
                if sub in known:
                    found.add(sub)
                elif target in known:
                    found.add(target)
    found.discard(module)
    return found


def import_graph(root: Path = ROOT) -> dict[str, set[str]]:
    found = modules(root)
    return {name: imports_of(name, path, set(found)) for name, path in found.items()}


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle as [a, b, ..., a], or None (depth-first search with colours)."""
    colour = dict.fromkeys(graph, 0)  # 0 unvisited, 1 on the stack, 2 done
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        colour[node] = 1
        stack.append(node)
        for nxt in sorted(graph.get(node, ())):
            if colour.get(nxt) == 1:
                return stack[stack.index(nxt):] + [nxt]
            if colour.get(nxt) == 0:
                cycle = visit(nxt)
                if cycle:
                    return cycle
        stack.pop()
        colour[node] = 2
        return None

    for node in sorted(graph):
        if colour[node] == 0:
            cycle = visit(node)
            if cycle:
                return cycle
    return None


# The package's levels, lowest first. A module may import a module of a lower level, or of its own
# level only inside its own part (the first name after `fewshotgait.`): workflows may not import
# bench, nor util errors. Where the proposal puts two parts side by side but one imports the other,
# the importer stands a rung higher: model under engine (engine computes on model's parameters),
# training under config (the configuration types each method's settings by the class it declares).
LEVELS: list[tuple[str, ...]] = [
    ("util", "errors", "version"),
    ("settings",),  # typed settings sections: what every configuration table is made of
    ("data", "data.simulator"),
    ("model",),
    ("engine", "engine.fused"),
    ("training",),  # the Method interface and the procedures methods are made of
    ("method", "learners"),  # the interface under its first name; where the old learners module went
    ("config",),  # the typed configuration: sections, resolver, identities, upgrades
    ("results",),  # records, metrics, divergence and the run folder: below the harness and the reports
    ("harness",),
    ("report",),
    ("tuning",),
    ("workflows", "bench"),
    ("api", ""),  # "": the package itself, whose __init__ imports api lazily
    ("cli",),
]
# The parts a level names, and the level of each: data.simulator is named so that a new subpackage
# has to be placed (test_every_module_has_a_level), and it belongs to the part `data`.
PLACES = {place: rung for rung, places in enumerate(LEVELS) for place in places}


def part(module: str) -> str:
    """fewshotgait.harness.cells -> harness; fewshotgait -> "" (the package itself shares api's part)."""
    name = module.split(".")[1] if "." in module else ""
    return "api" if name == "" else name


def level(module: str, places: dict[str, int] = PLACES) -> int | None:
    """The level of the longest place that contains `module`, or None if none does ("" is the package
    itself only: a new top-level module is placed on purpose too)."""
    parts = module.split(".")[1:]
    for depth in range(len(parts), 0, -1):
        place = ".".join(parts[:depth])
        if place in places:
            return places[place]
    return places.get("") if not parts else None


def upward_edges(graph: dict[str, set[str]], places: dict[str, int] = PLACES) -> list[str]:
    """Every import that goes up a level, or sideways into another part of the same level."""
    wrong = []
    for module, targets in sorted(graph.items()):
        for target in sorted(targets):
            mine, theirs = level(module, places), level(target, places)
            if mine is None or theirs is None:
                continue  # an unplaced module is test_every_module_has_a_level's to report
            if theirs > mine or (theirs == mine and part(module) != part(target)):
                wrong.append(f"{module} (level {mine}) imports {target} (level {theirs})")
    return wrong


def unplaced(found: dict[str, Path], places: dict[str, int] = PLACES) -> list[str]:
    """Modules without a level, and subpackages below the top that LEVELS does not name (a new
    subpackage is placed on purpose, not by its parent's default)."""
    missing = [name for name in found if level(name, places) is None]
    nested = [name for name, path in found.items()
              if path.name == "__init__.py" and name.count(".") >= 2 and name.split(".", 1)[1] not in places]
    return sorted(missing + nested)


# ------------------------------------------------------------------------ the checker is right
def test_the_cycle_finder_finds_a_lazy_import_cycle(tmp_path):
    pkg = tmp_path / PACKAGE
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from .b import f\n")
    (pkg / "b.py").write_text("def f():\n    from . import c\n")
    (pkg / "c.py").write_text("import fewshotgait.a\n")
    (pkg / "d.py").write_text("from . import __version__\n")
    graph = {name: imports_of(name, path, set(modules(pkg))) for name, path in modules(pkg).items()}
    assert graph["fewshotgait.b"] == {"fewshotgait.c"}  # the lazy import is an edge
    assert graph["fewshotgait.d"] == {"fewshotgait"}  # an attribute of the package: the package
    assert find_cycle(graph) == ["fewshotgait.a", "fewshotgait.b", "fewshotgait.c", "fewshotgait.a"]
    (pkg / "c.py").write_text("import os\n")
    graph = {name: imports_of(name, path, set(modules(pkg))) for name, path in modules(pkg).items()}
    assert find_cycle(graph) is None


def test_the_level_checker_sees_an_upward_a_sideways_and_an_unplaced_import(tmp_path):
    pkg = tmp_path / PACKAGE
    (pkg / "low").mkdir(parents=True)
    (pkg / "high").mkdir()
    (pkg / "side").mkdir()
    (pkg / "low" / "nested").mkdir()
    for init in ("", "low/", "high/", "side/", "low/nested/"):
        (pkg / f"{init}__init__.py").write_text("")
    (pkg / "low" / "a.py").write_text("def f():\n    from fewshotgait.high import b\n")  # lazy, upward
    (pkg / "low" / "c.py").write_text("from fewshotgait.low import a\n")  # its own part: fine
    (pkg / "high" / "b.py").write_text("from fewshotgait.low.c import x\nfrom ..side import d\n")
    (pkg / "side" / "d.py").write_text("import os\n")
    (pkg / "stray.py").write_text("")
    places = {"": 2, "low": 0, "high": 1, "side": 1}
    graph = {name: imports_of(name, path, set(modules(pkg))) for name, path in modules(pkg).items()}
    assert upward_edges(graph, places) == [
        "fewshotgait.high.b (level 1) imports fewshotgait.side.d (level 1)",  # sideways at one level
        "fewshotgait.low.a (level 0) imports fewshotgait.high.b (level 1)",  # upward, lazily
    ]
    # a top-level module and a subpackage that nobody placed are reported (not given a parent's level)
    assert unplaced(modules(pkg), places) == ["fewshotgait.low.nested", "fewshotgait.stray"]
    places.update({"stray": 0, "low.nested": 0})
    assert unplaced(modules(pkg), places) == []
    del places[""]
    assert unplaced(modules(pkg), places) == ["fewshotgait"]
    assert level("fewshotgait.data.simulator.trial") == level("fewshotgait.data.schema") < level("fewshotgait.engine.fused")


def function_lengths(root: Path = ROOT) -> dict[str, int]:
    """file:function -> lines from `def` to the last line, for every function and method (nested too)."""
    lengths = {}
    for path in modules(root).values():
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                lengths[f"{path.relative_to(root.parent).as_posix()}:{node.name}"] = node.end_lineno - node.lineno + 1
    return lengths


def test_the_length_finder_counts_methods_and_nested_functions(tmp_path):
    pkg = tmp_path / PACKAGE
    pkg.mkdir()
    inner = "".join(f"            x{i} = {i}\n" for i in range(90))
    (pkg / "a.py").write_text(f"class C:\n    def m(self):\n        def inner():\n{inner}\n        return 1\n")
    assert function_lengths(pkg) == {"fewshotgait/a.py:m": 94, "fewshotgait/a.py:inner": 91}


# ----------------------------------------------------------------------------- the package
def test_no_import_cycle_among_the_package_modules():
    graph = import_graph()
    assert "fewshotgait.harness.cells" in graph and "fewshotgait.results.run_folder" in graph["fewshotgait.harness.cells"]
    cycle = find_cycle(graph)
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


def test_imports_run_down_the_package_levels():
    graph = import_graph()
    assert "fewshotgait.api" in graph["fewshotgait"]  # the lazy API is an edge, and a legal one
    wrong = upward_edges(graph)
    order = " < ".join("/".join(p or "fewshotgait" for p in places) for places in LEVELS)
    assert not wrong, f"imports against the package order ({order}):\n" + "\n".join(wrong)


def test_every_module_has_a_level():
    missing = unplaced(modules())
    assert not missing, "place these in LEVELS (tests/test_architecture.py): " + ", ".join(missing)


MAX_FUNCTION_LINES = 80
# Being split on other branches right now (issue 20): tolerated by name until they land, and then
# this set must be emptied (the test fails on an entry that is no longer long).
def test_no_function_is_over_80_lines():
    lengths = function_lengths()
    long = {name: n for name, n in lengths.items() if n > MAX_FUNCTION_LINES}
    over = [f"{name}: {n} lines" for name, n in sorted(long.items())]
    assert not over, f"functions over {MAX_FUNCTION_LINES} lines:\n" + "\n".join(over)


def top_level_functions(path: Path) -> list[ast.FunctionDef]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    return [n for n in tree.body if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))]


def body_digest(fn: ast.FunctionDef) -> str:
    """The function's body without its docstring, its name or its position: equal digests are the
    same code under two names."""
    body = fn.body[1:] if (fn.body and isinstance(fn.body[0], ast.Expr)
                            and isinstance(fn.body[0].value, ast.Constant)
                            and isinstance(fn.body[0].value.value, str)) else fn.body
    return hashlib.sha256((ast.dump(fn.args) + "".join(ast.dump(s) for s in body)).encode()).hexdigest()


def defined_twice(found: dict[str, Path]) -> tuple[dict, list]:
    """Names defined twice at the top of one module, and function bodies found under several names."""
    by_module: dict[str, list[str]] = {}
    by_body: dict[str, list[str]] = {}
    for name, path in found.items():
        for fn in top_level_functions(path):
            by_module.setdefault(name, []).append(fn.name)
            if len(fn.body) > 1 or not isinstance(fn.body[0], (ast.Return, ast.Pass, ast.Expr)):
                # one-line bodies (a return of a constant, a delegation) may legitimately coincide
                by_body.setdefault(body_digest(fn), []).append(f"{name}.{fn.name}")
    twice_in_a_module = {m: sorted({n for n in names if names.count(n) > 1}) for m, names in by_module.items()
                         if len(set(names)) != len(names)}
    return twice_in_a_module, [names for names in by_body.values() if len(names) > 1]


def test_the_twice_finder_sees_a_copied_body_and_a_redefinition(tmp_path):
    pkg = tmp_path / PACKAGE
    pkg.mkdir()
    body = "    total = 0\n    for v in values:\n        total += v\n    return total\n"
    (pkg / "a.py").write_text(f'def total(values):\n    """Sum."""\n{body}\ndef f():\n    pass\n')
    (pkg / "b.py").write_text(f"def add_up(values):\n{body}\ndef g():\n    return 1\n\ndef g():\n    return 2\n")
    twice, same = defined_twice(modules(pkg))
    assert twice == {"fewshotgait.b": ["g"]}
    assert same == [["fewshotgait.a.total", "fewshotgait.b.add_up"]]


def test_no_function_is_defined_twice():
    twice_in_a_module, same_body = defined_twice(modules())
    assert not twice_in_a_module, twice_in_a_module
    assert not same_body, f"the same function body under several names: {same_body}"


# ------------------------------------------------------------------ what the docs point to
REPO = ROOT.parent
TOP = ("docs", "fewshotgait", "methods", "suites", "tests", "examples", "scripts", ".ci")
# A path that starts at one of the repository's top folders, in a README, a doc or the code.
REPO_PATH = re.compile(r"(?<![\w/.-])((?:%s)/[\w./*-]*[\w*])" % "|".join(re.escape(t) for t in TOP))
MD_NAME = re.compile(r"(?<![\w/.-])([\w-]+\.md)\b")  # a bare document name: PROTOCOL.md
MD_LINK = re.compile(r"\]\(([^)#\s]+)(?:#[^)]*)?\)")  # [text](target) in markdown
SHARED = re.compile(r"(?:\.\./)?\bshared/")


def cited_files() -> list[Path]:
    return [REPO / "README.md", *sorted((REPO / "docs").rglob("*.md")),
            *sorted(p for folder in (ROOT, REPO / "methods", REPO / "scripts", REPO / "examples")
                    for p in folder.rglob("*.py"))]


def prose(source: str) -> str:
    """The docstrings and comments of a Python source."""
    tree = ast.parse(source)
    docs = [ast.get_docstring(n) or "" for n in ast.walk(tree)
            if isinstance(n, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef))]
    comments = [t.string for t in tokenize.generate_tokens(io.StringIO(source).readline) if t.type == tokenize.COMMENT]
    return "\n".join(docs + comments)


@functools.lru_cache(maxsize=1)
def written_documents() -> frozenset[str]:
    """The .md file names that the code itself writes: string constants of the package and scripts."""
    names = set()
    for path in [*ROOT.rglob("*.py"), *(REPO / "scripts").glob("*.py")]:
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Constant) and isinstance(node.value, str) and MD_NAME.fullmatch(node.value):
                names.add(node.value)
    return frozenset(names)


def pointers(path: Path) -> list[tuple[str, Path]]:
    """(as written, the file it names) for every repository path that `path` points to."""
    text = path.read_text(encoding="utf-8")
    found = []
    for match in REPO_PATH.finditer(text):
        found.append((match.group(1), REPO / match.group(1).rstrip(".")))
    if path.suffix == ".md":
        for match in MD_LINK.finditer(text):
            target = match.group(1)
            if not re.match(r"[a-z]+:", target):
                found.append((target, path.parent / target))
    # A bare document name in code counts in prose (docstrings, comments) only: a string literal
    # such as "ablation.md" there names an output the code writes.
    for match in MD_NAME.finditer(text if path.suffix == ".md" else prose(text)):
        name = match.group(1)
        if name in written_documents():
            continue  # an output the software writes (table_deployment.md), not a document to open
        if not any(written.endswith(name) for written, _ in found):
            found.append((name, next((d / name for d in (path.parent, REPO, REPO / "docs") if (d / name).exists()),
                                     REPO / name)))
    return found


def exists(target: Path) -> bool:
    if any(c in str(target) for c in "*?["):
        return bool(list(REPO.glob(str(target.relative_to(REPO)))))
    return target.exists()


def test_every_file_the_readme_the_docs_and_the_code_point_to_exists():
    missing = [f"{path.relative_to(REPO)}: {written}" for path in cited_files()
               for written, target in pointers(path) if not exists(target)]
    assert not missing, missing


def test_the_checker_sees_pointers_of_every_kind(tmp_path):
    doc = REPO / "docs" / "PROTOCOL.md"
    written = [w for w, _ in pointers(doc)]
    assert "ENGINE_NOTES.md" in written and "SIMULATOR.md" in written  # markdown links
    readme = [w for w, _ in pointers(REPO / "README.md")]
    assert "docs/img/quick_s2_2026-12-24.png" in readme and "docs/USAGE.md" in readme  # an image, a page
    usage = [w for w, _ in pointers(REPO / "docs" / "USAGE.md")]
    assert "fewshotgait/results/records.py" in usage  # a repository path in a page
    measured = [w for w, _ in pointers(REPO / "docs" / "results" / "2026-12-17-quick-suite.md")]
    assert "../img/quick_s2.png" in measured  # an image, relative to a results page
    assert REPO / "docs" / "results" / "2026-12-17-quick-suite.md" in cited_files()
    fake = tmp_path / "x.md"
    fake.write_text("see `docs/NOWHERE.md`, [a](gone.png) and MISSING.md\n")
    assert [exists(t) for _, t in pointers(fake)] == [False, False, False]
    code = tmp_path / "x.py"
    code.write_text('"""See MISSING.md."""\nOUT = "table.md"  # and GONE.md\n')
    assert sorted(w for w, _ in pointers(code)) == ["GONE.md", "MISSING.md"]  # not the output name


def test_nothing_cites_the_shared_folder_users_do_not_have():
    cites = [f"{path.relative_to(REPO)}:{number}" for path in cited_files()
             for number, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1) if SHARED.search(line)]
    assert not cites, cites


# fewshotgait.<module>[.<submodule>...][.<name>]; not a file name such as "fewshotgait.json" (the
# export's extra file)
DOTTED = re.compile(r"(?<![\w.])fewshotgait((?:\.[A-Za-z_]\w*)+)")
FILE_SUFFIXES = {"json", "toml", "md", "csv", "png", "html", "lock", "pt"}


def top_level_names(path: Path) -> set[str]:
    """What a module defines or imports at its top level (functions, classes, assignments, imports)."""
    names = set()
    for node in ast.parse(path.read_text(encoding="utf-8")).body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            names.add(node.name)
        elif isinstance(node, (ast.Assign, ast.AnnAssign)):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            names.update(t.id for t in targets if isinstance(t, ast.Name))
        elif isinstance(node, (ast.Import, ast.ImportFrom)):
            names.update((a.asname or a.name).split(".")[0] for a in node.names)
    return names


def package_attributes() -> set[str]:
    """Names the package itself offers: its modules, and the string constants of __init__ (the lazy API)."""
    init = ROOT / "__init__.py"
    constants = {n.value for n in ast.walk(ast.parse(init.read_text(encoding="utf-8")))
                 if isinstance(n, ast.Constant) and isinstance(n.value, str) and n.value.isidentifier()}
    return {name.split(".")[1] for name in modules() if name.count(".") == 1} | top_level_names(init) | constants


def names_nothing(parts: list[str], found: dict[str, Path], offered: set[str]) -> bool:
    """Whether fewshotgait.<parts> names nothing: the longest prefix that is a module must offer the
    next part at its top level; anything after that (an attribute of a class) is not checked."""
    if parts[0] in FILE_SUFFIXES and len(parts) == 1:
        return False
    if parts[0] not in offered:
        return True
    depth = max(i for i in range(1, len(parts) + 1) if ".".join([PACKAGE, *parts[:i]]) in found or i == 1)
    module = ".".join([PACKAGE, *parts[:depth]])
    if depth == len(parts) or module not in found:
        return False
    return parts[depth] not in top_level_names(found[module])


def missing_names(text: str) -> list[str]:
    """The fewshotgait.<module>[...][.<name>] references in `text` that name nothing."""
    from fewshotgait.harness.registry import GROUP

    found = modules()
    offered = package_attributes() | {GROUP.split(".", 1)[1]}  # the entry-point group fewshotgait.methods
    return [match.group(0) for match in DOTTED.finditer(text)
            if names_nothing(match.group(1).lstrip(".").split("."), found, offered)]


def test_the_name_checker_sees_a_renamed_module_and_a_lost_function():
    assert missing_names("fewshotgait.workflows.run.run_config, fewshotgait.simulate, fewshotgait.json") == []
    assert missing_names("fewshotgait.run.run_suite and fewshotgait.report.bundle.nothing_here") == [
        "fewshotgait.run.run_suite", "fewshotgait.report.bundle.nothing_here"]
    # a module moved into a subpackage is found there, and only there
    assert missing_names("fewshotgait.harness.cells.Harness.run_cells, fewshotgait.engine.fused") == []
    assert missing_names("fewshotgait.harness.nowhere.Harness and fewshotgait.cells.Harness") == [
        "fewshotgait.harness.nowhere.Harness", "fewshotgait.cells.Harness"]


def test_every_module_and_name_the_docs_cite_exists():
    missing = [f"{path.relative_to(REPO)}: {name}" for path in cited_files()
               for name in missing_names(path.read_text(encoding="utf-8"))]
    assert not missing, missing


# ---------------------------------------------------------------- the typed configuration, read as such
# Below the command line and the API, the configuration is the typed tree of fewshotgait.config
# (config.run.methods), never a dict read by key. What counts as reading one by key: a string-literal
# subscript (or .get / .pop / .setdefault with a literal key) of an expression whose access chain names
# a configuration (CONFIG_NAMES), or that takes "config" out of a document (a manifest's).
CONFIG_NAMES = {"config", "settings", "section", "cfg", "s"}
# The one module that reads what older versions wrote, as the dicts they wrote, before it is typed
# (config.upgrade.manifest_config hands every other reader the typed tree).
READS_STORED_DICTS = {"fewshotgait/config/upgrade.py"}


def access_chain(node: ast.AST) -> list[str]:
    """The names along an expression's access chain, outermost last: `self.config["run"]` gives
    ["self", "config", "run"]; a call contributes its function's name; other subscripts nothing."""
    names = []
    while True:
        if isinstance(node, ast.Name):
            names.append(node.id)
            break
        if isinstance(node, ast.Attribute):
            names.append(node.attr)
            node = node.value
        elif isinstance(node, ast.Subscript):
            if isinstance(node.slice, ast.Constant) and isinstance(node.slice.value, str):
                names.append(node.slice.value)
            node = node.value
        elif isinstance(node, ast.Call):
            node = node.func
        else:
            break
    return names[::-1]


def string_key_reads(source: str) -> list[str]:
    """Every `<configuration>["key"]` (or .get("key") ...) in a module's source: 'line: code'."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Subscript) and isinstance(node.slice, ast.Constant) and isinstance(node.slice.value, str):
            key, base = node.slice.value, node.value
        elif (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
              and node.func.attr in ("get", "pop", "setdefault") and node.args
              and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str)):
            key, base = node.args[0].value, node.func.value
        else:
            continue
        if key == "config" or set(access_chain(base)) & CONFIG_NAMES:
            found.append(f"{node.lineno}: {ast.unparse(node)}")
    return found


def test_the_string_key_finder_sees_a_configuration_read_by_key():
    source = ("def f(config, manifest, harness, table, records):\n"
              "    a = config['run']['methods']\n"  # a configuration by key
              "    b = harness.config.get('tune')\n"  # the same through an attribute
              "    c = manifest['config']\n"  # a configuration out of a document
              "    d = ctx.settings['n_support']\n"  # a method's settings by key
              "    e = config.run.methods, table.cells[m][s]['mean'], records[0]['metrics']\n"  # typed; not a configuration
              "    return a, b, c, d, e\n")
    found = string_key_reads(source)
    assert sorted(int(line.split(":")[0]) for line in found) == [2, 2, 3, 4, 5], found


def test_no_module_below_the_cli_reads_the_configuration_by_string_key():
    offenders = []
    for path in modules().values():
        rel = path.relative_to(ROOT.parent).as_posix()
        if rel.startswith("fewshotgait/cli/") or rel == "fewshotgait/api.py" or rel in READS_STORED_DICTS:
            continue
        offenders += [f"{rel}:{line}" for line in string_key_reads(path.read_text(encoding="utf-8"))]
    assert not offenders, "read the typed configuration (config.run.methods), not a dict by key:\n" + "\n".join(offenders)
