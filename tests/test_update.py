"""Updating a built scene with new frames: ``update_scene`` and ``topofield update``, on the
real scene store (a trained field, its map) and the scan's own frames."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from topofield.cli import main
from topofield.scan.formats import read_native
from topofield.scene import Scene
from topofield.store import SceneStore, read_manifest, write_topomap
from topofield.topomap.schema import TopoMap
from topofield.update import FIRST_UPDATE_FRAME, next_frame_index, update_scene


@pytest.fixture
def store(scene_store: Path, tmp_path: Path) -> SceneStore:
    return SceneStore(shutil.copytree(scene_store, tmp_path / "store"))


def test_cli_update_folds_a_scan_folder_into_the_map(
    store: SceneStore, small_scan_dir: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    before = Scene.load(store, "small")
    assert before.topomap is not None
    seen = before.topomap.meta.frames_seen
    argv = ["update", "small", str(small_scan_dir), "--store", str(store.root), "--json"]
    assert main(argv) == 0
    summary = json.loads(capsys.readouterr().out)
    frames = len(read_native(small_scan_dir))
    assert summary["scene_id"] == "small" and summary["frames"] == frames
    assert summary["revision"] == before.revision + 1
    # the scan's objects are seen again
    assert summary["observed_vertices"] and summary["changed"]

    bundle = store.open("small", verify=True)  # every file matches its manifest hash
    manifest = read_manifest(bundle)
    after = TopoMap.from_json(bundle.read_bytes("topomap.json"))
    assert manifest.map_revision == after.meta.revision == summary["map_revision"]
    assert after.meta.frames_seen == seen + frames
    assert manifest.scan == before.manifest.scan  # the field and its record are untouched
    assert bundle.read_bytes("field.safetensors") == before.bundle.read_bytes("field.safetensors")


def test_update_scene_adds_an_object_it_sees_again(store: SceneStore, small_scan_dir: Path) -> None:
    scene = Scene.load(store, "small")
    assert scene.topomap is not None
    gone = max(scene.topomap.objects(), key=lambda v: v.observations)
    scene.topomap.remove_vertex(gone.id)
    write_topomap(store, "small", scene.topomap)  # a map that lost its most seen object

    scan = read_native(small_scan_dir)
    first = next_frame_index(Scene.load(store, "small"))
    assert first >= FIRST_UPDATE_FRAME
    result = update_scene(store, "small", scan.frames(range(len(scan))), labels=scan.instance_table)
    tm = result.scene.topomap
    assert tm is not None and result.report.new_vertices
    new = [tm.vertex(v) for v in result.report.new_vertices]
    assert gone.class_name in {v.class_name for v in new}
    # the loaded scene now holds the saved map and its bundle
    assert result.scene.revision == result.bundle.manifest["revision"] == 3
    saved = TopoMap.from_json(store.open("small").read_bytes("topomap.json"))
    assert saved.to_dict() == tm.to_dict()
    assert next_frame_index(result.scene) == first + len(scan)

    # the same updater, carried over, keeps counting frames after the first update's
    again = update_scene(
        store,
        "small",
        scan.frames(range(5)),
        labels=scan.instance_table,
        scene=result.scene,
        updater=result.updater,
    )
    assert again.updater is result.updater and again.report.frames == 5
    assert again.scene.topomap is not None
    assert again.scene.topomap.meta.frames_seen == tm.meta.frames_seen + 5


def test_update_of_an_unknown_scene_is_one_clear_error(
    store: SceneStore, small_scan_dir: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["update", "nope", str(small_scan_dir), "--store", str(store.root), "--quiet"]
    assert main(argv) == 2
    assert "no scene 'nope'" in capsys.readouterr().err


@pytest.fixture
def building(tmp_path_factory: pytest.TempPathFactory, tmp_path: Path) -> tuple[SceneStore, Path]:
    """A copy of the two-storey building's store, and its scan."""
    from tests.scenes import building_scan, building_store

    made = building_store(tmp_path_factory)
    store = SceneStore(shutil.copytree(made / "store", tmp_path / "store"))
    return store, building_scan(tmp_path_factory)


def test_update_of_a_building_puts_new_vertices_on_their_storey(
    building: tuple[SceneStore, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    store, scan_dir = building
    scene = Scene.load(store, "b2")
    assert scene.topomap is not None and scene.floors is not None
    assert scene.floor_count == 2
    scan = read_native(scan_dir)
    storey = scene.floors.floor_of(scan.poses[:, :3, 3])
    upstairs = [i for i, k in enumerate(storey.tolist()) if k == 1]
    assert len(upstairs) >= 10
    # the longest run of frames whose camera walks storey 1, cut out with `topofield scan slice`
    runs: list[list[int]] = []
    for i in upstairs:
        if runs and runs[-1][-1] == i - 1:
            runs[-1].append(i)
        else:
            runs.append([i])
    run = max(runs, key=len)
    part = tmp_path / "upstairs"
    argv = ["scan", "slice", str(scan_dir), str(part), "--frames", f"{run[0]}:{run[-1] + 1}"]
    assert main(argv) == 0
    capsys.readouterr()
    frames = read_native(part)
    assert len(frames) == len(run)

    # a map that lost the upstairs object its frames see most
    tm = scene.topomap
    seen: dict[int, int] = {}
    for frame in frames.frames(range(len(frames))):
        assert frame.instances is not None
        for inst, n in zip(*np.unique(frame.instances, return_counts=True), strict=True):
            seen[int(inst)] = seen.get(int(inst), 0) + int(n)
    labels = {i.id: i.label for i in scan.instance_table}
    upstairs_objects = [o for o in tm.objects() if o.floor == 1]
    assert upstairs_objects and all(o.floor in (0, 1) for o in tm.objects())
    gone = max(
        upstairs_objects,
        key=lambda o: max((n for i, n in seen.items() if labels.get(i) == o.class_name), default=0),
    )
    tm.remove_vertex(gone.id)
    write_topomap(store, "b2", tm)
    before = TopoMap.from_json(store.open("b2").read_bytes("topomap.json"))

    def storey_0(m: TopoMap) -> dict[int, tuple[object, ...]]:
        return {
            v.id: (v.node_type, v.bbox_center, v.bbox_extent, v.regions)
            for v in m.iter_vertices()
            if v.floor == 0
        }

    downstairs = storey_0(before)

    result = update_scene(
        store, "b2", frames.frames(range(len(frames))), labels=scan.instance_table
    )
    after = result.scene.topomap
    assert after is not None and result.report.frames == len(run)
    new = [after.vertex(v) for v in result.report.new_vertices]
    assert gone.class_name in {v.class_name for v in new}
    for v in new:  # on storey 1, in a room of storey 1
        assert v.floor == 1, (v.name, v.class_name, v.floor)
        assert all(after.vertex(r).floor == 1 for r in v.regions)
    for rid in result.report.grown_regions:
        assert after.vertex(rid).floor == 1
    # nothing on storey 0 moved, and nothing new landed there
    assert storey_0(after) == downstairs
    saved = TopoMap.from_json(store.open("b2").read_bytes("topomap.json"))
    assert saved.to_dict() == after.to_dict()
