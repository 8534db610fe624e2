"""uhmr_client stands on its own: it declares httpx and numpy alone, imports nothing else
outside the standard library, and importing it loads none of this repository's packages."""

import ast
import subprocess
import sys
import tomllib
from pathlib import Path

import uhmr_client

PACKAGE = Path(uhmr_client.__file__).resolve().parent
DECLARED = {"httpx", "numpy"}
# What a loaded service pulls in and the client must not: this repository's packages and
# their dependencies.
FORBIDDEN = {"model", "service", "tests", "torch", "fastapi", "starlette", "pydantic", "PIL",
             "trimesh", "uvicorn"}


def _imported_roots(path: Path) -> set[str]:
    roots = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            roots |= {alias.name.split(".")[0] for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            roots.add(node.module.split(".")[0])
    return roots


def test_the_package_declares_httpx_and_numpy_only() -> None:
    project = tomllib.loads((PACKAGE.parents[1] / "pyproject.toml").read_text("utf-8"))
    names = {dep.split(">")[0].split("=")[0].split("<")[0].split("[")[0].strip()
             for dep in project["project"]["dependencies"]}
    assert names == DECLARED


def test_every_import_is_the_standard_library_httpx_numpy_or_itself() -> None:
    files = sorted(PACKAGE.rglob("*.py"))
    assert len(files) >= 5
    allowed = set(sys.stdlib_module_names) | DECLARED | {"uhmr_client", "__future__"}
    for path in files:
        stray = _imported_roots(path) - allowed
        assert not stray, f"{path.name} imports {sorted(stray)}"


def test_importing_it_loads_none_of_the_services_packages() -> None:
    code = ("import sys, uhmr_client\n"
            "from uhmr_client import AsyncClient, Client, RetryPolicy\n"
            "print(' '.join(sorted({m.split('.')[0] for m in sys.modules})))")
    # -I: no user site, no cwd on sys.path, so the repository's packages are not importable
    # by accident; the client comes from the environment's installed (editable) copy.
    loaded = set(subprocess.run([sys.executable, "-I", "-c", code], check=True,
                                capture_output=True, text=True, cwd=PACKAGE.parent
                                ).stdout.split())
    assert "uhmr_client" in loaded and "httpx" in loaded
    assert not loaded & FORBIDDEN, sorted(loaded & FORBIDDEN)
