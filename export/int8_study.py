"""Where the int8 trunk's time goes, and how the int8/fp32 ratio depends on the encoder's size.

    python -m export.int8_study --bundle onboard/assets/compact --threads 1
    python -m export.int8_study --sizes 128x8,256x8,384x8,512x8 --threads 1 --json int8.json

For each trunk (a bundle's fp32 and int8 `trunk*.onnx`, or a random-weight ViT of each size
WIDTHxBLOCKS[xHEADS[xMLP]] exported with the bundle exporter and quantised with
`export.onnx_tools.quantize_int8`) it reports:

- median fp32 and int8 run time (interleaved, same session options) and their ratio;
- onnxruntime's profiler breakdown of the fp32 trunk by category: weight MatMuls (second input
  a constant: what dynamic quantisation turns into int8 kernels), their bias Adds, attention
  MatMuls (activation x activation), Softmax, and everything else by op type;
- `bound_free_weight_gemms`: fp32 time / (fp32 time - weight MatMuls - their bias Adds), the
  int8/fp32 ratio if the quantised weight GEMMs took no time at all. When it is below 2, no
  weight quantisation can make that trunk 2x faster.

Run time depends on the shapes, not on the weight values, so random weights are fine for the
size sweep; `--bundle` measures a trained model as shipped.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from collections import defaultdict
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from onboard.errors import UserError
from onboard.vision.encoder import open_session
from onboard.vision.preprocess import IMAGENET_MEAN, IMAGENET_STD, preprocess_rgb
from onboard.vision.profiling import cosine_stats

WEIGHT_MATMUL = "weight MatMul"
BIAS_ADD = "bias Add"
ATTENTION_MATMUL = "attention MatMul"


@dataclass(frozen=True)
class TrunkSize:
    width: int
    blocks: int
    heads: int
    mlp: int

    @property
    def label(self) -> str:
        return f"{self.width}x{self.blocks} h{self.heads} mlp{self.mlp}"


def parse_size(text: str) -> TrunkSize:
    """'384x8' -> width 384, 8 blocks, heads width/64 (at least 1), MLP 4 x width; 'WxBxHxM' explicit."""
    try:
        parts = [int(p) for p in text.lower().split("x")]
    except ValueError:
        raise UserError(
            f"size {text!r}: expected WIDTHxBLOCKS[xHEADS[xMLP]], e.g. 384x8 or 512x8x8x2048"
        ) from None
    if not 2 <= len(parts) <= 4 or min(parts) < 1:
        raise UserError(f"size {text!r}: expected WIDTHxBLOCKS[xHEADS[xMLP]] with positive integers")
    width, blocks = parts[0], parts[1]
    heads = parts[2] if len(parts) > 2 else max(1, width // 64)
    mlp = parts[3] if len(parts) > 3 else 4 * width
    if width % heads:
        raise UserError(f"size {text!r}: {heads} heads do not divide width {width}")
    if blocks < 2:
        raise UserError(f"size {text!r}: need >= 2 blocks (the trunk is all blocks but the last)")
    return TrunkSize(width, blocks, heads, mlp)


def categorise_nodes(model) -> dict[str, str]:
    """onnx ModelProto -> {node name: category} (weight MatMul / bias Add / attention MatMul / op type)."""
    constants = {i.name for i in model.graph.initializer}
    for n in model.graph.node:  # topological order; the exporter aliases shared weights via Identity
        if n.op_type == "Constant" or (n.op_type == "Identity" and n.input[0] in constants):
            constants.update(n.output)
    weight_outputs: set[str] = set()
    out: dict[str, str] = {}
    for node in model.graph.node:
        if node.op_type in ("MatMul", "Gemm"):
            is_weight = len(node.input) > 1 and node.input[1] in constants
            out[node.name] = WEIGHT_MATMUL if is_weight else ATTENTION_MATMUL
            if is_weight:
                weight_outputs.update(node.output)
        elif (
            node.op_type == "Add"
            and any(i in weight_outputs for i in node.input)
            and any(i in constants for i in node.input)
        ):
            out[node.name] = BIAS_ADD
        else:
            out[node.name] = node.op_type
    return out


def breakdown(
    kernel_us: Mapping[str, float], categories: Mapping[str, str], op_types: Mapping[str, str]
) -> dict:
    """Per-node kernel times -> shares by category and the free-weight-GEMM bound.

    kernel_us: {node name: total kernel microseconds}; categories from `categorise_nodes` (nodes the
    optimiser renamed or fused fall back to their op type from `op_types`).
    """
    by_cat: dict[str, float] = defaultdict(float)
    for name, us in kernel_us.items():
        by_cat[categories.get(name, op_types.get(name, "other"))] += us
    total = sum(by_cat.values())
    if total <= 0:
        raise ValueError("empty profile")
    gemm = by_cat.get(WEIGHT_MATMUL, 0.0) + by_cat.get(BIAS_ADD, 0.0)
    rest = total - gemm
    return {
        "share": {k: v / total for k, v in sorted(by_cat.items(), key=lambda kv: -kv[1])},
        "weight_gemm_share": gemm / total,
        "bound_free_weight_gemms": float("inf") if rest <= 0 else total / rest,
    }


CPU = ["CPUExecutionProvider"]


def profile_breakdown(onnx_path: Path, pixels: np.ndarray, threads: int, runs: int = 5) -> dict:
    """Run the fp32 trunk under onnxruntime's profiler and break its kernel time down."""
    import onnx

    model = onnx.load(str(onnx_path), load_external_data=False)
    categories = categorise_nodes(model)
    with tempfile.TemporaryDirectory() as tmp:
        sess = open_session(onnx_path, CPU, threads, 1, profile_prefix=Path(tmp) / "prof")
        name = sess.get_inputs()[0].name
        sess.run(None, {name: pixels})
        for _ in range(runs):
            sess.run(None, {name: pixels})
        events = json.loads(Path(sess.end_profiling()).read_text())
    kernel_us: dict[str, float] = defaultdict(float)
    op_types: dict[str, str] = {}
    for ev in events:
        if ev.get("cat") == "Node" and ev.get("name", "").endswith("_kernel_time"):
            node = ev["name"][: -len("_kernel_time")]
            kernel_us[node] += ev["dur"]
            op_types[node] = ev.get("args", {}).get("op_name", "other")
    return breakdown(kernel_us, categories, op_types)


def time_pair(fp32: Path, int8: Path, pixels: np.ndarray, threads: int, repeats: int) -> dict:
    """Median run time of both trunks, interleaved so load changes hit both alike."""
    sessions = {"fp32": open_session(fp32, CPU, threads, 1), "int8": open_session(int8, CPU, threads, 1)}
    names = {k: s.get_inputs()[0].name for k, s in sessions.items()}
    outs = {k: s.run(None, {names[k]: pixels})[0] for k, s in sessions.items()}  # warm-up
    runs: dict[str, list[float]] = {"fp32": [], "int8": []}
    for _ in range(repeats):
        for k, s in sessions.items():
            t0 = time.perf_counter()
            s.run(None, {names[k]: pixels})
            runs[k].append(time.perf_counter() - t0)
    width = outs["fp32"].shape[-1]
    cos_min, _ = cosine_stats(outs["fp32"].reshape(-1, width), outs["int8"].reshape(-1, width))
    fp32_s, int8_s = float(np.median(runs["fp32"])), float(np.median(runs["int8"]))
    return {
        "fp32_s": fp32_s,
        "int8_s": int8_s,
        "int8_speedup": fp32_s / int8_s,
        "token_cosine_min": cos_min,
        "repeats": repeats,
    }


def _pixels(image_size: int, mean=IMAGENET_MEAN, std=IMAGENET_STD) -> np.ndarray:
    from onboard.sim.synthavs.episode import generate_episode

    return preprocess_rgb(generate_episode("out", 0).tile, image_size, mean, std)  # a real SynthAVS tile


def _param_count(config) -> int:
    import torch

    from onboard.vision.vit import ClipVisionTransformer

    with torch.device("meta"):
        return sum(p.numel() for p in ClipVisionTransformer(config).parameters())


def study_bundle(bundle_dir: Path, threads: int, repeats: int) -> dict:
    from onboard.vision.bundle import load_bundle

    bundle = load_bundle(bundle_dir)
    fp32_path, int8_path = bundle.find("trunk", "fp32"), bundle.find("trunk", "int8")
    if fp32_path is None or int8_path is None:
        raise UserError(f"bundle {bundle_dir} needs both an fp32 and an int8 trunk")
    vc, pre = bundle.manifest.vision_config, bundle.manifest.preprocessing
    pixels = _pixels(pre.image_size, tuple(pre.mean), tuple(pre.std))
    label = f"{bundle_dir.parent.name}/{bundle_dir.name} {vc.hidden_size}x{vc.num_hidden_layers}, trained"
    return {
        "trunk": label,
        "params_m": _param_count(vc) / 1e6,
        **time_pair(fp32_path, int8_path, pixels, threads, repeats),
        **profile_breakdown(fp32_path, pixels, threads),
    }


def study_size(size: TrunkSize, threads: int, repeats: int) -> dict:
    from export.compact_model import compact_config
    from export.onnx_tools import export_trunk_and_head, quantize_int8
    from onboard.vision.vit import ClipVisionTransformer, init_weights

    config = compact_config(size.width, size.blocks, size.heads, size.mlp)
    model = init_weights(ClipVisionTransformer(config), seed=0)
    params = sum(p.numel() for p in model.parameters())
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        export_trunk_and_head(model, d / "trunk.onnx", d / "head.onnx")
        quantize_int8(d / "trunk.onnx", d / "trunk_int8.onnx")
        pixels = _pixels(config.image_size)
        timing = time_pair(d / "trunk.onnx", d / "trunk_int8.onnx", pixels, threads, repeats)
        parts = profile_breakdown(d / "trunk.onnx", pixels, threads)
        fp32_mb = (d / "trunk.onnx").stat().st_size / 2**20
    return {
        "trunk": f"{size.label}, random",
        "params_m": params / 1e6,
        "trunk_fp32_mb": fp32_mb,
        **timing,
        **parts,
    }


def _render(rows: list[dict]) -> None:
    from rich.console import Console
    from rich.table import Table

    console = Console(width=max(Console().width, 110))
    table = Table(title="int8 vs fp32 trunk (onnxruntime CPU, dynamic int8)")
    for col in (
        "trunk",
        "params",
        "fp32 ms",
        "int8 ms",
        "int8 speed-up",
        "token cos min",
        "weight GEMMs",
        "bound (free GEMMs)",
    ):
        table.add_column(col, justify="left" if col == "trunk" else "right")
    for r in rows:
        table.add_row(
            r["trunk"],
            f"{r['params_m']:.1f} M",
            f"{r['fp32_s'] * 1e3:.1f}",
            f"{r['int8_s'] * 1e3:.1f}",
            f"{r['int8_speedup']:.2f}x",
            f"{r['token_cosine_min']:.4f}",
            f"{r['weight_gemm_share']:.0%}",
            f"{r['bound_free_weight_gemms']:.2f}x",
        )
    console.print(table)
    console.print(
        "weight GEMMs: share of the fp32 trunk's kernel time in weight MatMuls + their bias Adds; "
        "bound: the int8 speed-up if those took no time. Largest other parts of the fp32 trunk:"
    )
    for r in rows:
        others = [f"{k} {v:.0%}" for k, v in r["share"].items() if k not in (WEIGHT_MATMUL, BIAS_ADD)][:4]
        console.print(f"  {r['trunk']}: " + ", ".join(others))


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m export.int8_study",
        description=__doc__ + "\nPrints a table; --json writes every figure.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="Sizes are WIDTHxBLOCKS[xHEADS[xMLP]]: heads default to width/64, MLP to 4 x width.",
    )
    p.add_argument(
        "--bundle", type=Path, action="append", default=[], help="a bundle dir to measure (repeatable)"
    )
    p.add_argument(
        "--sizes", default="", help="comma-separated random-weight sizes, e.g. 128x8x4,384x8,512x8x8x2048"
    )
    p.add_argument(
        "--threads", type=int, default=1, help="onnxruntime intra-op threads (default 1, as x86-cpu-2)"
    )
    p.add_argument("--repeats", type=int, default=20, help="timed runs per trunk, interleaved (default 20)")
    p.add_argument("--json", type=Path, help="write the results here")
    return p


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        sizes = [parse_size(s) for s in args.sizes.split(",") if s.strip()]
        if not sizes and not args.bundle:
            raise UserError("nothing to measure: give --bundle DIR and/or --sizes")
        if args.threads < 1 or args.repeats < 1:
            raise UserError("--threads and --repeats must be >= 1")
        rows = []
        from rich.progress import Progress

        with Progress(transient=True) as bar:
            task = bar.add_task("measuring trunks", total=len(args.bundle) + len(sizes))
            for b in args.bundle:
                rows.append(study_bundle(b, args.threads, args.repeats))
                bar.advance(task)
            for s in sizes:
                rows.append(study_size(s, args.threads, args.repeats))
                bar.advance(task)
    except UserError as exc:
        print(f"int8_study: error: {exc}", file=sys.stderr)
        return 2
    _render(rows)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"threads": args.threads, "results": rows}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
