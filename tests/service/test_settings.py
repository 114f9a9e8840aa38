"""Settings: TOPOFIELD_* variables, validated; an invalid one stops the service."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from pydantic import ValidationError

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
    "bad",
    [
        {"port": 70000},
        {"max_loaded_scenes": 0},
        {"zenoh_listen": ["localhost:7447"]},
        {"zenoh_mode": "router"},
        {"zenoh_enabled": True, "zenoh_mode": "client"},
        {"api_token": "short"},
        {"device": "gpu"},
        {"max_body_bytes": 5000, "max_image_bytes": 10000},
        {"llm_url": "http://localhost:8080/v1"},
        {"llm_url": "ftp://x", "llm_model": "m"},
        {"scan_root": "/no/such/dir"},
        {"unknown_setting": 1},
    ],
)
def test_invalid_settings_are_refused(bad: dict[str, Any], tmp_path: Path) -> None:
    with pytest.raises(ValidationError):
        Settings(store_path=tmp_path / "s", **bad)


def test_serve_refuses_to_start_on_an_invalid_setting(tmp_path: Path) -> None:
    env = {**os.environ, "TOPOFIELD_ZENOH_LISTEN": "garbage", "TOPOFIELD_STORE_PATH": str(tmp_path)}
    p = subprocess.run(
        [sys.executable, "-m", "topofield.cli", "serve", "--zenoh"],
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert p.returncode == 2
    assert "zenoh_listen" in p.stderr and "not a zenoh endpoint" in p.stderr


def test_ros2_settings(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setenv("TOPOFIELD_ROS2_ENABLED", "true")
    monkeypatch.setenv("TOPOFIELD_ROS2_DOMAIN_ID", "7")
    monkeypatch.setenv("TOPOFIELD_ROS2_NAMESPACE", "/fleet/maps")
    s = Settings(store_path=tmp_path / "s")
    assert s.ros2_enabled and s.ros2_domain_id == 7 and s.ros2_namespace == "/fleet/maps"
    assert s.ros2_frame_id == "map" and s.ros2_node_name == "topofield"
    for bad in (
        {"ros2_namespace": "fleet"},  # not absolute
        {"ros2_namespace": "/fleet/"},
        {"ros2_namespace": "/9lives"},
        {"ros2_domain_id": 233},
        {"ros2_frame_id": "map frame"},
        {"ros2_node_name": "topo-field"},
        {"zenoh_mode": "client"},  # ROS 2 on zenoh in client mode needs a router to connect to
    ):
        with pytest.raises(ValidationError):
            Settings(store_path=tmp_path / "s", **bad)
