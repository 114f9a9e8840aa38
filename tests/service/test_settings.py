"""Settings: TOPOFIELD_* variables, validated; an invalid one stops the service."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import pytest
from pydantic import ValidationError

from tests.service.live import serve_refused
from topofield_service.settings import Settings


def test_environment_and_lists(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setenv("TOPOFIELD_STORE_PATH", str(tmp_path / "s"))
    monkeypatch.setenv("TOPOFIELD_PORT", "9001")
    monkeypatch.setenv("TOPOFIELD_ZENOH_LISTEN", "tcp/127.0.0.1:7447, tcp/127.0.0.1:7448")
    monkeypatch.setenv("TOPOFIELD_ZENOH_CONNECT", '["tcp/10.0.0.1:7447"]')
    monkeypatch.setenv("TOPOFIELD_API_TOKEN", "0123456789abcdef")
    s = Settings()
    assert s.store_path == tmp_path / "s" and s.port == 9001
    assert s.zenoh_listen == ["tcp/127.0.0.1:7447", "tcp/127.0.0.1:7448"]
    assert s.zenoh_connect == ["tcp/10.0.0.1:7447"]
    assert s.api_token is not None and "0123456789abcdef" not in repr(s)
    assert s.public()["api_token"] == "set"
    assert s.effective_scan_root == (tmp_path).resolve()
    assert s.max_points_per_request == 100_000 and s.max_image_bytes == 8 * 1024 * 1024


@pytest.mark.parametrize(
    ("bad", "why"),
    [  # why: the setting pydantic names (its own line), then the cause; or the model's words
        ({"port": 70000}, r"\nport\n.*less than or equal to 65535"),
        ({"max_loaded_scenes": 0}, r"\nmax_loaded_scenes\n.*greater than or equal to 1"),
        ({"zenoh_listen": ["localhost:7447"]}, r"\nzenoh_listen\n.*is not a zenoh endpoint"),
        ({"zenoh_mode": "router"}, r"\nzenoh_mode\n.*'peer' or 'client'"),
        ({"zenoh_enabled": True, "zenoh_mode": "client"}, "client mode needs zenoh_connect"),
        ({"api_token": "short"}, r"\napi_token\n\s+Value error"),
        ({"device": "gpu"}, r"\ndevice\n.*device must be cpu, cuda, cuda:N or mps, got 'gpu'"),
        ({"max_body_bytes": 5000, "max_image_bytes": 10000}, "max_body_bytes must be at least"),
        ({"llm_url": "http://localhost:8080/v1"}, "set both llm_url and llm_model"),
        ({"llm_url": "ftp://x", "llm_model": "m"}, r"\nllm_url\n.*must be an http\(s\) URL"),
        ({"scan_root": "/no/such/dir"}, r"\nscan_root\n.*/no/such/dir is not a directory"),
        ({"unknown_setting": 1}, r"\nunknown_setting\n.*Extra inputs are not permitted"),
    ],
)
def test_invalid_settings_are_refused(bad: dict[str, Any], why: str, tmp_path: Path) -> None:
    with pytest.raises(ValidationError, match=why):
        Settings(store_path=tmp_path / "s", **bad)


def test_serve_refuses_to_start_on_an_invalid_setting(tmp_path: Path) -> None:
    env = {**os.environ, "TOPOFIELD_ZENOH_LISTEN": "garbage", "TOPOFIELD_STORE_PATH": str(tmp_path)}
    err = serve_refused("--zenoh", env=env)
    assert "zenoh_listen" in err and "not a zenoh endpoint" in err


def test_ros2_settings(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setenv("TOPOFIELD_ROS2_ENABLED", "true")
    monkeypatch.setenv("TOPOFIELD_ROS2_DOMAIN_ID", "7")
    monkeypatch.setenv("TOPOFIELD_ROS2_NAMESPACE", "/fleet/maps")
    s = Settings(store_path=tmp_path / "s")
    assert s.ros2_enabled and s.ros2_domain_id == 7 and s.ros2_namespace == "/fleet/maps"
    assert s.ros2_frame_id == "map" and s.ros2_node_name == "topofield"
    for bad, why in (
        ({"ros2_namespace": "fleet"}, r"\nros2_namespace\n.*should match pattern"),  # relative
        ({"ros2_namespace": "/fleet/"}, r"\nros2_namespace\n.*should match pattern"),
        ({"ros2_namespace": "/9lives"}, r"\nros2_namespace\n.*should match pattern"),
        ({"ros2_domain_id": 233}, r"\nros2_domain_id\n.*less than or equal to 232"),
        ({"ros2_frame_id": "map frame"}, r"\nros2_frame_id\n.*should match pattern"),
        ({"ros2_node_name": "topo-field"}, r"\nros2_node_name\n.*should match pattern"),
        # ROS 2 on zenoh in client mode needs a router to connect to
        ({"zenoh_mode": "client"}, "client mode needs zenoh_connect"),
    ):
        with pytest.raises(ValidationError, match=why):
            Settings(store_path=tmp_path / "s", **bad)
