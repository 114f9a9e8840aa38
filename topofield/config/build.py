"""The build config: one typed tree of every stage's config, its presets, its manifest record.

A preset is a whole :class:`BuildConfig` (nerfstudio's ``method_configs`` is the model: a name
-> a complete config tree, e.g. ``method_configs["nerfacto"] = TrainerConfig(...)``).
``paper`` is the configuration of the paper's "Training" section; ``cpu`` (the default) is sized
to train a synthetic apartment in well under a minute on two CPU cores. The presets differ in
the field and its training; ``BuildConfig(preset=NAME)`` takes that preset's field and training
configs where none are given, and :func:`preset_config` is the named tree itself.

The two adapters that make one from outside: ``topofield build``'s arguments
(:func:`topofield.cli.build.build_config_from_args`) and the service's request
(``topofield_service.tasks.from_request``). A built scene's manifest stores
:meth:`BuildConfig.to_record`; :meth:`BuildConfig.from_record` reads it back.
"""

from __future__ import annotations

import copy
import dataclasses
from dataclasses import dataclass
from typing import Any

from topofield.config.records import config_from_dict, config_to_dict
from topofield.errors import UnknownNameError
from topofield.field.model import FieldConfig
from topofield.field.train import TrainConfig
from topofield.query import IndexConfig, QueryConfig
from topofield.rooms import LayoutConfig
from topofield.store import BuildRecord
from topofield.targets.config import TargetConfig
from topofield.topomap.config import MapConfig
from topofield.topomap.validators import ValidatorConfig

__all__ = ["DEFAULT_PRESET", "PRESETS", "BuildConfig", "preset_config"]

DEFAULT_PRESET = "cpu"
"""The preset of ``BuildConfig()``, ``topofield build`` and the service."""


@dataclass
class BuildConfig:
    """Everything that decides how a scene is built."""

    preset: str = DEFAULT_PRESET
    """Field + training preset (:data:`PRESETS`): "cpu" (small, minutes on 2 cores) or
    "paper"; recorded in the manifest."""
    targets: TargetConfig = dataclasses.field(default_factory=TargetConfig)
    """LOP target processing (mode, encoders, sampling)."""
    field: FieldConfig = None  # type: ignore[assignment]  # filled from the preset
    """The field's architecture; not given: the preset's."""
    train: TrainConfig = None  # type: ignore[assignment]  # filled from the preset
    """Training, its time budget (``train.max_seconds``) included; not given: the preset's."""
    index: IndexConfig = dataclasses.field(default_factory=IndexConfig)
    """The query index (voxel, layout, dtype)."""
    query: QueryConfig = dataclasses.field(default_factory=QueryConfig)
    """Query-time settings stored with the scene."""
    map: MapConfig = dataclasses.field(default_factory=MapConfig)
    """Topometric map construction."""
    validator: ValidatorConfig = dataclasses.field(default_factory=ValidatorConfig)
    """Edge validator: the offline prior, or an LLM server."""
    occupancy_resolution: float = 0.05
    """Cell size of the occupancy grid built from the scan (metres)."""
    layout: LayoutConfig = dataclasses.field(default_factory=LayoutConfig)
    """Where the regions come from: the scan's layout, or proposed from its depth (``source``
    ``auto``; also when the scan has none, by default)."""
    evaluate: bool = True
    """Measure the metrics the scan's ground truth supports and store them in the manifest."""
    device: str = "cpu"
    """Torch device of targets, training and the index."""
    refine_poses: bool = False
    """Refine the scan's poses before any stage (``topofield.poses``: frame-to-frame GICP, loop
    closures at revisits, pose-graph optimisation; needs the ``poses`` extra): recorded
    odometry drifts, and walls seen twice apart close the doors."""

    def __post_init__(self) -> None:
        if self.field is None or self.train is None:
            named = preset_config(self.preset)  # the one place a preset is resolved
            self.field = self.field if self.field is not None else named.field
            self.train = self.train if self.train is not None else named.train
        elif "PRESETS" in globals():  # (the presets themselves are made before PRESETS is)
            _check_preset(self.preset)

    @property
    def mode(self) -> str:
        return self.targets.mode

    def with_max_seconds(self, max_seconds: float | None) -> BuildConfig:
        """This config with a training time budget of ``max_seconds`` seconds
        (``train.max_seconds``); None: this config unchanged."""
        if max_seconds is None:
            return self
        return dataclasses.replace(
            self, train=dataclasses.replace(self.train, max_seconds=max_seconds)
        )

    # --- the manifest record ----------------------------------------------------------------

    def to_record(self) -> BuildRecord:
        """The manifest's ``config``: every part as its class writes itself, and ``build``,
        the build-level options (no secrets: the validator without its key).

        ``build.preset`` repeats the manifest's ``preset`` and ``build.max_seconds`` is the
        training budget where it is not the preset's (what ``--max-seconds`` gave), else null:
        both as manifests have always had them; :meth:`from_record` reads neither."""
        given = self.train.max_seconds
        max_seconds = None if given == preset_config(self.preset).train.max_seconds else given
        return BuildRecord(
            build={
                "validator": self.validator.public(),
                "preset": self.preset,
                "max_seconds": max_seconds,
                "occupancy_resolution": self.occupancy_resolution,
                "evaluate": self.evaluate,
                "device": self.device,
                "layout": config_to_dict(self.layout),
                # only when asked for: records of builds without it stay as they were
                **({"refine_poses": True} if self.refine_poses else {}),
            },
            targets=config_to_dict(self.targets),
            field=config_to_dict(self.field),
            train=config_to_dict(self.train),
            index=config_to_dict(self.index),
            query=config_to_dict(self.query),
            map=config_to_dict(self.map),
        )

    @classmethod
    def from_record(cls, record: BuildRecord, preset: str) -> BuildConfig:
        """The config a scene was built with, from its manifest: ``record`` its ``config``,
        ``preset`` its ``preset`` (the one owner of the name). Keys of other versions are
        dropped; what a record lacks takes the preset's or the default (manifests written
        before a part was recorded). The validator comes back without its key."""
        build, named = record.build, preset_config(preset)
        layout = build.get("layout")
        return cls(
            preset=preset,
            targets=TargetConfig.from_dict(record.targets),
            field=config_from_dict(FieldConfig, record.field, strict=False)
            if record.field
            else named.field,
            train=config_from_dict(TrainConfig, record.train, strict=False)
            if record.train
            else named.train,
            index=config_from_dict(
                IndexConfig, _renamed(record.index, RENAMED_INDEX), strict=False
            ),
            query=config_from_dict(QueryConfig, record.query, strict=False),
            map=config_from_dict(MapConfig, record.map, strict=False),
            validator=config_from_dict(ValidatorConfig, build.get("validator"), strict=False),
            occupancy_resolution=float(build.get("occupancy_resolution", 0.05)),
            layout=config_from_dict(LayoutConfig, layout, strict=False)
            if layout
            else LayoutConfig(),
            evaluate=bool(build.get("evaluate", True)),
            device=str(build.get("device", "cpu")),
            refine_poses=bool(build.get("refine_poses", False)),
        )


PRESETS: dict[str, BuildConfig] = {
    # the defaults of both configs are the paper's: 18 levels x 8 features, 2^20 entries per
    # level, base resolution 16, scale 2, one hidden layer of 600; 100 epochs of 3e6 points,
    # batch 12544, lr 1e-4, weight decay 3e-3
    "paper": BuildConfig(preset="paper", field=FieldConfig(), train=TrainConfig()),
    "cpu": BuildConfig(
        preset="cpu",
        field=FieldConfig(
            levels=12,
            features_per_level=4,
            log2_hashmap_size=17,
            base_resolution=8,
            per_level_scale=None,
            finest_resolution=512,
            mlp_depth=1,
            mlp_width=128,
        ),
        train=TrainConfig(
            epochs=5,
            samples_per_epoch=400_000,
            batch_size=4096,
            lr=3e-3,
            weight_decay=0.0,
            lr_decay=0.6,
            # issue 26: 20 s reach the same surface region accuracy as 40 s did (default
            # apartments 101 / 202 / 303 / 9901, idle 2-core AMD EPYC: 0.996 / 0.997 / 0.998 /
            # 0.999 after 244 / 238 / 233 / ~216 steps; 40 s gave 0.996 / 0.997 / 0.998 / 0.999)
            max_seconds=20.0,
            log_every=50,
        ),
    ),
}
"""The named build configs; use :func:`preset_config` for a copy."""


RENAMED_INDEX: dict[str, str] = {"layout": "cache"}
""":class:`IndexConfig` fields renamed since manifests recorded them (old name -> new name)."""


def _renamed(record: dict[str, Any] | None, names: dict[str, str]) -> dict[str, Any] | None:
    """``record`` with its keys renamed by ``names`` (a new key already there wins)."""
    if not record:
        return record
    out = {k: v for k, v in record.items() if k not in names}
    for old, new in names.items():
        if old in record:
            out.setdefault(new, record[old])
    return out


def _check_preset(name: str) -> None:
    if name not in PRESETS:
        raise UnknownNameError(
            f"unknown training preset {name!r}; known presets: {', '.join(sorted(PRESETS))}"
        )


def preset_config(name: str) -> BuildConfig:
    """A copy of the preset ``name``; raises :class:`UnknownNameError` listing the known names."""
    _check_preset(name)
    return copy.deepcopy(PRESETS[name])
