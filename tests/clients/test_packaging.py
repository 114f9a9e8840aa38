"""Three distributions, each a folder of its import name: the core (``topofield/``, the root
pyproject.toml), the service (``service/topofield_service/``, service/pyproject.toml) and the
clients (``clients/topofield_client/``, clients/pyproject.toml). The clients install and import
without torch, numpy or the core; the core depends on neither the service nor the web stack;
every third-party package the sources import is declared by the distribution that ships it."""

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
SERVICE = REPO / "service"
ALLOWED = {"httpx", "pydantic", "zenoh", "orjson", "numpy", "topofield_client"}
"""zenoh, orjson, numpy: extras (numpy only inside the .npy calls of arrays.py: the blocked
import below shows that importing the clients never loads it)."""
FIRST_PARTY = {"topofield", "topofield_service", "topofield_client"}
# imported only behind a check that it is installed (not a dependency)
OPTIONAL = {"tinycudann", "mcp"}
"""tinycudann: topofield/field/tcnn.py, the optional CUDA hash-grid backend; mcp:
service/topofield_service/mcp_server.py, the service's extra ``mcp`` (``topofield mcp``)."""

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
    for path in sorted((CLIENTS / "topofield_client").rglob("*.py")):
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
    base = [r for r in requires if "extra ==" not in r]  # numpy only in the extra "arrays"
    assert not [r for r in base if r.lower().startswith(("torch", "numpy", "topofield"))]
    assert not [r for r in requires if r.lower().startswith(("torch", "topofield"))]
    assert {r.split(">")[0].split(";")[0].strip() for r in requires} >= {"httpx", "pydantic"}
    assert "topofield_client/py.typed" in names and "topofield_client/zenoh.py" in names
    assert not [n for n in names if n.startswith(("topofield/", "topofield_service/"))]


def test_every_package_is_found_in_its_distribution_folder() -> None:
    """Plain ``find_packages`` over each distribution's folder finds exactly its packages, and
    nothing else is a package there (no folder needs mapping to its import name)."""
    from setuptools import find_packages

    for folder, name in ((REPO, "topofield"), (SERVICE, "topofield_service"),
                         (CLIENTS, "topofield_client")):  # fmt: skip
        found = set(find_packages(str(folder), include=[name, f"{name}.*"]))
        inits = {
            ".".join(i.parent.relative_to(folder).parts)
            for i in (folder / name).rglob("__init__.py")
        }
        assert found == inits and name in found, (folder, sorted(inits ^ found))
        cfg = tomllib.loads((folder / "pyproject.toml").read_text())["tool"]["setuptools"]
        assert "package-dir" not in cfg and cfg["packages"]["find"]["include"][0] == name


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
    service = _pyproject(SERVICE / "pyproject.toml")
    declared_main = _names(main["dependencies"])
    declared_service = _names(service["dependencies"])
    declared_client = _names(
        client["dependencies"] + [r for rs in client["optional-dependencies"].values() for r in rs]
    )
    missing = []
    for folders, declared, where in (
        (("topofield",), declared_main, "pyproject.toml"),
        (("service/topofield_service",), declared_service, "service/pyproject.toml"),
        (("clients/topofield_client",), declared_client, "clients/pyproject.toml"),
    ):
        for folder in folders:
            for name, site in _third_party_imports(REPO / folder).items():
                assert name in dists, f"{site} imports {name}, which no installed package provides"
                if not _names(dists[name]) & declared:
                    missing.append(f"{site}: {name} ({'/'.join(dists[name])}) not in {where}")
    assert not missing, "declare the packages the code imports:\n" + "\n".join(missing)


def test_the_service_depends_on_the_core_and_the_clients_and_the_core_on_neither() -> None:
    main, client = _pyproject(REPO / "pyproject.toml"), _pyproject(CLIENTS / "pyproject.toml")
    service = _pyproject(SERVICE / "pyproject.toml")
    assert f"topofield=={main['version']}" in service["dependencies"]
    assert f"topofield-client=={client['version']}" in service["dependencies"]
    core = _names(main["dependencies"])
    web = {"topofield-service", "topofield-client", "fastapi", "starlette", "uvicorn"}
    assert not core & (web | {"eclipse-zenoh", "prometheus-client"}), core & web
    # the environment runs each package from its own distribution, not from a copy in another
    for dist, foreign in (("topofield", ("topofield_client/", "topofield_service/")),
                          ("topofield-service", ("topofield/", "topofield_client/")),
                          ("topofield-client", ("topofield/", "topofield_service/"))):  # fmt: skip
        files = importlib.metadata.distribution(dist).files or []
        assert not [f for f in files if str(f).startswith(foreign)], dist
    assert importlib.metadata.version("topofield-client") == client["version"]
    assert importlib.metadata.version("topofield-service") == service["version"]


def test_the_core_imports_without_the_web_stack() -> None:
    """``pip install topofield`` gives the library and the CLI: importing the core's modules
    (the CLI too) never loads fastapi, uvicorn, zenoh, the service or the clients."""
    code = (
        "import sys, importlib, pkgutil, topofield\n"
        "skip = {'topofield.field.tcnn'}\n"
        "for m in pkgutil.walk_packages(topofield.__path__, 'topofield.'):\n"
        "    if m.name not in skip: importlib.import_module(m.name)\n"
        "bad = {'fastapi', 'starlette', 'uvicorn', 'zenoh', 'topofield_service', 'topofield_client',"
        " 'prometheus_client'}\n"
        "print(sorted(n for n in sys.modules if n.split('.')[0] in bad))\n"
    )
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=240)
    assert p.returncode == 0, p.stderr[-2000:]
    assert p.stdout.strip().splitlines()[-1] == "[]"
