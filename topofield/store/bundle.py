"""Scene bundles on disk: one directory per scene id, written atomically.

```
<store>/<scene_id>/manifest.json   schema version, encoders, config, metrics, timestamps, file hashes
<store>/<scene_id>/<files...>      field.safetensors, index.safetensors, topomap.json, occupancy.*
```
A bundle is built in a temporary directory (every file fsynced) and renamed into place, so a
crash or kill at any moment leaves the old bundle or the new one, never a mix. Loading checks
the schema version and the file hashes.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import tempfile
import threading
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from topofield.atomic_files import atomic_directory, atomic_write_bytes, recover_directory
from topofield.errors import BundleError, InputError, SceneNotFoundError

__all__ = ["MANIFEST_FILE", "SCHEMA_VERSION", "SceneBundle", "SceneStore", "validate_scene_id"]

SCHEMA_VERSION = 1
"""Version of the bundle layout this code writes and reads."""
MANIFEST_FILE = "manifest.json"
"""The file the store writes itself in every bundle (its ``files`` list the others)."""

_SCENE_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")
_FILE_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,127}$")


def validate_scene_id(scene_id: str) -> str:
    """Return ``scene_id`` or raise InputError: 1-64 chars of letters, digits, ``_.-``, starting
    with a letter or digit, no ``..`` (so it can never leave the store directory)."""
    # fullmatch: with match, "$" would also accept a trailing newline ("abc\n")
    if not isinstance(scene_id, str) or not _SCENE_ID.fullmatch(scene_id) or ".." in scene_id:
        raise InputError(
            f"invalid scene id {scene_id!r}: use 1-64 letters, digits, '_', '-' or '.', "
            "starting with a letter or digit"
        )
    return scene_id


def _now() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds")


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


@dataclass(frozen=True)
class SceneBundle:
    """A bundle that is on disk (read-only view)."""

    scene_id: str
    path: Path
    manifest: dict[str, Any]

    def file(self, name: str) -> Path:
        if name not in self.manifest.get("files", {}):
            raise BundleError(f"scene {self.scene_id}: bundle has no file {name!r}")
        return self.path / name

    def has(self, name: str) -> bool:
        return name in self.manifest.get("files", {})

    def read_bytes(self, name: str) -> bytes:
        return self.file(name).read_bytes()

    def read_json(self, name: str) -> Any:
        try:
            return json.loads(self.read_bytes(name))
        except json.JSONDecodeError as exc:
            raise BundleError(f"scene {self.scene_id}: {name} is not valid JSON ({exc})") from exc

    def verify(self) -> None:
        """Check that every listed file exists with its recorded size and hash."""
        for name, info in self.manifest.get("files", {}).items():
            p = self.path / name
            if not p.is_file():
                raise BundleError(f"scene {self.scene_id}: {name} is missing")
            if p.stat().st_size != info["size"] or _sha256(p) != info["sha256"]:
                raise BundleError(f"scene {self.scene_id}: {name} does not match its manifest hash")

    @property
    def size_bytes(self) -> int:
        return sum(int(i["size"]) for i in self.manifest.get("files", {}).values())


FileSource = bytes | Callable[[Path], None]
"""Bundle content: bytes, or a function that writes the file at the path it is given."""


class SceneStore:
    """All scene bundles under one directory. Safe for concurrent readers and one writer per
    scene (writes serialise on a per-scene lock within the process)."""

    def __init__(self, root: str | Path, recover: bool = True) -> None:
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)
        self._locks: dict[str, threading.Lock] = {}
        self._guard = threading.Lock()
        if recover:  # False: another process writes to the store now (a live trainer's)
            _recover_folder(self.root)

    def _lock(self, scene_id: str) -> threading.Lock:
        with self._guard:
            return self._locks.setdefault(scene_id, threading.Lock())

    def recover(self) -> list[str]:
        """Remove what a crash left anywhere the store's writers put temporary folders: the
        store's top level and every folder in it that is not a scene (generated scans in
        ``scans/``, uploads in ``.scans/``, job records in ``.jobs/``): interrupted directory
        swaps (``.<name>.new-*`` removed, ``.<name>.old-*`` restored when ``<name>`` is
        missing), ``.trash-*`` and ``.incoming-*`` folders, ``.<file>.*.tmp`` files. Call it
        when no other process writes to the store (a service's start). Returns what was
        removed or restored, relative to the store."""
        done = _recover_folder(self.root)
        for entry in sorted(self.root.iterdir()):
            if entry.is_dir() and not entry.is_symlink() and not (entry / MANIFEST_FILE).exists():
                done += [f"{entry.name}/{name}" for name in _recover_folder(entry)]
        return done

    def path(self, scene_id: str) -> Path:
        return self.root / validate_scene_id(scene_id)

    def exists(self, scene_id: str) -> bool:
        return (self.path(scene_id) / MANIFEST_FILE).is_file()

    def list(self) -> list[str]:
        """Scene ids with a complete bundle, sorted."""
        return sorted(
            p.name
            for p in self.root.iterdir()
            if not p.name.startswith(".") and (p / MANIFEST_FILE).is_file()
        )

    def open(self, scene_id: str, verify: bool = False) -> SceneBundle:
        """The bundle of ``scene_id``; raises SceneNotFoundError / BundleError."""
        path = self.path(scene_id)
        mpath = path / MANIFEST_FILE
        if not mpath.is_file():
            recover_directory(path)
        if not mpath.is_file():
            raise SceneNotFoundError(f"no scene {scene_id!r} in store {self.root}")
        try:
            manifest = json.loads(mpath.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise BundleError(
                f"scene {scene_id}: {MANIFEST_FILE} is not valid JSON ({exc})"
            ) from exc
        version = manifest.get("schema_version")
        if version != SCHEMA_VERSION:
            raise BundleError(
                f"scene {scene_id} was written with bundle schema {version}, this version reads "
                f"{SCHEMA_VERSION}: rebuild it (topofield build ... --scene-id {scene_id}) or use a "
                "matching topofield release"
            )
        bundle = SceneBundle(scene_id, path, manifest)
        if verify:
            bundle.verify()
        return bundle

    def write(
        self,
        scene_id: str,
        files: Mapping[str, FileSource],
        manifest: Mapping[str, Any],
        hook: Callable[[str], None] | None = None,
    ) -> SceneBundle:
        """Write a complete bundle atomically, replacing any previous one.

        ``hook(stage)`` is called between files (tests use it to kill the process mid-write).
        """
        validate_scene_id(scene_id)
        for name in files:
            if not _FILE_NAME.fullmatch(name) or name == MANIFEST_FILE:
                raise ValueError(f"invalid bundle file name {name!r}")
        with self._lock(scene_id):
            dest = self.path(scene_id)
            previous = None
            if (dest / MANIFEST_FILE).is_file():
                try:
                    previous = json.loads((dest / MANIFEST_FILE).read_text())
                except json.JSONDecodeError:
                    previous = None
            with atomic_directory(dest) as tmp:
                info: dict[str, dict[str, Any]] = {}
                for name, src in files.items():
                    target = tmp / name
                    if isinstance(src, bytes | bytearray):
                        atomic_write_bytes(target, bytes(src))
                    else:
                        src(target)
                    info[name] = {"size": target.stat().st_size, "sha256": _sha256(target)}
                    if hook is not None:
                        hook(name)
                full = {
                    **dict(manifest),
                    "schema_version": SCHEMA_VERSION,
                    "scene_id": scene_id,
                    "created": (previous or {}).get("created", _now()),
                    "updated": _now(),
                    "revision": int((previous or {}).get("revision", 0)) + 1,
                    "files": info,
                }
                atomic_write_bytes(tmp / MANIFEST_FILE, json.dumps(full, indent=1).encode())
                if hook is not None:
                    hook(MANIFEST_FILE)
            return SceneBundle(scene_id, dest, full)

    def update_files(
        self,
        scene_id: str,
        files: Mapping[str, FileSource],
        manifest_updates: Mapping[str, Any] | None = None,
    ) -> SceneBundle:
        """A new revision with some files replaced (the rest copied), atomically."""
        old = self.open(scene_id)
        merged: dict[str, FileSource] = {}
        for name in old.manifest.get("files", {}):
            if name not in files:
                merged[name] = _copier(old.path / name)
        merged.update(files)
        manifest = {k: v for k, v in old.manifest.items() if k not in ("files",)}
        manifest.update(manifest_updates or {})
        return self.write(scene_id, merged, manifest)

    def delete(self, scene_id: str) -> None:
        path = self.path(scene_id)
        with self._lock(scene_id):
            if not path.exists():
                raise SceneNotFoundError(f"no scene {scene_id!r} in store {self.root}")
            trash = Path(tempfile.mkdtemp(prefix=".trash-", dir=self.root))
            os.replace(path, trash / scene_id)
            shutil.rmtree(trash, ignore_errors=True)


_LEFTOVER_FOLDERS = (".trash-", ".incoming-")


def _recover_folder(folder: Path) -> list[str]:
    """Undo interrupted swaps and remove the temporary entries directly in ``folder``."""
    done: list[str] = []
    for entry in sorted(folder.iterdir()):
        name = entry.name
        if not name.startswith(".") or not entry.exists():  # restored or removed already
            continue
        if entry.is_dir() and (".old-" in name or ".new-" in name):
            recover_directory(folder / name[1:].split(".old-")[0].split(".new-")[0])
            done.append(name)
        elif entry.is_dir() and name.startswith(_LEFTOVER_FOLDERS):
            shutil.rmtree(entry, ignore_errors=True)
            done.append(name)
        elif entry.is_file() and name.endswith(".tmp"):  # an atomic_write_bytes cut short
            entry.unlink(missing_ok=True)
            done.append(name)
    return done


def _copier(src: Path) -> Callable[[Path], None]:
    def copy(dst: Path) -> None:
        shutil.copyfile(src, dst)

    return copy
