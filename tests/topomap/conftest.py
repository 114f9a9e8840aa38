"""Fixtures of the topomap tests: small synthetic apartments (written once per run), their
ground truth, oracles, the bundled sentence encoder, and hand-built toy layouts."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from tests.scenes import made_once, write_scan
from topofield.evaluation.topomap import LayoutOracle
from topofield.scan import GroundTruth, OccupancyGrid, RegionLayout, Scan, open_scan
from topofield.scan.occupancy import FREE, OCCUPIED
from topofield.topomap import BuildState, MapConfig, PriorValidator, TopoMap, build_topomap

ACCEPTANCE = {
    # name: (seed, rooms, frames, width, height)
    "a": (21, 4, 48, 128, 96),
    "b": (22, 5, 56, 128, 96),
    "c": (23, 6, 64, 128, 96),
}


@dataclass
class Apartment:
    """A written synthetic scan with what the tests need around it."""

    path: Path
    scan: Scan
    gt: GroundTruth

    @property
    def occupancy(self) -> OccupancyGrid:
        assert self.gt.occupancy is not None
        return self.gt.occupancy

    def oracle_map(self, validator: object, **kw: object) -> TopoMap:
        """The map built from the ground-truth region oracle with the default ``MapConfig``
        and ``validator``; ``kw`` go to ``build_topomap`` (``state``, ``frame_indices``)."""
        oracle = LayoutOracle(self.gt.regions)
        return build_topomap(
            self.scan, oracle, self.occupancy, validator=validator, config=MapConfig(), **kw
        )


def _write(tmp_path_factory: pytest.TempPathFactory, name: str, spec: tuple[int, ...]) -> Apartment:
    """Apartment ``name`` written once per run (for every xdist worker: tests/scenes.py)."""
    seed, rooms, frames, w, h = spec
    config = {"seed": seed, "rooms": rooms, "frames": frames, "width": w, "height": h}
    path = made_once(tmp_path_factory, f"topomap-{name}", lambda d: write_scan(d / name, config))
    return Apartment(path, open_scan(path), GroundTruth.load(path))


@pytest.fixture(scope="session")
def apartments(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Apartment]:
    """Three synthetic apartments (4, 5 and 6 rooms) for the acceptance tests."""
    return {k: _write(tmp_path_factory, k, spec) for k, spec in ACCEPTANCE.items()}


@pytest.fixture(scope="session")
def apartment(apartments: dict[str, Apartment]) -> Apartment:
    """The 5-room apartment."""
    return apartments["b"]


@pytest.fixture(scope="session")
def text_encoder():
    from topofield.perception import get_text_encoder

    return get_text_encoder("sbert")


@pytest.fixture(scope="session")
def prior(text_encoder) -> PriorValidator:
    return PriorValidator(text_encoder)


@pytest.fixture(scope="session")
def built(apartment: Apartment, prior: PriorValidator) -> tuple[TopoMap, BuildState]:
    """The map of the 5-room apartment from the ground-truth oracle (do not modify: copy)."""
    state = BuildState()
    return apartment.oracle_map(prior, state=state), state


@pytest.fixture()
def topomap(built: tuple[TopoMap, BuildState]) -> TopoMap:
    """A fresh copy of the built map."""
    return TopoMap.from_json(built[0].to_json())


def toy_world(
    door: bool = True, same_label: bool = False, res: float = 0.05
) -> tuple[RegionLayout, OccupancyGrid]:
    """Two 4 x 3 m rooms side by side (x 0-4 and 4-8, y 0-3) with 0.1 m walls and, when
    ``door``, a 0.9 m door in the shared wall at y 1.05-1.95."""
    labels = ("bedroom", "bedroom") if same_label else ("kitchen", "hallway")
    layout = RegionLayout.from_boxes([(labels[0], 0, 0, 4, 3), (labels[1], 4, 0, 8, 3)])
    origin = (-0.25, -0.25)
    w, h = int(8.5 / res), int(3.5 / res)
    cells = np.full((h, w), FREE, dtype=np.uint8)
    ys, xs = np.mgrid[0:h, 0:w]
    x = origin[0] + (xs + 0.5) * res
    y = origin[1] + (ys + 0.5) * res
    wall = (
        (np.abs(x - 0) < 0.05)
        | (np.abs(x - 8) < 0.05)
        | (np.abs(y) < 0.05)
        | (np.abs(y - 3) < 0.05)
    )
    wall |= np.abs(x - 4) < 0.05
    outside = (x < -0.05) | (x > 8.05) | (y < -0.05) | (y > 3.05)
    if door:
        wall &= ~((np.abs(x - 4) < 0.06) & (y > 1.05) & (y < 1.95))
    cells[wall | outside] = OCCUPIED
    return layout, OccupancyGrid(cells, res, origin)
