"""The bench journal (onboard/bench/journal.py): an interrupted bench resumes with the figures
of an uninterrupted run, flying only the episodes it had not finished."""

from __future__ import annotations

import json

import pytest

import onboard.bench.cli as bench_cli
from onboard.cli import main

ARGV = [
    "bench",
    "--suite",
    "synth",
    "--planner",
    "is",
    "--budget",
    "16",
    "--episodes",
    "6",
    "--workers",
    "1",
    "--quiet",
]


def _journals(tmp_path, stem):
    return sorted(tmp_path.glob(f"{stem}.*.journal.jsonl"))


def test_an_interrupted_bench_resumes_where_it_stopped_with_the_same_figures(tmp_path, monkeypatch, capsys):
    assert main([*ARGV, "--json", str(tmp_path / "whole.json")]) == 0
    assert _journals(tmp_path, "whole") == []  # removed once the run is on disk

    real, flown = bench_cli.run_one, []

    def interrupted(ep, opts):
        if ep.index == 3:
            raise KeyboardInterrupt  # Ctrl-C, a kill, a session's end
        flown.append(ep.index)
        return real(ep, opts)

    monkeypatch.setattr(bench_cli, "run_one", interrupted)
    capsys.readouterr()
    assert main([*ARGV, "--json", str(tmp_path / "cut.json")]) == 130
    assert flown == [0, 1, 2] and not (tmp_path / "cut.json").exists()
    (journal,) = _journals(tmp_path, "cut")
    assert f"3 finished episodes kept in {journal}" in capsys.readouterr().err
    assert len(journal.read_text().splitlines()) == 1 + 3  # header + the three finished episodes

    # The same command without --resume would throw those away: it refuses, in one line.
    capsys.readouterr()
    assert main([*ARGV, "--json", str(tmp_path / "cut.json")]) == 2
    err = capsys.readouterr().err.strip()
    assert "--resume" in err and len(err.splitlines()) == 1

    # A kill mid-write leaves a torn last line: that episode is flown again, and a second
    # interruption after it still leaves a journal that resumes (the torn line was cut, not
    # continued by the next record).
    with journal.open("a") as f:
        f.write('{"index": 3, "metr')
    flown.clear()

    def interrupted_again(ep, opts):
        if ep.index == 4:
            raise KeyboardInterrupt
        flown.append(ep.index)
        return real(ep, opts)

    monkeypatch.setattr(bench_cli, "run_one", interrupted_again)
    assert main([*ARGV, "--json", str(tmp_path / "cut.json"), "--resume"]) == 130
    assert flown == [3]
    assert len(journal.read_text().splitlines()) == 1 + 4
    flown.clear()
    monkeypatch.setattr(bench_cli, "run_one", lambda ep, opts: (flown.append(ep.index), real(ep, opts))[1])
    assert main([*ARGV, "--json", str(tmp_path / "cut.json"), "--resume"]) == 0
    assert flown == [4, 5]
    assert (tmp_path / "cut.csv").read_text() == (tmp_path / "whole.csv").read_text()
    whole, cut = (json.loads((tmp_path / f"{n}.json").read_text()) for n in ("whole", "cut"))
    assert cut.pop("resumed_episodes") == 4 and whole.pop("resumed_episodes") == 0
    cut.pop("wall_s"), whole.pop("wall_s")
    assert cut == whole
    assert _journals(tmp_path, "cut") == []


def test_other_options_keep_their_own_journal_and_resume_needs_json(tmp_path, capsys):
    from onboard.bench.journal import Journal
    from onboard.errors import UserError

    a = Journal(tmp_path / "f.json", {"planner": "is", "budget": 16})
    b = Journal(tmp_path / "f.json", {"planner": "is", "budget": 32})
    assert a.path != b.path  # e.g. a run and its --baseline arm
    a.open(fresh=True)
    a.close()
    assert a.load() == {}
    a.path.write_text(a.path.read_text() + "not json\n" + '{"index": 0}\n')
    with pytest.raises(UserError, match="not a journal line"):
        a.load()
    assert main([*ARGV, "--resume"]) == 2
    assert "give --json" in capsys.readouterr().err


def test_a_tta_journal_is_keyed_by_the_tta_rule_too(monkeypatch):
    """A journal of a TTA arm names the onboard rule's constants, so episodes flown under another
    default are never resumed as this one's; an arm without TTA does not depend on them."""
    from dataclasses import replace

    import onboard.vision.tta_onboard as tta_onboard
    from onboard.bench.journal import options_key
    from onboard.bench.suites import BenchOptions

    plain = BenchOptions("synth", "out", "is", 16, seed=3)
    tta = replace(plain, tta=True, tta_scope="mlp")
    before = {o.tta: options_key(bench_cli.journal_options(o)) for o in (plain, tta)}
    assert bench_cli.journal_options(tta)["tta_rule"] == tta_onboard.rule_constants()
    assert "tta_rule" not in bench_cli.journal_options(plain)
    monkeypatch.setattr(tta_onboard, "HABITAT_FALLBACK", not tta_onboard.HABITAT_FALLBACK)
    after = {o.tta: options_key(bench_cli.journal_options(o)) for o in (plain, tta)}
    assert after[False] == before[False] and after[True] != before[True]
