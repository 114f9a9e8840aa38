"""The CLI as people type it: ``--version``, ``python -m topofield``, help text on every
option of every command (the service's too), ``mcp`` finding the store as every command does."""

from __future__ import annotations

import subprocess
import sys
from importlib.metadata import version
from pathlib import Path

import pytest

from topofield.cli import build_parser, main
from topofield.cli.help import missing_help


def test_every_option_of_every_command_has_help() -> None:
    assert missing_help(build_parser()) == []


def test_version(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as done:
        main(["--version"])
    assert done.value.code == 0
    assert capsys.readouterr().out.strip() == f"topofield {version('topofield')}"


def test_python_dash_m_topofield() -> None:
    p = subprocess.run(
        [sys.executable, "-m", "topofield", "--help"], capture_output=True, text=True, timeout=120
    )
    assert p.returncode == 0, p.stderr
    assert p.stdout.startswith("usage: topofield") and "scan" in p.stdout and "serve" in p.stdout


def test_help_explains_the_options(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        main(["build", "--help"])
    text = capsys.readouterr().out
    for words in ("field and training preset", "edge validator", "torch device"):
        assert words in text, words


def test_mcp_finds_the_store_as_every_command(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    pytest.importorskip("mcp")
    monkeypatch.setenv("TOPOFIELD_STORE_PATH", str(tmp_path / "nowhere"))
    assert main(["mcp"]) == 2  # one line, exit 2: the same mistake as `topofield eval` makes
    err = capsys.readouterr().err
    assert err.startswith("topofield: error: store") and str(tmp_path / "nowhere") in err
    assert main(["eval", "x"]) == 2
    assert capsys.readouterr().err.startswith("topofield: error: store")


def test_a_region_query_loads_no_sentence_encoder(scene_store: Path) -> None:
    """``topofield query S region ...`` never uses the text encoder, so it never loads it (the
    encoders of a CLI scene load on first use); a text query then loads and uses it."""
    code = (
        "import sys\n"
        "from topofield.cli import main\n"
        f"rc = main(['query', 'small', 'region', '1', '1', '1', '--store', {str(scene_store)!r}])\n"
        "print('RESULT', rc, 'sentence_transformers' in sys.modules)\n"
        f"rc = main(['query', 'small', 'text', 'bed in the bedroom', '--store', {str(scene_store)!r}])\n"
        "print('RESULT', rc, 'sentence_transformers' in sys.modules)\n"
    )
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    results = [line.split()[1:] for line in p.stdout.splitlines() if line.startswith("RESULT")]
    assert results == [["0", "False"], ["0", "True"]], p.stdout[-2000:]
