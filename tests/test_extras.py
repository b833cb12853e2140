"""Every package the tests import is installed by the README's test command.

`scripts/test-all.sh` installs `evs[test]` into whatever environment it runs in; on a fresh
venv, a test module importing a package that neither the core dependencies nor the `test`
extra name stops pytest at collection. This test reads the imports of every tests/*.py
(helpers included) and maps each third-party one to the distribution that provides it.
"""

from __future__ import annotations

import ast
import importlib.metadata as md
import re
import sys
from pathlib import Path

if sys.version_info >= (3, 11):
    import tomllib
else:
    import tomli as tomllib

ROOT = Path(__file__).resolve().parents[1]
TESTS = Path(__file__).resolve().parent


def normalize(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def requirement(spec: str) -> tuple[str, list[str]]:
    """The distribution and extras of a PEP 508 requirement (`dask[distributed]>=2024.1; ...`)."""
    m = re.match(r"\s*([A-Za-z0-9][A-Za-z0-9._-]*)\s*(?:\[([^\]]*)\])?", spec)
    assert m is not None, f"cannot read the requirement {spec!r}"
    extras = [e.strip() for e in (m.group(2) or "").split(",") if e.strip()]
    return normalize(m.group(1)), extras


def extra_requirements(dist: str, extra: str) -> list[str]:
    """The requirements an installed distribution adds for one of its extras."""
    try:
        requires = md.requires(dist) or []
    except md.PackageNotFoundError:
        return []
    marker = re.compile(rf"""extra\s*==\s*["']{re.escape(extra)}["']""")
    return [r.split(";")[0] for r in requires if ";" in r and marker.search(r.split(";", 1)[1])]


def named_by(specs: list[str]) -> set[str]:
    """The distributions the requirements name, with those their extras pull in."""
    named: set[str] = set()
    todo = list(specs)
    while todo:
        dist, extras = requirement(todo.pop())
        if dist in named:
            continue
        named.add(dist)
        for extra in extras:
            todo.extend(extra_requirements(dist, extra))
    return named


def project() -> dict[str, object]:
    with open(ROOT / "pyproject.toml", "rb") as f:
        return dict(tomllib.load(f)["project"])


def installed_by_test_command() -> set[str]:
    """What the test command installs: the core dependencies and the `test` extra."""
    proj = project()
    extras = proj["optional-dependencies"]
    assert isinstance(extras, dict) and isinstance(proj["dependencies"], list)
    return named_by([*proj["dependencies"], *extras["test"]])


def imported_modules(path: Path) -> set[str]:
    """The top-level names of the absolute imports in a module, wherever they stand."""
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), filename=str(path))):
        if isinstance(node, ast.Import):
            names.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
    return names


def third_party_imports() -> dict[str, set[str]]:
    """import name -> the test modules that import it, for every non-stdlib, non-local import."""
    local = {p.stem for p in TESTS.glob("*.py")} | {"evs", "__future__"}
    found: dict[str, set[str]] = {}
    for path in sorted(TESTS.glob("*.py")):
        for name in imported_modules(path) - local - set(sys.stdlib_module_names):
            found.setdefault(name, set()).add(path.name)
    return found


def missing(imports: dict[str, set[str]], installed: set[str]) -> list[str]:
    providers = md.packages_distributions()
    problems = []
    for name, modules in sorted(imports.items()):
        dists = {normalize(d) for d in providers.get(name, [])}
        where = ", ".join(sorted(modules))
        if not dists and normalize(name) in installed:
            continue  # named with a marker that leaves it out here (tomli on Python >= 3.11)
        if not dists:
            problems.append(f"{name} (imported by {where}) is not installed: no extra names it")
        elif not dists & installed:
            problems.append(
                f"{name} (imported by {where}, from {', '.join(sorted(dists))}) is named by "
                "neither the dependencies nor the test extra of pyproject.toml"
            )
    return problems


def test_every_test_import_is_installed_by_the_test_extra() -> None:
    imports = third_party_imports()
    assert {"numpy", "pytest", "hypothesis", "scipy"} <= set(imports)  # the scan sees them
    assert missing(imports, installed_by_test_command()) == []


def test_an_import_no_extra_names_is_reported() -> None:
    # The check itself: scipy without the extra that names it, and a module nothing provides.
    installed = installed_by_test_command()
    assert "scipy" in installed
    problems = missing({"scipy": {"test_barrier.py"}}, installed - {"scipy"})
    assert len(problems) == 1 and "scipy" in problems[0] and "test_barrier.py" in problems[0]
    assert missing({"no_such_module_evs": {"t.py"}}, installed) != []


def test_extras_of_requirements_are_followed() -> None:
    # `dask[distributed]` in the test extra installs distributed, which test_dask.py imports.
    assert requirement("dask[distributed]>=2024.1") == ("dask", ["distributed"])
    assert requirement("tomli>=2; python_version < '3.11'") == ("tomli", [])
    assert "distributed" in installed_by_test_command()
