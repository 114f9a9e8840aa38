from __future__ import annotations

import json
import random
import re
import textwrap
from pathlib import Path

import pytest

from tests.forked import forking
from topofield.errors import BundleError, InputError, SceneNotFoundError
from topofield.store import SCHEMA_VERSION, SceneStore, validate_scene_id


def test_write_open_replace_delete(tmp_path: Path) -> None:
    store = SceneStore(tmp_path)
    b1 = store.write("kitchen-1", {"a.bin": b"one", "b.json": b"{}"}, {"mode": "topofield"})
    assert b1.manifest["revision"] == 1 and b1.manifest["schema_version"] == SCHEMA_VERSION
    assert store.list() == ["kitchen-1"]
    b = store.open("kitchen-1", verify=True)
    assert b.read_bytes("a.bin") == b"one" and b.manifest["mode"] == "topofield"
    b2 = store.write("kitchen-1", {"a.bin": b"two"}, {"mode": "clipfield"})
    assert b2.manifest["revision"] == 2 and b2.manifest["created"] == b1.manifest["created"]
    assert store.open("kitchen-1").read_bytes("a.bin") == b"two"
    assert not store.open("kitchen-1").has("b.json")
    b3 = store.update_files("kitchen-1", {"c.txt": b"three"}, {"note": "x"})
    assert (
        b3.read_bytes("a.bin") == b"two"
        and b3.read_bytes("c.txt") == b"three"
        and b3.manifest["revision"] == 3
    )
    store.delete("kitchen-1")
    assert store.list() == []
    with pytest.raises(SceneNotFoundError, match="no scene 'kitchen-1'"):
        store.open("kitchen-1")
    assert [p.name for p in tmp_path.iterdir()] == []


@pytest.mark.parametrize("bad", ["../etc", "a/b", "", ".hidden", "x" * 65, "a..b", "sp ace", "ü"])
def test_scene_ids_cannot_escape_the_store(tmp_path: Path, bad: str) -> None:
    with pytest.raises(InputError, match="invalid scene id"):
        validate_scene_id(bad)
    store = SceneStore(tmp_path)
    why = f"invalid scene id {re.escape(repr(bad))}"
    with pytest.raises(InputError, match=why):
        store.write(bad, {"a": b"1"}, {})
    with pytest.raises(InputError, match=why):
        store.open(bad)


def test_schema_mismatch_says_what_to_do(tmp_path: Path) -> None:
    store = SceneStore(tmp_path)
    store.write("s", {"a": b"1"}, {})
    m = json.loads((tmp_path / "s" / "manifest.json").read_text())
    m["schema_version"] = 99
    (tmp_path / "s" / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(BundleError, match=r"schema 99.*rebuild it"):
        store.open("s")


def test_corruption_is_detected(tmp_path: Path) -> None:
    store = SceneStore(tmp_path)
    store.write("s", {"a.bin": b"x" * 1000}, {})
    (tmp_path / "s" / "a.bin").write_bytes(b"y" * 1000)
    with pytest.raises(BundleError, match="does not match"):
        store.open("s", verify=True)
    (tmp_path / "s" / "manifest.json").write_text("{")
    with pytest.raises(BundleError, match="not valid JSON"):
        store.open("s")


def test_failed_write_keeps_the_old_bundle(tmp_path: Path) -> None:
    store = SceneStore(tmp_path)
    store.write("s", {"a.bin": b"old"}, {})

    def boom(p: Path) -> None:
        raise OSError("disk full")

    with pytest.raises(OSError, match="disk full"):
        store.write("s", {"a.bin": b"new", "b.bin": boom}, {})
    assert store.open("s", verify=True).read_bytes("a.bin") == b"old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s"]


WRITER = textwrap.dedent(
    """
    import sys, time
    from topofield.store import SceneStore

    def child():
        store = SceneStore(sys.argv[2])
        rev = 0
        while True:
            rev += 1
            payload = str(rev).encode() * 20000
            store.write("scene", {"field.bin": payload, "index.bin": payload[::-1],
                                  "map.json": payload[:100]},
                        {"generation": rev}, hook=lambda stage: time.sleep(0.002))
            print(rev, flush=True)
    """
)


def test_sigkill_during_writes_never_leaves_a_mixed_bundle(tmp_path: Path) -> None:
    """Kill a writer process (SIGKILL) at random moments, many times (24 processes, each
    killed 0-0.15 s after its first write: tests/forked.py); every bundle left behind must
    load, verify against its hashes, and hold one generation in every file."""
    store_dir = tmp_path / "store"
    SceneStore(store_dir).write(
        "scene", {"field.bin": b"0", "index.bin": b"0", "map.json": b"0"}, {"generation": 0}
    )
    rng = random.Random(7)
    kills, generations = 0, set()
    with forking(WRITER, str(store_dir)) as kill_after:
        for _ in range(24):
            kill_after(rng.uniform(0.0, 0.15))
            kills += 1
            store = SceneStore(store_dir)  # recovery runs here
            bundle = store.open("scene", verify=True)
            gen = bundle.manifest["generation"]
            field = bundle.read_bytes("field.bin")
            assert field == str(gen).encode() * 20000 or gen == 0
            assert bundle.read_bytes("index.bin") == field[::-1]
            generations.add(gen)
    assert kills >= 20
    assert len(generations) > 1  # writes did happen between kills
    leftovers = [p.name for p in store_dir.iterdir() if p.name != "scene"]
    assert leftovers == [], leftovers
