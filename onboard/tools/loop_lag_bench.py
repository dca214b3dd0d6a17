"""Loop-lag benchmark of a ViT-L mission (issue 16): does a TTA update hold the loop off?

    python -m onboard.tools.loop_lag_bench [--bundle DIR] [--runs 3] [--json F]

Flies the same short `searchtta run` (SynthAVS out-of-domain episode, 40 steps at 20x, the
fast `mlp` scope every 8 steps, `--tta-mode` the runtime's default unless told) `--runs` times with TTA and as many times without, interleaved,
and between them a bare asyncio probe (the same 5 ms sleep as the mission's monitor, in a fresh
process that does nothing else) for as long as one mission flies. Each mission is a fresh
process, as on the vehicle. Reported per arm: the loop lag's maximum over the whole flight, its
maximum over the intervals in which a TTA update was running (and that maximum without the
off-CPU stalls: what our own threads held the loop off), the off-CPU stalls (late by > 20 ms
while the process used almost no CPU: a blocking call, or the OS or hypervisor not running it)
and the loop thread's own CPU maximum per interval. The bare probe shows what the machine
itself does to a process that holds nothing.

Without --bundle it first builds a random-weight ViT-L/14@336 bundle (fp32 trunk, ~40 s,
1.2 GB in a temporary folder).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import textwrap
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.table import Table

PROFILE = (
    "name: vitl-cpu\nexecution_provider: CPUExecutionProvider\nprecision: fp32\n"
    "threads: 1\ntta: {period_steps: 8, deadline_s: 5.0, scope: mlp, precision: bf16}\n"
)

BARE_PROBE = textwrap.dedent(
    """
    import asyncio, json, sys
    from onboard.runtime.lag import LoopLagMonitor
    async def main(seconds):
        monitor = LoopLagMonitor()  # the mission's own monitor, with nothing else on the loop
        task = asyncio.create_task(monitor.run())
        await asyncio.sleep(seconds)
        task.cancel()
        print(json.dumps(monitor.report()))
    asyncio.run(main(float(sys.argv[1])))
    """
)

KEYS = (
    "loop_lag_max_ms",
    "loop_lag_tta_max_ms",
    "loop_lag_tta_on_cpu_max_ms",
    "loop_lag_off_cpu_stalls",
    "loop_cpu_max_ms",
    "loop_lag_samples",
    "loop_lag_tta_samples",
    "tta_submitted",
    "tta_updates_applied",
    "tta_latency_mean_s",
)


def build_bundle(out: Path) -> Path:
    import numpy as np
    import torch

    from export.satellite import export_bundle
    from onboard.vision.vit import ClipVisionConfig, ClipVisionTransformer, init_weights

    torch.set_num_threads(2)
    model = init_weights(ClipVisionTransformer(ClipVisionConfig.vit_l14_336()), seed=0)
    query = {"target": np.random.default_rng(0).normal(size=512)}
    export_bundle(model, out, int8=False, fp16=False, query_embeddings=query, parity_image_count=1)
    return out


def fly(bundle: Path, work: Path, tta: bool, mode: str = "onboard") -> dict[str, Any]:
    work.mkdir(parents=True, exist_ok=True)
    (work / "profile.yaml").write_text(PROFILE)
    tta_keys = f"{{mode: {mode}, period_steps: 8}}" if tta else "{enabled: false}"
    (work / "mission.yaml").write_text(
        f"name: loop-lag\nscenario: {{synthavs: {{split: out, index: 3}}}}\n"
        f"model: {{bundle: {bundle}}}\nprofile: {work / 'profile.yaml'}\nbudget: 40\n"
        f"tta: {tta_keys}\noutput_dir: {work / 'out'}\n"
    )
    cmd = [sys.executable, "-m", "onboard.cli", "run", "--mission", str(work / "mission.yaml")]
    subprocess.run([*cmd, "--quiet", "--speedup", "20", "--fresh"], check=True, capture_output=True)
    summary: dict[str, Any] = json.loads((work / "out" / "summary.json").read_text())
    return summary


def bare(seconds: float) -> dict[str, Any]:
    done = subprocess.run(
        [sys.executable, "-c", BARE_PROBE, str(seconds)], check=True, capture_output=True, text=True
    )
    report: dict[str, Any] = json.loads(done.stdout)
    # no TTA runs there, and the loop-CPU maximum is a mission figure: the probe's own row shows
    # the lag, its samples and the off-CPU stalls
    return {k: report[k] for k in ("loop_lag_max_ms", "loop_lag_samples", "loop_lag_off_cpu_stalls")}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m onboard.tools.loop_lag_bench", description=__doc__.split("\n\n")[0]
    )
    ap.add_argument("--bundle", type=Path, help="a ViT-L bundle (default: build a random-weight one)")
    ap.add_argument("--runs", type=int, default=3, help="missions per arm (default 3)")
    ap.add_argument(
        "--arms", default="tta,no-tta,bare", help="comma-separated, of tta, no-tta, bare (default all three)"
    )
    ap.add_argument(
        "--tta-mode",
        default="onboard",
        choices=("onboard", "reference", "habitat"),
        help="the missions' tta.mode (default onboard, the runtime's default)",
    )
    ap.add_argument("--keep", type=Path, help="keep each mission's run folder under this folder")
    ap.add_argument("--json", type=Path, help="write every run's figures here")
    args = ap.parse_args(argv)
    arms = [a.strip() for a in args.arms.split(",") if a.strip()]
    if not arms or set(arms) - {"tta", "no-tta", "bare"}:
        ap.error(f"--arms takes tta, no-tta and bare, got {args.arms!r}")
    console = Console(stderr=True)
    with tempfile.TemporaryDirectory(prefix="loop-lag-") as tmp:
        bundle = args.bundle
        if bundle is None:
            with console.status("building a random-weight ViT-L/14@336 bundle (~40 s)"):
                bundle = build_bundle(Path(tmp) / "vitl")
        runs: list[dict[str, Any]] = []
        for i in range(args.runs):
            for arm in arms:
                with console.status(f"run {i + 1}/{args.runs}: {arm}"):
                    if arm == "bare":
                        seconds = max(10.0, float((runs[-1] if runs else {}).get("wall_s") or 30.0))
                        row = bare(seconds)
                    else:
                        work = (args.keep or Path(tmp)) / f"{arm}{i}"
                        row = fly(bundle, work, tta=arm == "tta", mode=args.tta_mode)
                mode = args.tta_mode if arm == "tta" else None
                runs.append(
                    {"arm": arm, "run": i, "tta_mode": mode, **{k: row.get(k) for k in (*KEYS, "wall_s")}}
                )
    table = Table(title="loop lag (each row one fresh process)")
    cols = (
        "arm",
        "run",
        "max ms",
        "max while TTA ran, ms",
        "... on-CPU, ms",
        "off-CPU stalls",
        "loop CPU max ms",
    )
    for col in cols:
        table.add_column(col, overflow="fold")
    table.add_column("samples (TTA)")
    table.add_column("TTA applied / run")
    for r in runs:
        cells = [str(r.get(c, "")) for c in ("arm", "run", *KEYS[:5])]
        cells.append(f"{r.get('loop_lag_samples')} ({r.get('loop_lag_tta_samples', '-')})")
        cells.append(f"{r.get('tta_updates_applied', '-')} / {r.get('tta_submitted', '-')}")
        table.add_row(*(c.replace("None", "-") for c in cells))
    Console().print(table)
    if args.json is not None:
        args.json.write_text(json.dumps(runs, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
