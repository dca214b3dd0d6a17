"""`searchtta profile`'s verdict: what was checked, measured against each budget, with units."""

from __future__ import annotations

import json

from onboard.cli import main
from onboard.tools.profile_cli import _budget_checks, verdict

BUDGETS = {
    "first_map_s": 30.0,
    "tta_update_s": 0.5,
    "min_speedup_vs_reference": 25,
    "kmeans_s": 1,
    "peak_rss_mb": 6000,
}


def test_verdict_names_every_budget_with_units_and_how_it_failed():
    result = {
        "first_map_s": 1.234,
        "tta_update_s": {"head": 0.4123},
        "speedup_vs_reference": 20.0,
        "kmeans_s": None,
        "peak_rss_mb": 812.3,
    }
    line = verdict("x86-cpu-2", _budget_checks(result, BUDGETS, "head"), "head")
    assert line == (
        "profile x86-cpu-2: 3 of 5 budgets met: first score map 1.23 s <= 30 s; TTA update (scope head) "
        "412 ms <= 500 ms; speed-up vs the reference update 20.0x OVER BUDGET (needs >= 25.0x); "
        "k-means regions not measured (budget <= 1 s); peak memory 812 MiB <= 6000 MiB"
    )
    met = {**result, "speedup_vs_reference": 30.0, "kmeans_s": 0.2}
    assert verdict("p", _budget_checks(met, BUDGETS, "head"), "head").startswith(
        "profile p: all 5 budgets met: "
    )
    assert verdict("bare", {}, "head") == (
        "profile bare sets no budgets: nothing was checked (budgets: in the profile, docs/profiles.md)"
    )


def test_profile_command_ends_with_the_verdict_line(tmp_path, capsys):
    cfg = tmp_path / "tiny.json"
    cfg.write_text(
        json.dumps(
            {
                "image_size": 56,
                "patch_size": 14,
                "hidden_size": 32,
                "num_hidden_layers": 2,
                "num_attention_heads": 2,
                "intermediate_size": 64,
                "projection_dim": 512,
            }
        )
    )
    argv = [
        "profile",
        "--arch-config",
        str(cfg),
        "--profile",
        "x86-cpu-2",
        "--scopes",
        "mlp",
        "--repeats",
        "1",
        "--tiles",
        "1",
        "--threads",
        "1",
        "--steps",
        "30",
        "--positives",
        "2",
        "--json",
        str(tmp_path / "p.json"),
    ]
    assert main(argv) == 0
    out = capsys.readouterr().out.strip().splitlines()
    budgets = json.loads((tmp_path / "p.json").read_text())["budgets"]
    assert out[-1] == verdict(
        "x86-cpu-2", budgets, "mlp"
    )  # the last line, not wrapped (mlp: the profile's scope)
    assert "FAIL (or none set)" not in " ".join(out)
