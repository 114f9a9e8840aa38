"""The CLI answers every mistake with one line and exit 2 (issue 24, item 14): points that are
not numbers, a ``--store`` that is a file, a read-only command on a store that does not exist
(which must create nothing), an image that is not an image, bad settings for ``serve``."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from topofield.cli import main


def one_error_line(capsys: pytest.CaptureFixture[str]) -> str:
    """The single stderr line of the last command (no traceback, no second line)."""
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith("topofield: error: ") and "Traceback" not in err[0]
    return err[0]


def test_region_points_that_are_not_numbers(
    scene_store: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    store = ["--store", str(scene_store)]
    assert main(["query", "small", "region", "a", "b", "c", *store]) == 2
    assert "X Y Z" in one_error_line(capsys)
    assert main(["query", "small", "region", "1", "2", *store]) == 2
    assert "triples" in one_error_line(capsys)


def test_query_image_that_is_not_an_image(
    scene_store: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    fake = tmp_path / "photo.png"
    fake.write_text("this is not a picture\n")
    assert main(["query", "small", "image", str(fake), "--store", str(scene_store)]) == 2
    line = one_error_line(capsys)
    assert str(fake) in line and "not an image" in line
    assert "BytesIO" not in line and "0x" not in line
    assert main(["query", "small", "text", "a", "b", "--store", str(scene_store)]) == 2
    assert "one argument" in one_error_line(capsys)


@pytest.mark.parametrize(
    "argv",
    [
        ["query", "small", "region", "0", "0", "0"],
        ["map", "small"],
        ["plan", "small", "--from", "0,0,0", "--to", "kitchen"],
        ["eval", "small"],
    ],
)
def test_store_that_is_a_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], argv: list[str]
) -> None:
    store = tmp_path / "store.txt"
    store.write_text("not a store")
    assert main([*argv, "--store", str(store)]) == 2
    assert "is a file" in one_error_line(capsys)


def test_build_with_a_store_that_is_a_file(
    tiny_scan_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    store = tmp_path / "store.txt"
    store.write_text("not a store")
    argv = ["build", str(tiny_scan_dir), "--scene-id", "t", "--store", str(store), "--quiet"]
    assert main(argv) == 2  # refused before the scan is read or anything is trained
    assert "is a file" in one_error_line(capsys)


@pytest.mark.parametrize(
    "argv",
    [
        ["query", "small", "region", "0", "0", "0"],
        ["query", "small", "text", "sink"],
        ["map", "small"],
        ["plan", "small", "--from", "0,0,0", "--to", "kitchen"],
        ["eval", "small"],
    ],
)
def test_read_only_command_on_a_mistyped_store_creates_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], argv: list[str]
) -> None:
    store = tmp_path / "stroe"
    assert main([*argv, "--store", str(store)]) == 2
    assert "does not exist" in one_error_line(capsys)
    assert not store.exists()


def test_serve_with_a_store_that_is_a_file(tmp_path: Path) -> None:
    """The real ``topofield serve`` process: refused at start, one line, exit 2 (it would
    serve forever otherwise; the timeout is only a guard)."""
    store = tmp_path / "store.txt"
    store.write_text("not a store")
    run = subprocess.run(
        [sys.executable, "-m", "topofield.cli", "serve", "--store", str(store), "--port", "9"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert run.returncode == 2
    err = run.stderr.strip().splitlines()
    assert len(err) == 1 and "not a directory" in err[0], err
