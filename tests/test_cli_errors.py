"""The CLI answers every mistake with one line and exit 2 (issue 24, item 14): points that are
not numbers, a ``--store`` that is a file, a read-only command on a store that does not exist
(which must create nothing), an image that is not an image, bad settings for ``serve``.

Every command keeps one convention (issue 28, ``topofield.cli.EXIT_STATUS``, printed by
``topofield --help``): 0 done, 1 ran and did not succeed, 2 a mistake in the command line or in
what it names, 130 interrupted; the last tests check one case of each kind on several commands.
"""

from __future__ import annotations

import errno
import subprocess
import sys
from pathlib import Path

import pytest

from topofield.cli import EXIT_FAILED, EXIT_STATUS, EXIT_USAGE, build_parser, exit_status, main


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


# --- one convention of exit statuses (issue 28) -------------------------------------------------
@pytest.mark.parametrize(
    "argv",
    [
        ["build"],  # a missing argument
        ["query", "small", "colour", "red"],  # not one of the choices
        ["plan", "small", "--to", "kitchen"],  # a missing required option
        ["scan", "check", "scan", "--no-such-option"],
        ["serve", "--port", "eighty"],  # the service's plugin command, a bad value
    ],
)
def test_usage_errors_exit_2(argv: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as done:
        main(argv)
    assert done.value.code == EXIT_USAGE
    assert "usage: topofield" in capsys.readouterr().err


@pytest.mark.parametrize(
    "argv",
    [
        ["query", "nope", "region", "0", "0", "0"],  # a scene that is not in the store
        ["map", "nope"],
        ["plan", "small", "--from", "0,0,0", "--to", "99999"],  # a goal vertex not in the map
        ["plan", "small", "--from", "99999", "--to", "0"],  # a start vertex not in the map
    ],
)
def test_what_names_nothing_exits_2(
    argv: list[str], scene_store: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A scene id or vertex id that names nothing is the same mistake on every command: one
    line, exit 2 (``plan`` answered 1, its "no path" status, for an unknown vertex)."""
    assert main([*argv, "--store", str(scene_store)]) == EXIT_USAGE
    line = one_error_line(capsys)
    assert "nope" in line or "not in the map" in line, line


def test_a_plan_with_no_route_exits_1(
    scene_store: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A start far outside the map is a real place with no route from it: the command ran and
    did not succeed (1), said in one line."""
    from topofield.scene import Scene
    from topofield.store import SceneStore

    scene = Scene.load(SceneStore(scene_store), "small", defer_encoders=True)
    assert scene.topomap is not None
    goal = str(scene.topomap.regions()[0].id)
    argv = ["plan", "small", "--from", "500,500,1", "--to", goal, "--store", str(scene_store)]
    assert main(argv) == EXIT_FAILED
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("topofield: no path (start_not_free)"), err


def test_the_service_module_keeps_the_convention(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``python -m topofield_service.cli`` (the service's own entry) answers a mistake as
    ``topofield`` does: one line, exit 2 (it raised the error with a traceback, exit 1)."""
    from topofield_service.cli import main as service_main

    assert service_main(["mcp", "--store", str(tmp_path / "nowhere")]) == EXIT_USAGE
    assert "does not exist" in one_error_line(capsys)


def test_system_failures_exit_1_and_path_mistakes_2() -> None:
    """An OS error of a path given (missing, a folder, no access) is a mistake; one of the
    system under the command (disk full, I/O error) is a failure."""
    assert exit_status(FileNotFoundError(errno.ENOENT, "no such file")) == EXIT_USAGE
    assert exit_status(PermissionError(errno.EACCES, "denied")) == EXIT_USAGE
    assert exit_status(OSError(errno.ENOSPC, "no space left on device")) == EXIT_FAILED
    assert exit_status(OSError(errno.EIO, "input/output error")) == EXIT_FAILED


def test_help_states_the_convention() -> None:
    text = build_parser().format_help()
    assert EXIT_STATUS in text
    for status in ("0 ", "1 ", "2 ", "130 "):
        assert f"\n  {status}" in text
