"""The clients install and import without torch, numpy or the core; the wheel says so too. The
main package ships only the core and the service and depends on the clients' distribution; every
third-party package the sources import is declared."""

from __future__ import annotations

import ast
import email
import importlib.metadata
import re
import shutil
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[2]
CLIENTS = REPO / "clients"
ALLOWED = {"httpx", "pydantic", "zenoh", "orjson", "topofield_client"}  # zenoh, orjson: extras
FIRST_PARTY = {"topofield", "topofield_service", "topofield_client"}
# imported only behind a check that it is installed (not a dependency)
OPTIONAL = {"tinycudann", "mcp"}
"""tinycudann: topofield/field/tcnn.py, the optional CUDA hash-grid backend; mcp:
service/mcp_server.py, the extra ``mcp`` (``topofield mcp``)."""

BLOCKER = """
import importlib.abc, sys
BLOCKED = {"torch", "topofield", "numpy", "topofield_service", "fastapi", "starlette"}
class Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCKED:
            raise ImportError(f"blocked import of {name}")
        return None
sys.meta_path.insert(0, Block())
import topofield_client
from topofield_client import TopoFieldClient, AsyncTopoFieldClient, ZenohTopoFieldClient
import topofield_client.models, topofield_client.http, topofield_client.errors, topofield_client.zenoh
import topofield_client.ros2
c = TopoFieldClient("http://127.0.0.1:1")
c.close()
print("imported", sorted(m for m in sys.modules if m.split(".")[0] in BLOCKED))
"""


def test_imports_with_torch_and_the_core_blocked() -> None:
    p = subprocess.run(
        [sys.executable, "-c", BLOCKER], capture_output=True, text=True, timeout=60, cwd="/"
    )
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip() == "imported []"


def test_import_graph_of_the_sources() -> None:
    stdlib = set(sys.stdlib_module_names) | {"__future__"}
    for path in sorted(CLIENTS.glob("*.py")):
        tree = ast.parse(path.read_text(), str(path))
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                roots = {a.name.split(".")[0] for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                roots = {node.module.split(".")[0]}
            else:
                continue
            assert roots <= stdlib | ALLOWED, f"{path.name}:{node.lineno} imports {roots}"


def test_wheel_metadata_has_no_torch(tmp_path: Path) -> None:
    src = tmp_path / "src"
    shutil.copytree(
        CLIENTS, src, ignore=shutil.ignore_patterns("__pycache__", "build", "*.egg-info")
    )
    p = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q",
         "-w", str(tmp_path / "dist"), str(src)],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert p.returncode == 0, p.stderr
    (wheel,) = (tmp_path / "dist").glob("topofield_client-*.whl")
    with zipfile.ZipFile(wheel) as z:
        names = z.namelist()
        meta = email.message_from_bytes(z.read(next(n for n in names if n.endswith("METADATA"))))
    assert meta["Name"] == "topofield-client"
    requires = meta.get_all("Requires-Dist") or []
    assert not [r for r in requires if r.lower().startswith(("torch", "numpy", "topofield"))]
    assert {r.split(">")[0].split(";")[0].strip() for r in requires} >= {"httpx", "pydantic"}
    assert "topofield_client/py.typed" in names and "topofield_client/zenoh.py" in names
    assert not [n for n in names if n.startswith(("topofield/", "topofield_service/"))]


def test_every_package_folder_is_listed_in_pyproject() -> None:
    cfg = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]
    listed = set(cfg["packages"])
    dirs = {v: k for k, v in cfg["package-dir"].items()}
    found = set()
    for folder, name in dirs.items():
        for init in (REPO / folder).rglob("__init__.py"):
            rel = init.parent.relative_to(REPO / folder)
            found.add(".".join([name, *rel.parts]))
    assert found == listed, f"add to [tool.setuptools] packages: {sorted(found - listed)}"


def _pyproject(path: Path) -> dict[str, Any]:
    return tomllib.loads(path.read_text())["project"]


def _names(requirements: list[str]) -> set[str]:
    """Normalised distribution names (PEP 503) of requirement strings."""
    return {
        re.sub(r"[-_.]+", "-", re.split(r"[\s<>=!~;\[(@]", r, maxsplit=1)[0]).lower()
        for r in requirements
    }


def _third_party_imports(folder: Path) -> dict[str, str]:
    """Top-level names the sources under ``folder`` import (absolute imports, not the standard
    library, not first-party), each with one place that imports it."""
    stdlib = set(sys.stdlib_module_names) | {"__future__"}
    found: dict[str, str] = {}
    for path in sorted(folder.rglob("*.py")):
        tree = ast.parse(path.read_text(), str(path))
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                roots = [a.name.split(".")[0] for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                roots = [node.module.split(".")[0]]
            else:
                continue
            for root in roots:
                if root not in stdlib | FIRST_PARTY | OPTIONAL:
                    found.setdefault(root, f"{path.relative_to(REPO)}:{node.lineno}")
    return found


def test_every_third_party_import_is_declared() -> None:
    dists = importlib.metadata.packages_distributions()
    main, client = _pyproject(REPO / "pyproject.toml"), _pyproject(CLIENTS / "pyproject.toml")
    declared_main = _names(main["dependencies"])
    declared_client = _names(
        client["dependencies"] + [r for rs in client["optional-dependencies"].values() for r in rs]
    )
    missing = []
    for folders, declared, where in (
        (("topofield", "service"), declared_main, "pyproject.toml"),
        (("clients",), declared_client, "clients/pyproject.toml"),
    ):
        for folder in folders:
            for name, site in _third_party_imports(REPO / folder).items():
                assert name in dists, f"{site} imports {name}, which no installed package provides"
                if not _names(dists[name]) & declared:
                    missing.append(f"{site}: {name} ({'/'.join(dists[name])}) not in {where}")
    assert not missing, "declare the packages the code imports:\n" + "\n".join(missing)


def test_the_main_package_depends_on_the_clients_distribution() -> None:
    main, client = _pyproject(REPO / "pyproject.toml"), _pyproject(CLIENTS / "pyproject.toml")
    assert f"topofield-client=={client['version']}" in main["dependencies"]
    cfg = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]
    assert "topofield_client" not in cfg["packages"]
    assert "clients" not in cfg["package-dir"].values()
    # the environment runs the clients from that distribution, not from a copy in topofield's
    installed = importlib.metadata.distribution("topofield")
    assert not [f for f in installed.files or [] if str(f).startswith("topofield_client/")]
    assert importlib.metadata.version("topofield-client") == client["version"]
