"""The service's build configs: a request's build options make the config (and the manifest
record) they made before, and a rebuild reads its scene's config back from the manifest."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import pytest

from tests.build_records import as_now
from topofield.config.build import BuildConfig
from topofield.store import BuildRecord, SceneManifest
from topofield_client.models import BuildOptions
from topofield_service.settings import Settings
from topofield_service.tasks import from_request, rebuild_config

DATA = Path(__file__).parent.parent / "data"
BEFORE = json.loads((DATA / "build-records-before-issue31.json").read_text())
"""Records of topofield 18ae0a2 (before issue 31)."""
REBUILT = json.loads((DATA / "rebuild-records-before-issue31.json").read_text())


def without_progress_bar(config: BuildConfig) -> BuildConfig:
    """What ``build_scene`` builds with (and records): the trainer draws no progress bar."""
    return dataclasses.replace(config, train=dataclasses.replace(config.train, progress=False))


@pytest.fixture()
def service_settings(tmp_path: Path) -> Settings:
    return Settings(store_path=str(tmp_path))


@pytest.mark.parametrize("case", BEFORE["service"], ids=lambda c: json.dumps(c["options"]))
def test_build_options_make_the_config_and_record_they_made_before(
    case: dict[str, Any], service_settings: Settings
) -> None:
    config = without_progress_bar(from_request(BuildOptions(**case["options"]), service_settings))
    assert config.preset == case["preset"]
    assert config.to_record().model_dump(mode="json") == as_now(case["config"])
    assert BuildConfig.from_record(BuildRecord(**as_now(case["config"])), case["preset"]) == config


def test_the_service_builds_on_its_device_with_its_llm(tmp_path: Path) -> None:
    settings = Settings(
        store_path=str(tmp_path), device="cuda:1", llm_url="http://127.0.0.1:9/v1", llm_model="m"
    )
    config = from_request(BuildOptions(validator="llm", max_seconds=5), settings)
    assert config.device == "cuda:1" and config.train.max_seconds == 5
    assert (config.validator.kind, config.validator.llm_model) == ("llm", "m")


@pytest.mark.parametrize("max_seconds", [None, 7.0])
def test_a_rebuild_reads_the_config_it_was_built_with(
    max_seconds: float | None, service_settings: Settings
) -> None:
    manifest = SceneManifest.model_validate(
        json.loads((DATA / "manifest-before-issue31.json").read_text())
    )
    config = without_progress_bar(rebuild_config(manifest, service_settings, max_seconds))
    before = REBUILT["none" if max_seconds is None else "seven"]
    assert config.preset == before["preset"] == manifest.preset
    record = config.to_record().model_dump(mode="json")
    if max_seconds is None:
        # the one value that differs: the scene's 3 s budget (not the preset's) carries
        # over, and build.max_seconds now says so where before it said null (no override)
        assert record["build"]["max_seconds"] == 3.0 == config.train.max_seconds
        assert before["config"]["build"]["max_seconds"] is None
        record["build"]["max_seconds"] = None
    assert record == as_now(before["config"])
    assert config.layout.source == "scan" and config.device == service_settings.device
