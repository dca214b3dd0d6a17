"""Export the attention policy to ONNX and check it against torch.

    python -m export.policy_onnx WEIGHTS.safetensors --out onboard/assets/policy/policy.onnx

The graph takes (nodes (B, 576, 4) float32, current (B,) int64, slot_nodes (B, 8) int64,
slot_mask (B, 8) bool) and returns the slot log-probabilities (B, 8); the planner computes the
mask outside the graph (onboard.planners.rl). The only mask constant in the graph is the finite
-1e4 fill (fp16-safe); `check_graph_constants` refuses anything beyond fp16's range.

Parity (`policy_parity`): log-probabilities of the allowed slots within 1e-5 of torch and the same
argmax, on seeded random observations that include every edge and corner cell.
"""

from __future__ import annotations

import argparse
import json
import sys
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch

from onboard.planners.attention_policy import PolicyNet, load_safetensors
from onboard.planners.rl import INPUT_NAMES, OUTPUT_NAME, observation, open_policy

DEFAULT_OPSET = 17
FP16_MAX = 65504.0
PARITY_ATOL = 1e-5


def export_policy(net: PolicyNet, path: Path | str, opset: int = DEFAULT_OPSET) -> Path:
    """Write the policy as ONNX (dynamic batch) and run the ONNX checker on it."""
    import onnx

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    n = net.n
    example = observation(np.zeros((n, n)), np.zeros((n, n), bool), (n // 2, n // 2))
    args = tuple(torch.from_numpy(example[k]) for k in INPUT_NAMES)
    net = net.eval()
    with warnings.catch_warnings(), torch.no_grad():
        warnings.simplefilter("ignore")  # TracerWarnings about shapes fixed at trace time
        torch.onnx.export(
            net,
            args,
            str(path),
            input_names=list(INPUT_NAMES),
            output_names=[OUTPUT_NAME],
            dynamic_axes={**{k: {0: "batch"} for k in INPUT_NAMES}, OUTPUT_NAME: {0: "batch"}},
            opset_version=opset,
            do_constant_folding=True,
            dynamo=False,
        )
    onnx.checker.check_model(str(path))
    check_graph_constants(path)
    return path


def check_graph_constants(path: Path | str) -> float:
    """Largest |value| among the graph's scalar / small float constants; refuses > fp16 max."""
    import onnx
    from onnx import numpy_helper

    model = onnx.load(str(path))
    worst = 0.0
    tensors = list(model.graph.initializer)
    for node in model.graph.node:
        for attr in node.attribute:
            if attr.type == onnx.AttributeProto.TENSOR:
                tensors.append(attr.t)
    for t in tensors:
        arr = numpy_helper.to_array(t)
        if arr.dtype.kind == "f" and arr.size:
            worst = max(worst, float(np.abs(arr).max()))
    if worst > FP16_MAX:
        raise ValueError(f"{path}: a float constant of magnitude {worst:g} overflows fp16")
    return worst


def parity_observations(n: int, count: int, seed: int = 0) -> dict[str, np.ndarray]:
    """`count` seeded observations: every border cell (edges and corners) first, then random cells;
    random maps, random visited sets (sometimes none, sometimes most cells)."""
    rng = np.random.default_rng(seed)
    border = [(r, c) for r in range(n) for c in range(n) if r in (0, n - 1) or c in (0, n - 1)]
    cells = border + [
        tuple(int(v) for v in rng.integers(0, n, 2)) for _ in range(max(0, count - len(border)))
    ]
    obs = []
    for i, cell in enumerate(cells[:count]):
        kind = i % 4
        score = rng.random((n, n)) if kind != 3 else (rng.random((n, n)) > 0.97).astype(float)
        frac = (0.0, 0.1, 0.5, 0.9)[kind]
        visited = rng.random((n, n)) < frac
        visited[cell] = True
        obs.append(observation(score, visited, cell))
    return {k: np.concatenate([o[k] for o in obs]) for k in INPUT_NAMES}


def policy_parity(
    net: PolicyNet, onnx_path: Path | str, count: int = 1000, seed: int = 0, batch: int = 50
) -> dict[str, Any]:
    """Compare ONNX and torch on `count` observations (see parity_observations)."""
    obs = parity_observations(net.n, count, seed)
    session = open_policy(onnx_path, threads=1)
    net = net.eval()
    max_diff, same = 0.0, 0
    for i in range(0, count, batch):
        part = {k: v[i : i + batch] for k, v in obs.items()}
        with torch.no_grad():
            ref = net(*(torch.from_numpy(part[k]) for k in INPUT_NAMES)).numpy()
        got = session.run([OUTPUT_NAME], part)[0]
        mask = part["slot_mask"]
        max_diff = max(max_diff, float(np.abs(got - ref)[mask].max()))
        same += int((np.where(mask, got, -np.inf).argmax(1) == np.where(mask, ref, -np.inf).argmax(1)).sum())
    return {
        "observations": count,
        "max_abs_logp_diff": max_diff,
        "argmax_agree": same,
        "ok": max_diff <= PARITY_ATOL and same == count,
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        description="Export trained policy weights (safetensors) to ONNX with a parity check."
    )
    p.add_argument("weights", help="policy weights (.safetensors, reference key names)")
    p.add_argument("--out", required=True, help="ONNX file to write")
    p.add_argument("--parity-count", type=int, default=1000, help="observations for the parity check (1000)")
    p.add_argument("--opset", type=int, default=DEFAULT_OPSET)
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    net = load_safetensors(args.weights)
    export_policy(net, args.out, args.opset)
    result = policy_parity(net, args.out, args.parity_count)
    print(json.dumps(result))
    return 0 if result["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
