"""The clients install and import without torch, numpy or the core; the wheel says so too."""

from __future__ import annotations

import ast
import email
import shutil
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
CLIENTS = REPO / "clients"
ALLOWED = {"httpx", "pydantic", "zenoh", "topofield_client"}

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
