"""Without the AVS-Bench folder the benches say what it holds and how to get it (one line, exit 2)."""

from __future__ import annotations

from onboard.cli import main


def test_missing_data_names_the_files_and_the_command_that_fetches_them(tmp_path, capsys):
    rc = main(
        [
            "bench",
            "--suite",
            "avs-bench",
            "--split",
            "val_in",
            "--planner",
            "lawnmower",
            "--data",
            str(tmp_path / "nowhere"),
        ]
    )
    assert rc == 2
    err = capsys.readouterr().err.strip()
    assert f"AVS-Bench data not found at {tmp_path / 'nowhere'}" in err and "\n" not in err
    for name in (
        "envs_val_starts.json",
        "search_val_in.json",
        "search_val_out.json",
        "gt_maps_with_targets/",
        "searchtta data get avs-bench --out DIR",
        "--data DIR",
        "$SEARCHTTA_AVS_BENCH",
    ):
        assert name in err, name
