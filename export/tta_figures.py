"""Maps before and after test-time adaptation, for docs/tta.md.

    python -m export.tta_figures --out docs/img [--seed 2000] [--episodes out:3,out:7] [--budget 256]

Each row is one SynthAVS episode flown by the synth bench's own code path (IS planner, the
shipped compact model, the onboard TTA mode on its default scope and, beside it, the reference
mode, by default on scope mlp as docs/tta.md's reference rows): the query's map
with the path and detections, the last onboard map, the last reference map, and the
ground truth with every target. RMSE to the ground truth is in each panel's title. Writes
tta_before_after.png.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np

from export.synth_figures import PANEL, _heat, _label
from onboard.bench.suites import DEFAULT_SCOPE, BenchOptions
from onboard.bench.synth_suite import SynthJob, fly_synth_episode
from onboard.core.grid import GRID_N
from onboard.core.metrics import rmse
from onboard.sim.synthavs import generate_episode

DEFAULT_EPISODES = "out:3,out:11,in:5"


def fly(
    split: str, index: int, seed: int, budget: int, mode: str, scope: str
) -> tuple[np.ndarray, np.ndarray, list, list]:
    """(first map, last map, trajectory, cells where targets were found) of one bench episode,
    flown by the bench's own fly_synth_episode (`searchtta bench --suite synth --planner is --tta
    --tta-mode MODE --tta-scope SCOPE`)."""
    opts = BenchOptions(
        "synth", split, "is", budget, seed=seed, tta=True, tta_scope=scope, extra={"tta_mode": mode}
    )
    flight = fly_synth_episode(SynthJob(index, f"{split}{index}", split), opts)
    state = flight.state
    found = [c for c, n in zip(state.trajectory, state.new_per_step, strict=True) if n > 0]
    return flight.maps[0], flight.maps[-1], list(state.trajectory), found


def _path(img: np.ndarray, trajectory: list, found: list) -> np.ndarray:
    img = img.copy()
    s = PANEL / GRID_N
    pts = np.array([((c + 0.5) * s, (r + 0.5) * s) for r, c in trajectory], np.int32)
    cv2.polylines(img, [pts], False, (255, 255, 255), 1, cv2.LINE_AA)
    for r, c in found:
        cv2.circle(img, (int((c + 0.5) * s), int((r + 0.5) * s)), 5, (255, 60, 60), -1)
    return img


def figure(
    episodes: list[tuple[str, int]], seed: int, budget: int, reference_scope: str = "mlp"
) -> np.ndarray:
    rows = []
    for split, index in episodes:
        ep = generate_episode(split, index, seed=seed)
        first, onboard, traj, found = fly(split, index, seed, budget, "onboard", DEFAULT_SCOPE["onboard"])
        _, reference, _, _ = fly(split, index, seed, budget, "reference", reference_scope)
        rows.append(
            np.concatenate(
                [
                    _label(
                        _path(_heat(first), traj, found),
                        f"{split}-{index} query map, RMSE {rmse(first, ep.gt_map):.3f}",
                    ),
                    _label(_heat(onboard), f"onboard TTA, RMSE {rmse(onboard, ep.gt_map):.3f}"),
                    _label(
                        _heat(reference),
                        f"reference ({reference_scope}), RMSE {rmse(reference, ep.gt_map):.3f}",
                    ),
                    _label(_heat(ep.gt_map, ep.targets), f"truth: {ep.species.name}"),
                ],
                axis=1,
            )
        )
    legend = np.full((22, rows[0].shape[1], 3), 255, np.uint8)
    cv2.putText(
        legend,
        f"world seed {seed}, IS, B={budget}; white: path (onboard run), red dots: targets found; "
        "last column: every target",
        (6, 15),
        cv2.FONT_HERSHEY_SIMPLEX,
        0.42,
        (0, 0, 0),
        1,
        cv2.LINE_AA,
    )
    return np.concatenate([*rows, legend], axis=0)


def _episodes(text: str) -> list[tuple[str, int]]:
    out = []
    for item in text.split(","):
        split, _, index = item.partition(":")
        if split not in ("in", "out") or not index.isdigit():
            raise SystemExit(f"--episodes: {item!r} is not SPLIT:INDEX (SPLIT one of in, out)")
        out.append((split, int(index)))
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m export.tta_figures", description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=Path("docs/img"), help="output folder (default docs/img)")
    p.add_argument("--seed", type=int, default=2000, help="SynthAVS world seed (default 2000, a test seed)")
    p.add_argument(
        "--episodes", default=DEFAULT_EPISODES, help=f"SPLIT:INDEX list (default {DEFAULT_EPISODES})"
    )
    p.add_argument("--budget", type=int, default=256, help="moves per episode (default 256)")
    p.add_argument(
        "--reference-scope",
        default="mlp",
        choices=["head", "mlp", "full"],
        help="what the reference-mode panel adapts (default mlp, as docs/tta.md's reference rows; "
        "full: the paper's whole encoder)",
    )
    args = p.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / "tta_before_after.png"
    cv2.imwrite(
        str(path), figure(_episodes(args.episodes), args.seed, args.budget, args.reference_scope)[:, :, ::-1]
    )
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
