import json
import shutil

import numpy as np
import pytest

from onboard.bench.avs import (
    avs_bench_episodes,
    avs_gt_episodes,
    find_data_dir,
    load_gt_map,
    load_starts,
    path_free_bound,
)
from onboard.cli import main
from onboard.core.grid import nearest_cell
from onboard.core.metrics import BENCH_KEYS
from onboard.errors import UserError


@pytest.fixture(scope="module")
def data_dir():
    """The real AVS-Bench data (shared/data/avs-bench beside the repo, or $SEARCHTTA_AVS_BENCH).

    A clone on its own has no data: these tests are then skipped, with the reason, not failed."""
    try:
        return find_data_dir()
    except UserError as exc:
        pytest.skip(str(exc))


def test_starts_follow_reference_order(data_dir):
    raw = json.loads((data_dir / "envs_val_starts.json").read_text())
    starts = load_starts(data_dir)
    assert len(starts) == 776
    assert starts[0] == nearest_cell(*raw["MSK_0776.png"]) and starts[775] == nearest_cell(
        *raw["MSK_0001.png"]
    )
    eps = avs_bench_episodes(data_dir, "val_in")
    assert len(eps) == 4000 and eps[776].start == starts[0] and eps[1].start == starts[1]


def test_gt_map_targets_and_map(data_dir):
    eps = avs_gt_episodes(data_dir)
    assert len(eps) == 776
    m, targets = load_gt_map(eps[0].gt_path)
    assert m.shape == (24, 24) and m.min() == 0.0 and m.max() == 1.0
    assert len(targets) == 10 and [14, 418] in targets.tolist()  # 9x9 square at x=414..422, y=10..18


def _run(capsys, *argv):
    rc = main(list(argv))
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_bench_json_csv(tmp_path, capsys, data_dir):  # data_dir: skip without data
    path = tmp_path / "r.json"
    rc, _, _ = _run(
        capsys,
        "bench",
        "--suite",
        "avs-gt",
        "--planner",
        "is",
        "--budget",
        "64",
        "--episodes",
        "12",
        "--workers",
        "2",
        "--quiet",
        "--json",
        str(path),
    )
    assert rc == 0
    d = json.loads(path.read_text())
    spec_keys = [
        "suite",
        "split",
        "planner",
        "budget",
        "tta",
        "episodes",
        "found_pct",
        "found_pct_bot5",
        "found_pct_bot2",
        "steps_to_first_mean",
        "explored_pct",
        "rmse_first",
        "rmse_mid",
        "rmse_last",
        "wall_s",
    ]
    assert list(BENCH_KEYS) == spec_keys and set(spec_keys) <= set(d)
    assert d["episodes"] == 12 and 0 < d["found_pct"] < 100
    assert d["found_pct"] <= d["path_free_bound_pct"] <= 100
    assert len(path.with_suffix(".csv").read_text().splitlines()) == 13


def test_path_free_bound_visits_the_top_cells():
    m = np.zeros((24, 24))
    m[3, 3], m[20, 20], m[10, 10] = 1.0, 0.9, 0.8
    targets = np.array([[74.0, 74.0], [425.0, 425.0], [224.0, 224.0], [0.0, 5.0]])  # last: border
    assert path_free_bound(m, targets, budget=1) == 0.5  # top 2 cells see the first two targets
    assert path_free_bound(m, targets, budget=2) == 0.75
    assert path_free_bound(m, targets, budget=575) == 0.75  # every cell: the border target stays unseen
    assert np.isnan(path_free_bound(m, np.zeros((0, 2)), budget=5))


@pytest.mark.parametrize(
    "argv,msg",
    [
        (["--planner", "nope"], "unknown planner"),
        (["--budget", "0"], "positive"),
        (["--budget", "-3"], "positive"),
        (["--planner", "is"], "needs a score map"),
        (["--suite", "avs-gt", "--split", "val_in"], "has splits"),
        (
            ["--suite", "synth", "--tta", "--tta-mode", "reference", "--tta-flight", "estimate"],
            "flies its own map",
        ),
        (
            ["--suite", "synth", "--tta", "--tta-mode", "habitat", "--tta-flight", "union"],
            "flies its own map",
        ),
    ],
)
def test_bench_bad_options(capsys, argv, msg):
    rc, _, err = _run(capsys, "bench", "--quiet", *argv)
    assert rc == 2 and msg in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err


@pytest.mark.parametrize("content", ["{not json", '{"a": 1}', "[[1, 2]]", ""])
def test_bench_malformed_or_missing_target_file(tmp_path, capsys, data_dir, content):
    shutil.copy(data_dir / "envs_val_starts.json", tmp_path / "envs_val_starts.json")
    if content:
        (tmp_path / "search_val_in.json").write_text(content)
    rc, _, err = _run(capsys, "bench", "--quiet", "--data", str(tmp_path), "--episodes", "3")
    assert rc == 2 and "search_val_in.json" in err and len(err.strip().splitlines()) == 1
