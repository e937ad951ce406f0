# SPDX-License-Identifier: MIT
"""The package's structure, read from the source: an import graph without cycles, no private
names across modules, no function-local imports of the package's own modules (outside the
CLI), the studies apart from the library, and documentation that stands alone."""

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src" / "lagrangian_gp"
PKG = "lagrangian_gp"
# the CLI imports lazily for its start-up time; the package's top level loads `fit_logs` (the whole
# workflow, +0.6 s) on first use for the same reason
LAZY_ALLOWED = {f"{PKG}.cli", f"{PKG}.__main__", PKG}


def _module_name(path: Path) -> str:
    rel = path.relative_to(SRC.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _is_package(path: Path) -> bool:
    return path.name == "__init__.py"


MODULES = {_module_name(p): p for p in SRC.rglob("*.py")}


def _resolve(importer: str, is_pkg: bool, node) -> str:
    """The absolute module an ``import`` / ``from ... import`` statement names."""
    if isinstance(node, ast.Import):
        return None
    if node.level == 0:
        return node.module
    base = importer.split(".") if is_pkg else importer.split(".")[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def _imports(name: str):
    """``(target module, imported names, lineno, local)`` for every import of the package's own
    modules in module ``name``; ``local``: inside a function or class body."""
    path = MODULES[name]
    tree = ast.parse(path.read_text())
    out = []

    def visit(node, local):
        for child in ast.iter_child_nodes(node):
            inner = local or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda, ast.ClassDef))
            if isinstance(child, ast.Import):
                for a in child.names:
                    if a.name == PKG or a.name.startswith(PKG + "."):
                        out.append((a.name, [], child.lineno, local))
            elif isinstance(child, ast.ImportFrom):
                mod = _resolve(name, _is_package(path), child)
                if mod and (mod == PKG or mod.startswith(PKG + ".")):
                    names = [a.name for a in child.names]
                    # `from pkg import submodule` is an import of the submodule
                    subs = [f"{mod}.{n}" for n in names if f"{mod}.{n}" in MODULES]
                    rest = [n for n in names if f"{mod}.{n}" not in MODULES]
                    for s in subs:
                        out.append((s, [], child.lineno, local))
                    if rest:
                        out.append((mod, rest, child.lineno, local))
            visit(child, inner)

    visit(tree, False)
    return out


GRAPH = {name: _imports(name) for name in MODULES}


def test_every_import_resolves_to_a_module():
    for name, imps in GRAPH.items():
        for target, *_ in imps:
            assert target in MODULES, f"{name} imports {target}, which is not a module of the package"


def test_import_graph_has_no_cycles():
    edges = {name: sorted({t for t, *_ in imps if t != name}) for name, imps in GRAPH.items()}
    state, stack = {}, []

    def dfs(u):
        state[u] = "open"
        stack.append(u)
        for v in edges[u]:
            if state.get(v) == "open":
                cycle = stack[stack.index(v):] + [v]
                pytest.fail("import cycle: " + " -> ".join(cycle))
            if v not in state:
                dfs(v)
        stack.pop()
        state[u] = "done"

    for u in sorted(edges):
        if u not in state:
            dfs(u)


def test_no_private_names_imported_across_modules():
    bad = [f"{name}:{line} imports {n} from {target}" for name, imps in GRAPH.items() for target, names, line, _ in imps
           for n in names if n.startswith("_") and not n.startswith("__")]
    assert not bad, bad


def test_no_function_local_imports_of_the_package_outside_the_cli():
    bad = [f"{name}:{line} imports {target} inside a function" for name, imps in GRAPH.items() if name not in LAZY_ALLOWED
           for target, _, line, local in imps if local]
    assert not bad, bad


def test_the_library_never_imports_the_studies():
    studies = f"{PKG}.studies"
    bad = [f"{name} imports {target}" for name, imps in GRAPH.items()
           if not (name == studies or name.startswith(studies + ".")) and name not in LAZY_ALLOWED
           for target, *_ in imps if target == studies or target.startswith(studies + ".")]
    assert not bad, bad


def test_models_never_import_the_loader():
    """io.py sits at the top: it knows every model; no model (or anything below it) imports it."""
    users = sorted(name for name, imps in GRAPH.items() if any(t == f"{PKG}.io" for t, *_ in imps))
    allowed = {PKG, f"{PKG}.workflow", f"{PKG}.cli"}
    assert set(users) <= allowed, users


def test_docs_stand_alone():
    """No shipped file (docs, sources, package data such as the URDFs, benchmarks) points to files
    users do not have."""
    text = (".py", ".md", ".urdf", ".txt", ".toml", ".json")
    files = [ROOT / "README.md", ROOT / "CHANGELOG.md", ROOT / "pyproject.toml", *(ROOT / "docs").rglob("*.md"),
             *(p for d in (SRC, ROOT / "benchmarks") for p in d.rglob("*") if p.is_file() and p.suffix in text)]
    bad = [f"{p.relative_to(ROOT)}:{i + 1}" for p in files if p.exists()
           for i, line in enumerate(p.read_text().splitlines()) if re.search(r"REFERENCES|\.\./shared", line)]
    assert not bad, bad
    assert len((ROOT / "README.md").read_text().splitlines()) <= 200


def test_docstrings_cite_sections_that_exist():
    """Every ``docs/theory.md``, "Section" citation in the source names a heading of that file."""
    theory = ROOT / "docs" / "theory.md"
    headings = {m.group(1).strip() for m in re.finditer(r"^#+\s+(.+)$", theory.read_text(), re.M)}
    cited = {m.group(1) for p in SRC.rglob("*.py") for m in re.finditer(r'docs/theory\.md``?, "([^"]+)"', p.read_text())}
    missing = sorted(c for c in cited if not any(h == c or h.startswith(c) for h in headings))
    assert not missing, f"docs/theory.md has no section {missing}"


def _names_defined_in(tree) -> set:
    """Every name a module defines or binds: functions, classes, assignments (also ``self._x =``),
    arguments and import aliases."""
    defined = set()
    for n in ast.walk(tree):
        if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            defined.add(n.name)
        elif isinstance(n, ast.Name) and isinstance(n.ctx, ast.Store):
            defined.add(n.id)
        elif isinstance(n, ast.Attribute) and isinstance(n.ctx, ast.Store):
            defined.add(n.attr)
        elif isinstance(n, ast.alias):
            defined.add(n.asname or n.name.split(".")[0])
        elif isinstance(n, ast.arg):
            defined.add(n.arg)
    return defined


def test_no_private_attribute_of_another_module_is_used():
    """``obj._name`` only where this module defines ``_name``: a private method, field or function
    of another module (or another package) is not read from outside it, not even through ``self``
    of a subclass defined elsewhere."""
    bad = []
    for name, path in MODULES.items():
        tree = ast.parse(path.read_text())
        defined = _names_defined_in(tree)
        bad += [f"{name}:{n.lineno} {ast.unparse(n)}" for n in ast.walk(tree)
                if isinstance(n, ast.Attribute) and n.attr.startswith("_") and not n.attr.startswith("__")
                and n.attr not in defined]
    assert not bad, bad


MAX_FUNCTION_LINES = 80


def _code_lines(fn) -> int:
    """A function's lines from ``def`` to its end, less its docstring."""
    lines = fn.end_lineno - fn.lineno + 1
    first = fn.body[0]
    if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant) and isinstance(first.value.value, str):
        lines -= first.end_lineno - first.lineno + 1
    return lines


def test_no_library_function_is_longer_than_80_lines():
    """Library functions (the studies excepted: they are scripts of the paper's experiments) fit on
    a screen: at most 80 lines of code, the docstring not counted."""
    studies = f"{PKG}.studies"
    bad = [f"{name}.{n.name}: {_code_lines(n)} lines" for name, path in MODULES.items()
           if not (name == studies or name.startswith(studies + "."))
           for n in ast.walk(ast.parse(path.read_text())) if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))
           and _code_lines(n) > MAX_FUNCTION_LINES]
    assert not bad, bad


# absolute paths of a machine: a temporary folder, a home, a work tree, a mount (a URL's path is
# preceded by its host, a relative path by a dot or a name: neither matches)
MACHINE_PATH = re.compile(r"(?<![\w.:/~-])(/(tmp|home|root|work|Users|mnt|private|var/folders|opt)/[\w.-]+|[A-Za-z]:\\Users\\)")


def _committed_files():
    import subprocess

    try:
        out = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True, timeout=60).stdout
        return [ROOT / p for p in out.decode().split("\0") if p]
    except (OSError, subprocess.SubprocessError):  # not a git checkout (an sdist): every file
        return [p for p in ROOT.rglob("*") if p.is_file() and ".git" not in p.parts]


def test_no_machine_path_in_a_committed_file():
    """No committed file (sources, docs, benchmark results) names a folder of the machine it was
    written on: the benchmarks record paths relative to the repository, or file names."""
    bad = []
    for p in _committed_files():
        if p.suffix not in {".py", ".md", ".json", ".toml", ".txt", ".urdf", ".yaml", ".yml", ".cfg", ".csv", ""} or not p.is_file():
            continue
        try:
            text = p.read_text()
        except UnicodeDecodeError:
            continue
        bad += [f"{p.relative_to(ROOT)}:{i + 1}: {m.group(0)}" for i, line in enumerate(text.splitlines())
                for m in [MACHINE_PATH.search(line)] if m]
    assert not bad, bad


ABSTRACT_OR_FINAL = (f"{PKG}.detection", f"{PKG}.observers.residual_filter", f"{PKG}.posterior.prior", f"{PKG}.posterior.noise")


def test_abstract_or_final_classes():
    """In the modules that follow equinox's pattern strictly (detection, the residual filter, the
    prior and its noise): a class never overrides a concrete method of a base class; what a
    subclass defines is abstract in its base."""
    import importlib
    import inspect

    bad = []
    for name in sorted(MODULES):
        if not name.startswith(ABSTRACT_OR_FINAL):
            continue
        mod = importlib.import_module(name)
        for _, cls in inspect.getmembers(mod, inspect.isclass):
            if cls.__module__ != name:
                continue
            for base in cls.__mro__[1:]:
                if not base.__module__.startswith(PKG):
                    continue
                for attr, value in vars(cls).items():
                    if attr.startswith("__") or attr not in vars(base):
                        continue
                    inherited = vars(base)[attr]
                    target = inherited.fget if isinstance(inherited, property) else inherited
                    if callable(target) and not getattr(target, "__isabstractmethod__", False):
                        bad.append(f"{name}.{cls.__name__}.{attr} overrides the concrete {base.__name__}.{attr}")
    assert not bad, bad


def test_studies_keep_no_process_state():
    """The studies share fits and worker pools through an explicit StudyRunner: no cache of
    study results and no module-global pool (no ``lru_cache``, no ``global`` statement)."""
    studies = [p for name, p in MODULES.items() if name.startswith(f"{PKG}.studies")]
    bad = []
    for p in studies:
        for node in ast.walk(ast.parse(p.read_text())):
            if isinstance(node, ast.Global):
                bad.append(f"{p.name}:{node.lineno} global {', '.join(node.names)}")
            if isinstance(node, ast.Attribute) and node.attr in ("lru_cache", "cache"):
                bad.append(f"{p.name}:{node.lineno} functools.{node.attr}")
    assert not bad, bad


def test_study_only_keywords_are_not_in_public_signatures():
    """What several observers, detectors or payload fits on one log share lives in
    lagrangian_gp.internal; the public methods take the log (their old keywords arrive through
    a deprecation shim, not as named parameters)."""
    import inspect

    from lagrangian_gp.detection import ContactDetector
    from lagrangian_gp.observers import AbstractMomentumObserver
    from lagrangian_gp.payload import identify_payload

    moved = {AbstractMomentumObserver.run: {"gains", "terms"}, AbstractMomentumObserver.run_many: {"gains", "terms"},
             ContactDetector.run: {"observer_output", "covariance", "terms", "error_bound"},
             ContactDetector.calibrate: {"observer_output", "covariance"},
             identify_payload: {"regressor", "filtered_regressor"}}  # its gains= are r's observer gains, not a shortcut
    for fn, names in moved.items():
        named = set(inspect.signature(fn).parameters)
        assert not named & names, (fn.__qualname__, named & names)
