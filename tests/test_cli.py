"""The `searchtta` entry point: --version, help listing every command."""

from __future__ import annotations

from importlib.metadata import version

import pytest

from onboard.cli import COMMANDS, main


def test_version_prints_the_installed_distribution_version(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["--version"])
    assert exit_info.value.code == 0
    assert capsys.readouterr().out.strip() == f"searchtta {version('search-tta-onboard')}"


def test_help_lists_every_command(capsys):
    assert main([]) == 0
    text = capsys.readouterr().out
    for _, name in COMMANDS:
        assert name in text


@pytest.fixture
def broken_commands(tmp_path, monkeypatch):
    """Two extra commands: one whose module does not exist, one whose module raises on import."""
    (tmp_path / "searchtta_raises_on_import.py").write_text("raise RuntimeError('boom\\nsecond line')\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr(
        "onboard.cli.COMMANDS",
        [*COMMANDS, ("searchtta_no_such_module", "ghost"), ("searchtta_raises_on_import", "boom")],
    )


def test_a_command_whose_import_fails_is_listed_with_the_reason(broken_commands, capsys):
    assert main([]) == 0
    text = " ".join(capsys.readouterr().out.split())  # argparse wraps help lines
    assert "ghost (unavailable: ModuleNotFoundError: No module named 'searchtta_no_such_module')" in text
    assert "boom (unavailable: RuntimeError: boom)" in text
    assert "run" in text  # the others are still there


@pytest.mark.parametrize(
    "argv, line",
    [
        (
            ["ghost"],
            "searchtta ghost: unavailable: ModuleNotFoundError: No module named 'searchtta_no_such_module'",
        ),
        (["boom", "--any", "args"], "searchtta boom: unavailable: RuntimeError: boom"),
    ],
)
def test_running_a_command_whose_import_fails_says_why_in_one_line(broken_commands, capsys, argv, line):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err == line + "\n"
