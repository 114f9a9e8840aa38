"""The build config: presets are whole trees, the manifest record round-trips, manifests
written before read back to the config they were built with, and ``topofield build``'s
arguments make the config (and the record) they made before."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.build_records import as_now
from topofield.cli import build_config_from_args, build_parser
from topofield.config.build import DEFAULT_PRESET, PRESETS, BuildConfig, preset_config
from topofield.errors import UnknownNameError
from topofield.field.train import get_preset
from topofield.rooms import LayoutConfig, NamingConfig
from topofield.store import BuildRecord, SceneManifest
from topofield.targets.config import TargetConfig
from topofield.topomap.validators import ValidatorConfig

DATA = Path(__file__).parent / "data"
BEFORE = json.loads((DATA / "build-records-before-issue31.json").read_text())
"""Records of topofield 18ae0a2: ``topofield build`` with ``argv``, the service with ``options``."""


def on_disk(record: BuildRecord) -> BuildRecord:
    """``record`` as a manifest holds it: written as JSON and read back."""
    return BuildRecord.model_validate(json.loads(json.dumps(record.model_dump(mode="json"))))


def without_progress_bar(config: BuildConfig) -> BuildConfig:
    """What ``build_scene`` builds with (and records): the trainer draws no progress bar."""
    return dataclasses.replace(config, train=dataclasses.replace(config.train, progress=False))


def cli_config(argv: list[str]) -> BuildConfig:
    return build_config_from_args(
        build_parser().parse_args(["build", "SCAN", "--scene-id", "s", *argv])
    )


def test_presets_are_whole_trees() -> None:
    assert set(PRESETS) == {"cpu", "paper"} and DEFAULT_PRESET == "cpu"
    for name, tree in PRESETS.items():
        assert isinstance(tree, BuildConfig) and tree.preset == name
        assert BuildConfig(preset=name) == tree  # the preset's field and training configs
        assert get_preset(name) == (tree.field, tree.train)  # the thin view
    assert BuildConfig() == PRESETS["cpu"]
    assert PRESETS["paper"].field.levels == 18 and PRESETS["cpu"].field.levels == 12
    assert PRESETS["cpu"].train.max_seconds == 20.0 and PRESETS["paper"].train.max_seconds is None


def test_preset_config_is_a_copy_and_unknown_names_are_listed() -> None:
    copy = preset_config("paper")
    copy.field.levels = 3
    copy.train.max_seconds = 1.0
    assert PRESETS["paper"].field.levels == 18 and PRESETS["paper"].train.max_seconds is None
    for make in (lambda: preset_config("huge"), lambda: BuildConfig(preset="huge")):
        with pytest.raises(UnknownNameError, match="huge") as err:
            make()
        assert "cpu" in str(err.value) and "paper" in str(err.value)
    with pytest.raises(UnknownNameError, match="huge"):  # also with every part given
        BuildConfig(preset="huge", field=copy.field, train=copy.train)


def test_given_parts_win_over_the_preset() -> None:
    fc, _ = get_preset("cpu")
    config = BuildConfig(preset="paper", field=fc)
    assert config.field == fc and config.train == PRESETS["paper"].train
    assert config.with_max_seconds(None) is config
    budget = config.with_max_seconds(9.5)
    assert budget.train.max_seconds == 9.5 and config.train.max_seconds is None
    assert dataclasses.replace(budget.train, max_seconds=None) == config.train


@st.composite
def configs(draw: st.DrawFn) -> BuildConfig:
    """A preset's tree with some of every kind of part changed."""
    config = preset_config(draw(st.sampled_from(sorted(PRESETS))))
    rooms = draw(
        st.none() | st.lists(st.sampled_from(["kitchen", "bath", "hall"]), min_size=1, unique=True)
    )
    layout = LayoutConfig(source=draw(st.sampled_from(["default", "scan", "auto"])))
    if rooms:
        layout = dataclasses.replace(layout, naming=NamingConfig(room_types=tuple(rooms)))
    validator = ValidatorConfig()
    if draw(st.booleans()):
        url = draw(st.sampled_from(["http://127.0.0.1:8080/v1", "https://llm.example/v1"]))
        validator = ValidatorConfig("llm", url, draw(st.text("abc-0123", min_size=1)))
    config = dataclasses.replace(
        config,
        targets=TargetConfig(mode=draw(st.sampled_from(["topofield", "clipfield"]))),
        evaluate=draw(st.booleans()),
        device=draw(st.sampled_from(["cpu", "cuda:0"])),
        occupancy_resolution=draw(st.floats(0.01, 0.5)),
        validator=validator,
        layout=layout,
    )
    lr, levels = draw(st.none() | st.floats(1e-5, 1e-1)), draw(st.none() | st.integers(2, 18))
    if lr is not None:
        config = dataclasses.replace(config, train=dataclasses.replace(config.train, lr=lr))
    if levels is not None:
        config = dataclasses.replace(config, field=dataclasses.replace(config.field, levels=levels))
    return config.with_max_seconds(draw(st.none() | st.floats(0.5, 7 * 24 * 3600.0)))


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(configs())
def test_record_round_trips(config: BuildConfig) -> None:
    record = on_disk(config.to_record())
    assert BuildConfig.from_record(record, config.preset) == config
    assert record.build["preset"] == config.preset  # repeated, as manifests always had it
    budget = record.build["max_seconds"]
    preset_budget = PRESETS[config.preset].train.max_seconds
    assert budget == (
        None if config.train.max_seconds == preset_budget else config.train.max_seconds
    )


def test_the_record_keeps_no_key() -> None:
    config = BuildConfig(
        validator=ValidatorConfig("llm", "http://127.0.0.1:9/v1", "m", "sk-secret")
    )
    record = config.to_record()
    assert "sk-secret" not in json.dumps(record.model_dump(mode="json"))
    back = BuildConfig.from_record(on_disk(record), "cpu")
    assert back.validator == dataclasses.replace(config.validator, llm_api_key=None)


@pytest.mark.parametrize("case", BEFORE["cli"], ids=lambda c: " ".join(c["argv"]) or "defaults")
def test_build_arguments_make_the_config_and_record_they_made_before(case: dict[str, Any]) -> None:
    config = without_progress_bar(cli_config(case["argv"]))
    assert config.preset == case["preset"]
    assert config.to_record().model_dump(mode="json") == as_now(case["config"])  # the bundle format
    assert (
        BuildConfig.from_record(on_disk(BuildRecord(**as_now(case["config"]))), case["preset"])
        == config
    )


def test_a_manifest_written_before_reads_back_to_its_build_config() -> None:
    """A whole manifest that ``topofield build --max-seconds 3 --no-eval --room-types ...``
    wrote before (its detector ``auto`` resolved to the scan's annotations by the build)."""
    manifest = SceneManifest.model_validate(
        json.loads((DATA / "manifest-before-issue31.json").read_text())
    )
    argv = ["--max-seconds", "3", "--no-eval", "--room-types", "kitchen,bathroom,bedroom,hallway"]
    built = without_progress_bar(cli_config(argv))
    built = dataclasses.replace(
        built, targets=dataclasses.replace(built.targets, detector="annotations")
    )
    # built with the outline simplification of then (issue 25 changed its default)
    segment = dataclasses.replace(built.layout.segment, simplify=0.08)
    built = dataclasses.replace(built, layout=dataclasses.replace(built.layout, segment=segment))
    back = BuildConfig.from_record(manifest.config, manifest.preset)
    assert back == built
    assert back.train.max_seconds == 3.0 and back.layout.naming.room_types[0] == "kitchen"
    assert back.to_record().model_dump(mode="json") == as_now(
        manifest.config.model_dump(mode="json"), new_defaults=False
    )


def test_a_record_without_parts_takes_the_presets() -> None:
    """Manifests of other versions: unknown keys dropped, missing parts the preset's."""
    record = BuildRecord(build={"evaluate": False, "future": 1}, train={}, field={})
    back = BuildConfig.from_record(record, "paper")
    assert back == dataclasses.replace(PRESETS["paper"], evaluate=False)
