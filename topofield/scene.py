"""A trained scene loaded from its bundle: the field, the query engine, the topometric map.

This is what the CLI and the service hold per scene id. Encoders are shared between scenes
through an :class:`~topofield.perception.pool.EncoderPool` (one sentence-transformers model per
process, not per scene).
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from topofield.config.records import config_from_dict
from topofield.errors import BundleError
from topofield.field import kernels
from topofield.perception.pool import DEFAULT_POOL, EncoderPool
from topofield.query import QueryConfig, SceneQuery, embed_fn
from topofield.scan.occupancy import OccupancyGrid
from topofield.store import SceneBundle, SceneManifest, SceneStore, read_manifest
from topofield.store.scene_bundle import read_scene_parts
from topofield.targets.config import TargetConfig

if TYPE_CHECKING:
    from topofield.field.model import TopoFieldModel
    from topofield.floors import FloorLayout
    from topofield.query.free_space import RegionLocator
    from topofield.query.localize import Localization
    from topofield.query.rooms import RoomIndex
    from topofield.topomap.planning import Planner
    from topofield.topomap.schema import TopoMap

__all__ = ["DEFAULT_POOL", "EncoderPool", "Scene"]


@dataclass
class Scene:
    """Everything needed to answer queries about one scene."""

    scene_id: str
    bundle: SceneBundle
    manifest: SceneManifest
    model: TopoFieldModel
    query: SceneQuery
    topomap: TopoMap | None
    occupancy: OccupancyGrid | None
    target_config: TargetConfig
    device: str = "cpu"
    floor_layout: FloorLayout | None = None
    """The storeys and stairs of a scene of several storeys (None: one storey)."""
    floor_occupancies: list[OccupancyGrid] | None = None
    """One occupancy grid per storey of :attr:`floor_layout` (None: one storey)."""
    _planner: Planner | None = field(default=None, repr=False)
    _locator: tuple[int, RegionLocator] | None = field(default=None, repr=False)
    _rooms: tuple[int, RoomIndex] | None = field(default=None, repr=False)
    lock: threading.RLock = field(default_factory=threading.RLock, repr=False)
    """Held while the map is being updated (readers of the map take it briefly)."""

    @property
    def revision(self) -> int:
        return self.manifest.revision

    @property
    def memory_bytes(self) -> int:
        """Approximate resident size of what this scene holds (field + index), bytes."""
        params = sum(p.numel() * p.element_size() for p in self.model.parameters())
        return int(params + self.query.index.nbytes)

    @classmethod
    def load(
        cls,
        store: SceneStore,
        scene_id: str,
        device: str = "cpu",
        pool: EncoderPool | None = None,
        defer_encoders: bool = False,
    ) -> Scene:
        """Open ``scene_id``'s bundle and load it (the encoders from ``pool``). With
        ``defer_encoders`` the text and image encoders load on their first use (a one-shot
        command that asks no text never loads sentence-transformers); a scene whose manifest
        names no encoder loads them now."""
        pool = pool or DEFAULT_POOL
        bundle = store.open(scene_id)
        manifest = read_manifest(bundle)
        targets = TargetConfig.from_dict(manifest.config.targets)
        parts = read_scene_parts(bundle, manifest, device)
        kernels.warm_up()  # compile (or load from numba's cache) before the first query
        names = tuple(manifest.encoders.get(r, {}).get("name") for r in ("text", "image"))
        if defer_encoders and all(names):
            text, image = pool.deferred_query_encoders(targets, names, device)  # type: ignore[arg-type]
        else:
            text, image = pool.query_encoders(targets, device)
        for role, enc in (("text", text), ("image", image)):
            want = manifest.encoders.get(role, {}).get("name")
            if want and want != enc.name:
                raise BundleError(
                    f"scene {scene_id} was built with {role} encoder {want!r} but {enc.name!r} loaded now"
                )
        query = SceneQuery(
            embed_fn(parts.model),
            parts.index,
            parts.vocab,
            text,
            image,
            config_from_dict(QueryConfig, manifest.config.query, strict=False),
            model=parts.model,
        )
        return cls(
            scene_id,
            bundle,
            manifest,
            parts.model,
            query,
            parts.topomap,
            parts.occupancy,
            targets,
            device,
            floor_layout=parts.floors,
            floor_occupancies=parts.occupancies,
        )

    @property
    def floors(self) -> FloorLayout | None:
        """The scene's storeys and stairs (None: a scene of one storey, or built before
        floors)."""
        return self.floor_layout

    @property
    def floor_count(self) -> int:
        """Storeys of the scene (1 without a floor layout)."""
        return len(self.floor_layout.floors) if self.floor_layout is not None else 1

    @property
    def occupancies(self) -> list[OccupancyGrid]:
        """One occupancy grid per storey, bottom up (``[occupancy]`` for a scene of one storey;
        empty when the bundle has no grid)."""
        if self.floor_occupancies:
            return list(self.floor_occupancies)
        return [self.occupancy] if self.occupancy is not None else []

    def occupancy_of(self, floor: int) -> OccupancyGrid:
        """Storey ``floor``'s occupancy grid (0 the lowest); :class:`~topofield.errors.InputError`
        naming the storeys there are when it has none, :class:`BundleError` when the scene
        keeps no grid."""
        from topofield.errors import InputError

        grids = self.occupancies
        if not grids:
            raise BundleError(f"scene {self.scene_id} has no occupancy grid")
        if isinstance(floor, bool) or not 0 <= int(floor) < len(grids):
            raise InputError(
                f"scene {self.scene_id} has {len(grids)} storey(s) (floor 0..{len(grids) - 1}), "
                f"got floor {floor!r}"
            )
        return grids[int(floor)]

    def replace_map(self, topomap: TopoMap, bundle: SceneBundle) -> None:
        """Swap in an updated map and the bundle revision that holds it (readers see the old
        map or the new one, never a mix)."""
        manifest = read_manifest(bundle)
        with self.lock:
            self.topomap = topomap
            self.bundle = bundle
            self.manifest = manifest

    def warm(self) -> None:
        """Build now what the first queries would build on first use: the field's label
        cosines (region and object), the region locator and its raster, the map's rooms and
        the planner (its compiled grid search, the map's texts it matches goals against). A
        scene swapped in while the service answers (a live scene's snapshot) then answers its
        first queries as fast as the next ones."""
        lo, hi = (np.asarray(b, dtype=np.float64) for b in self.manifest.scan.bounds)
        centre = ((lo + hi) / 2.0).reshape(1, 3)
        if self.query.model is not None:
            # a scene without objects yet (a live scene whose frames came without instance
            # masks) has no object labels: object queries answer a clear error, not warmed
            kinds = ("region", "object") if self.query.vocab.object_labels else ("region",)
            for kind in kinds:
                self.query.label_cosines(centre, kind)
        locator = self.region_locator()
        if locator.layout is not None:
            locator.raster()
        self.rooms()
        if self.topomap is not None and self.occupancy is not None:
            from topofield.topomap import grid_kernel

            grid_kernel.warm_up()  # the compiled grid search (numba's cache: ~0.1 s, once)
            self.planner().warm_texts()  # the map's texts a text goal is matched against

    def region_locator(self) -> RegionLocator:
        """Position -> region over the scene's free space (:mod:`topofield.query.free_space`):
        the bundle's region layout (the one built with, or edited since: a new revision's),
        the field where it has none; in a scene of several storeys a point on storey k is
        answered from storey k's rooms and grid. Built per bundle revision on first use."""
        from topofield.query.free_space import RegionLocator
        from topofield.store.scene_bundle import read_regions

        with self.lock:
            rev, bundle = self.revision, self.bundle
            if self._locator is not None and self._locator[0] == rev:
                return self._locator[1]
        lo, hi = self.manifest.scan.bounds
        locator = RegionLocator(
            self.query,
            read_regions(bundle),
            self.occupancy,
            (np.asarray(lo), np.asarray(hi)),
            floors=self.floor_layout,
            occupancies=self.floor_occupancies,
        )
        with self.lock:
            self._locator = (rev, locator)
        return locator

    def rooms(self) -> RoomIndex:
        """The map's rooms for text queries (:mod:`topofield.query.rooms`), per map revision."""
        from topofield.query.rooms import RoomIndex
        from topofield.store.scene_bundle import read_regions
        from topofield.topomap.schema import TopoMap

        with self.lock:
            rev, topomap, bundle = self.revision, self.topomap, self.bundle
            if self._rooms is not None and self._rooms[0] == rev:
                return self._rooms[1]
        rooms = RoomIndex(topomap if topomap is not None else TopoMap(), read_regions(bundle))
        with self.lock:
            self._rooms = (rev, rooms)
        return rooms

    def localize_text(
        self, text: str, top_k: int | None = None, with_heatmap: bool = False
    ) -> Localization:
        """Text localization that knows the map's rooms: "printer in office 2.14" searches that
        room, "chair in the office" every office (:func:`topofield.query.rooms.localize_in_rooms`);
        every cluster names the room holding it."""
        from topofield.query.rooms import localize_in_rooms

        return localize_in_rooms(self.query, self.rooms(), text, top_k, with_heatmap)

    def planner(self) -> Planner:
        """The path planner over this scene's map (built on first use); in a building, over
        every storey's grid, with the stairs between them."""
        from topofield.topomap.planning import Planner

        with self.lock:
            if self.topomap is None or self.occupancy is None:
                raise BundleError(f"scene {self.scene_id} has no topometric map to plan on")
            if self._planner is None or self._planner.topomap is not self.topomap:
                from topofield.store.scene_bundle import read_regions

                self._planner = Planner(
                    self.topomap,
                    self.occupancy,
                    self.query,
                    self.query.text_encoder,
                    layout=read_regions(self.bundle),
                    occupancies=self.occupancies if self.floor_count > 1 else None,
                    floors=self.floors if self.floor_count > 1 else None,
                )
            return self._planner
