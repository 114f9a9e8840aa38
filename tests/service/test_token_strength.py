"""A weak API token refuses to start (issue 24, item 8): fewer than 16 characters, fewer than
8 different ones (eight spaces was a valid token), or characters a bearer token cannot have."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from pydantic import ValidationError

from topofield_service.settings import Settings


@pytest.mark.parametrize(
    ("token", "why"),
    [
        (" " * 8, "8 characters, fewer than 16"),
        (" " * 16, "1 different characters, fewer than 8"),
        ("a" * 40, "1 different characters"),
        ("abcabcabcabcabcabc", "3 different characters"),
        ("abcdefgh1234567", "15 characters"),
        ("correct horse battery staple", "only letters, digits"),  # a space: not a b64token
        ("token-with-newline\n-abcdefgh", "only letters, digits"),
    ],
)
def test_weak_tokens_are_refused(token: str, why: str, tmp_path: Path) -> None:
    with pytest.raises(ValidationError, match="api_token") as err:
        Settings(store_path=tmp_path / "s", api_token=token)
    assert why in str(err.value)


@pytest.mark.parametrize(
    "token",
    ["abcdefghabcdefgh", "Zm9vYmFyYmF6cXV4Cg==", "robustness-token-7f3a9c0e51", "a.b_c~d+e/f-g1h2"],
)
def test_strong_tokens_are_taken(token: str, tmp_path: Path) -> None:
    s = Settings(store_path=tmp_path / "s", api_token=token)
    assert s.api_token is not None and s.api_token.get_secret_value() == token


@pytest.mark.parametrize(("token", "why"), [(" " * 8, "fewer than 16"), ("abc" * 6, "3 different")])
def test_serve_says_so_in_one_line(token: str, why: str, tmp_path: Path) -> None:
    env = {
        **os.environ,
        "TOPOFIELD_API_TOKEN": token,
        "TOPOFIELD_STORE_PATH": str(tmp_path / "s"),
    }
    p = subprocess.run(
        [sys.executable, "-m", "topofield.cli", "serve"],
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert p.returncode == 2
    lines = [line for line in p.stderr.splitlines() if "api_token" in line]
    assert len(lines) == 1 and "too weak" in lines[0] and why in lines[0], p.stderr
    assert token.strip() == "" or token not in p.stderr  # the secret is not echoed
