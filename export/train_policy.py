"""`searchtta export train-policy`: train the attention policy by imitation of the look-ahead
planner (DAgger), on SynthAVS predicted maps; export it to ONNX with a parity check.

Data: SynthAVS episodes of `--split` (default ``in``) with world seed `--world-seed` (default
100; the benches report on other seeds), each episode's planner map from the shipped compact
encoder bundle (as the synth bench makes it, no TTA), the start cell and targets of the episode.
Round 0 rolls the expert (onboard.planners.lookahead, its defaults) out for the full budget and
records every state with the expert's move; each later DAgger round rolls out a mixture (the
expert's move with probability `--beta`, else the learner's greedy move) and labels every state it
visits with the expert's move. Training: cross-entropy of the policy's slot log-probabilities
against the expert's slot, Adam, warm-up then cosine learning rate, minibatches drawn by a
generator seeded with (seed, step) - a resumed run draws the same batches.

Collection: `--backend local` (default) flies the episodes in this process; `--backend ray` runs
them as Ray tasks, in chunks (a local Ray instance on 127.0.0.1 for each round, or the cluster at
`--address`); the collected arrays are identical either way. The gradient steps run here.

Checkpoints (`OUT/checkpoint/`, safetensors + JSON, never pickles): the weights, the Adam state,
the step and the log; `--resume` continues from them (collected data is kept in OUT/data_*.npz).
At the end: OUT/policy.safetensors, OUT/policy.onnx (+ parity.json), OUT/training_log.json and
OUT/rl_training_curve.png.

Why one module of ~450 lines: collection, the DAgger rounds, checkpoint/resume and the command
line are one procedure over the same settings, data files and log; the model (onboard/planners/
attention_policy.py) and the ONNX export with its parity check (export/policy_onnx.py) are apart.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from onboard.core.episode import MOVES_8, EpisodeState
from onboard.core.grid import GRID_N, nearest_cell
from onboard.errors import UserError
from onboard.planners.lookahead import LookaheadPlanner
from onboard.planners.rl import INPUT_NAMES, observation

if TYPE_CHECKING:  # torch is imported where it is used: `searchtta --help` stays fast
    import torch

    from onboard.planners.attention_policy import PolicyNet

CKPT_DIR = "checkpoint"


@dataclass
class TrainConfig:
    out: str
    split: str = "in"
    world_seed: int = 100
    episodes: int = 160  # round-0 expert episodes (indices 0..episodes-1)
    val_episodes: int = 8  # held-out expert episodes (the indices after the training ones)
    dagger_rounds: int = 1
    dagger_episodes: int = 16
    beta: float = 0.5
    budget: int = 256
    steps: int = 500
    batch: int = 16
    lr: float = 3e-4
    warmup: int = 20
    eval_every: int = 50
    val_states: int = 128
    checkpoint_every: int = 25
    seed: int = 0
    threads: int = 1


# ------------------------------------------------------------------------------------------ data
def _encoder() -> Any:
    from importlib import resources

    from onboard.vision.bundle import load_bundle
    from onboard.vision.encoder import SatelliteEncoder

    bundle = load_bundle(
        Path(str(resources.files("onboard.assets") / "compact"))
    )  # the synth bench's default
    return SatelliteEncoder(bundle, precision="fp32", intra_op_threads=1, inter_op_threads=1)


def episode_inputs(encoder: Any, split: str, index: int, world_seed: int) -> tuple[np.ndarray, Any, Any]:
    """(planner map, targets, start cell) of one SynthAVS episode, as the synth bench makes them."""
    from onboard.sim.synthavs import generate_episode

    ep = generate_episode(split, index, seed=world_seed)
    encoder.encode(ep.tile)
    return (
        np.asarray(encoder.score_map(ep.query).planner, dtype=np.float32),
        ep.targets,
        nearest_cell(*ep.start),
    )


def _greedy_slot(net: PolicyNet, obs: dict[str, np.ndarray]) -> int:
    import torch

    with torch.no_grad():
        return int(net(*(torch.from_numpy(obs[k]) for k in INPUT_NAMES)).argmax(-1).item())


def rollouts(
    maps: list[np.ndarray],
    targets: list[Any],
    starts: list[Any],
    budget: int,
    learner: PolicyNet | None = None,
    beta: float = 1.0,
    seed: int = 0,
    picks: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Roll episodes out in lockstep; returns trajectories (E, budget + 1, 2) and the expert's slot
    at every state (E, budget). With a learner, each move is the expert's with probability beta,
    else the learner's: `picks` (budget, E), True where the learner moves, default drawn as
    ``default_rng(seed).random((budget, E)) >= beta`` (one row of draws per step).

    The learner's forward pass runs one episode at a time (a batched pass differs in the last
    bits with the batch size): an episode's rollout depends on its own inputs and picks only, so
    any chunking of the episodes (train-policy's Ray tasks) gives the same arrays."""
    if learner is not None and picks is None:
        picks = np.random.default_rng(seed).random((budget, len(maps))) >= beta
    states, experts = [], []
    for m, tg, st in zip(maps, targets, starts, strict=True):
        s = EpisodeState(targets=tg, start=st, budget=budget, connectivity=8)
        p = LookaheadPlanner()
        p.reset(s, m)
        states.append(s)
        experts.append(p)
    labels = np.zeros((len(maps), budget), dtype=np.int8)
    for t in range(budget):
        expert = np.array([p.best_first_move(s) for p, s in zip(experts, states, strict=True)])
        labels[:, t] = expert
        moves = expert.copy()
        if learner is not None and picks is not None:
            for e in np.flatnonzero(picks[t]):
                s = states[e]
                moves[e] = _greedy_slot(learner, observation(maps[e], s.visit_counts() > 0, s.position))
        for s, k in zip(states, moves, strict=True):
            dr, dc = MOVES_8[int(k)]  # slot order = MOVES_8 order (UL, U, UR, L, R, DL, D, DR)
            s.step((s.position[0] + dr, s.position[1] + dc))
    trajs = np.array([s.trajectory for s in states], dtype=np.int8)
    return trajs, labels


# ------------------------------------------------------------------- collection (local or Ray)
@dataclass(frozen=True)
class CollectJob:
    """What every chunk of one round's collection shares (put into Ray once per round)."""

    split: str
    world_seed: int
    budget: int
    threads: int  # torch threads of the learner's forward pass (the same on both backends)
    weights: dict[str, np.ndarray] | None  # the learner's state dict; None: the expert alone


Chunk = tuple[list[int], "np.ndarray | None"]  # episode indices, their picks (budget, len) or None
ChunkData = tuple[np.ndarray, np.ndarray, np.ndarray]  # maps, trajectories, labels of a chunk
_PROCESS_ENCODER: list[Any] = []  # one encoder per process (a Ray worker keeps it across chunks)


def collect_chunk(job: CollectJob, chunk: Chunk) -> ChunkData:
    """One chunk of a round: its episodes' inputs (SynthAVS + the compact encoder) and rollouts.
    The body of a Ray task on `--backend ray`, called in-process on `--backend local`."""
    import torch

    torch.set_num_threads(job.threads)
    if not _PROCESS_ENCODER:
        _PROCESS_ENCODER.append(_encoder())
    indices, picks = chunk
    inputs = [episode_inputs(_PROCESS_ENCODER[0], job.split, i, job.world_seed) for i in indices]
    learner = None
    if job.weights is not None:
        from onboard.planners.attention_policy import PolicyNet

        with torch.random.fork_rng(devices=[]):  # the caller's torch generator stays untouched
            learner = PolicyNet()
        learner.load_state_dict({k: torch.from_numpy(v) for k, v in job.weights.items()}, strict=True)
        learner.eval()
    maps = [m for m, _, _ in inputs]
    trajs, labels = rollouts(
        maps, [t for _, t, _ in inputs], [s for _, _, s in inputs], job.budget, learner=learner, picks=picks
    )
    return np.stack(maps), trajs, labels


def round_episodes(cfg: TrainConfig, rnd: int) -> tuple[int, int]:
    """(first episode index, episode count) of round `rnd`."""
    if rnd == 0:
        return 0, cfg.episodes + cfg.val_episodes
    return cfg.episodes + cfg.val_episodes + (rnd - 1) * cfg.dagger_episodes, cfg.dagger_episodes


def _columns(first: str) -> tuple[Any, ...]:
    from rich.progress import BarColumn, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    return (
        TextColumn(first),
        BarColumn(),
        TextColumn("{task.completed}/{task.total} {task.fields[info]}"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
    )


def collect_round(
    cfg: TrainConfig,
    rnd: int,
    net: PolicyNet | None,
    backend: str = "local",
    address: str | None = None,
    workers: int | None = None,
    progress: Any = None,
) -> dict[str, np.ndarray]:
    """Round `rnd`'s data {maps, trajs, labels, first}: its episodes in chunks, in this process
    (local) or as Ray tasks (ray: a local instance on 127.0.0.1, or the cluster at `address`, at
    most `workers` chunks in flight), with a progress bar over the episodes (a task on `progress`,
    else a bar of its own). The arrays are the same on both backends: the learner's weights, the
    expert/learner picks (drawn here from (seed + rnd)) and every episode's inputs are fixed before
    the chunks run, and the chunks are put back in episode order."""
    import contextlib

    from rich.progress import Progress

    check_backend(backend, address)
    first, count = round_episodes(cfg, rnd)
    weights = None
    picks = None
    if rnd > 0 and net is not None:
        weights = {k: v.detach().cpu().numpy().copy() for k, v in net.state_dict().items()}
        picks = np.random.default_rng(cfg.seed + rnd).random((cfg.budget, count)) >= cfg.beta
    job = CollectJob(cfg.split, cfg.world_seed, cfg.budget, cfg.threads, weights)

    def chunks_of(size: int) -> list[Chunk]:
        return [
            (
                list(range(first + a, first + min(a + size, count))),
                None if picks is None else picks[:, a : a + size],
            )
            for a in range(0, count, size)
        ]

    parts: dict[int, ChunkData] = {}
    own = progress is None
    with Progress(*_columns("{task.description}")) if own else contextlib.nullcontext(progress) as bar:
        task = bar.add_task(f"round {rnd}", total=count, info=f"episodes ({backend})")

        def take(i: int, data: ChunkData) -> None:
            parts[i] = data
            bar.advance(task, len(data[1]))

        if backend == "ray":
            from onboard.bench.ray_backend import ray_session, run_chunks

            with ray_session(address, workers, task_cpus=cfg.threads) as (ray, slots):
                chunks = chunks_of(max(1, count // (slots * 16)))  # as the bench's chunks
                run_chunks(ray, collect_chunk, job, chunks, slots, take, task_cpus=cfg.threads)
        else:
            for i, c in enumerate(chunks_of(1)):
                take(i, collect_chunk(job, c))
        if not own:
            bar.remove_task(task)
    order = sorted(parts)
    return {
        "maps": np.concatenate([parts[i][0] for i in order]),
        "trajs": np.concatenate([parts[i][1] for i in order]),
        "labels": np.concatenate([parts[i][2] for i in order]),
        "first": np.asarray(first),
    }


def check_backend(backend: str, address: str | None) -> None:
    if backend not in ("local", "ray"):
        raise UserError(f"--backend must be local or ray, got {backend!r}")
    if address is not None and backend != "ray":
        raise UserError("--address names a Ray cluster: it needs --backend ray")


def batch_observations(
    maps: np.ndarray, trajs: np.ndarray, ep: np.ndarray, t: np.ndarray
) -> dict[str, torch.Tensor]:
    """Observations of (episode ep[i], step t[i]): visited = trajectory[: t + 1]."""
    import torch

    obs = []
    for e, s in zip(ep, t, strict=True):
        visited = np.zeros((GRID_N, GRID_N), dtype=bool)
        path = trajs[e, : s + 1].astype(np.int64)
        visited[path[:, 0], path[:, 1]] = True
        obs.append(observation(maps[e], visited, (int(path[-1, 0]), int(path[-1, 1]))))
    return {k: torch.from_numpy(np.concatenate([o[k] for o in obs])) for k in INPUT_NAMES}


# ----------------------------------------------------------------------------- checkpoints, log
def save_checkpoint(root: Path, net: PolicyNet, opt: torch.optim.Optimizer, step: int, log: dict) -> None:
    import torch
    from safetensors.torch import save_file

    from onboard.planners.attention_policy import save_safetensors

    d = root / CKPT_DIR
    d.mkdir(parents=True, exist_ok=True)
    save_safetensors(net, d / "weights.tmp")
    names = {id(p): n for n, p in net.named_parameters()}
    state = {}
    for group in opt.param_groups:
        for p in group["params"]:
            for k, v in opt.state.get(p, {}).items():
                state[f"{names[id(p)]}::{k}"] = torch.as_tensor(v).detach().clone().contiguous()
    save_file(state, str(d / "optim.tmp"))
    (d / "state.tmp").write_text(json.dumps({"step": step, "log": log}))
    for name in ("weights", "optim", "state"):  # replace all three only once all are written
        ext = "json" if name == "state" else "safetensors"
        (d / f"{name}.tmp").replace(d / f"{name}.{ext}")


def load_checkpoint(root: Path, net: PolicyNet, opt: torch.optim.Optimizer) -> tuple[int, dict]:
    from safetensors.torch import load_file

    from onboard.planners.attention_policy import load_safetensors

    d = root / CKPT_DIR
    net.load_state_dict(load_safetensors(d / "weights.safetensors").state_dict(), strict=True)
    saved = load_file(str(d / "optim.safetensors"))
    params = dict(net.named_parameters())
    for key, value in saved.items():
        name, field = key.split("::")
        opt.state[params[name]][field] = value
    meta = json.loads((d / "state.json").read_text())
    return int(meta["step"]), meta["log"]


def lr_at(step: int, cfg: TrainConfig) -> float:
    if step < cfg.warmup:
        return cfg.lr * (step + 1) / cfg.warmup
    frac = (step - cfg.warmup) / max(1, cfg.steps - cfg.warmup)
    return cfg.lr * (0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi * min(1.0, frac))))


def plot_curve(log: dict, path: Path) -> None:
    """Training loss (smoothed) and train / held-out expert-agreement as a PNG (OpenCV)."""
    import cv2

    w, h, pad = 720, 360, 50
    img = np.full((h, w, 3), 255, np.uint8)
    steps = np.array(log["step"], float)
    if len(steps) < 2:
        return
    x_of = lambda s: int(pad + (w - 2 * pad) * s / max(1.0, steps.max()))  # noqa: E731
    cv2.rectangle(img, (pad, pad // 2), (w - pad, h - pad), (0, 0, 0), 1)
    loss = np.array(log["loss"], float)
    k = max(1, len(loss) // 30)
    smooth = np.convolve(loss, np.ones(k) / k, mode="valid")
    lmax = float(max(smooth.max(), 1e-6))

    def poly(xs: np.ndarray, ys: np.ndarray, top: float, colour: tuple[int, int, int]) -> None:
        pts = [(x_of(x), int((h - pad) - (h - 1.5 * pad) * y / top)) for x, y in zip(xs, ys, strict=True)]
        cv2.polylines(img, [np.array(pts, np.int32)], False, colour, 2, cv2.LINE_AA)

    poly(steps[k - 1 :], smooth, lmax, (200, 80, 30))
    if log["val_step"]:
        poly(np.array(log["val_step"], float), np.array(log["val_acc"]), 1.0, (30, 140, 30))
        poly(np.array(log["val_step"], float), np.array(log["train_acc"]), 1.0, (160, 160, 160))
    font = cv2.FONT_HERSHEY_SIMPLEX
    cv2.putText(img, f"loss (smoothed, max {lmax:.2f})", (pad, 18), font, 0.45, (200, 80, 30), 1, cv2.LINE_AA)
    cv2.putText(
        img,
        "held-out agreement with expert (0-1)",
        (pad + 250, 18),
        font,
        0.45,
        (30, 140, 30),
        1,
        cv2.LINE_AA,
    )
    cv2.putText(
        img, f"step (0-{int(steps.max())})", (w // 2 - 40, h - 15), font, 0.45, (0, 0, 0), 1, cv2.LINE_AA
    )
    for r in log.get("rounds", []):
        cv2.line(img, (x_of(r), pad // 2), (x_of(r), h - pad), (120, 120, 220), 1)
    cv2.imwrite(str(path), img)


# ------------------------------------------------------------------------------------------ main
def _collect(
    cfg: TrainConfig, root: Path, rnd: int, net: PolicyNet | None, say: Any, run: dict[str, Any]
) -> Path:
    """Round `rnd`'s data file OUT/data_<rnd>.npz, collected unless it is already there (resume)."""
    path = root / f"data_{rnd}.npz"
    if path.exists():
        return path
    first, count = round_episodes(cfg, rnd)
    say(
        f"round {rnd}: episodes {first}..{first + count - 1} ({'expert' if rnd == 0 else f'beta {cfg.beta}'}"
        f", backend {run['backend']})"
    )
    t0 = time.time()
    data = collect_round(
        cfg,
        rnd,
        net if rnd > 0 else None,
        run["backend"],
        run["address"],
        run["workers"],
        run.get("progress"),
    )
    wall = time.time() - t0
    say(f"round {rnd}: {count} episodes collected in {wall:.1f} s")
    run["collect"].append(
        {"round": rnd, "episodes": count, "backend": run["backend"], "wall_s": round(wall, 2)}
    )
    np.savez_compressed(path, **data)
    return path


def train(
    cfg: TrainConfig,
    resume: bool = False,
    say: Any = print,
    backend: str = "local",
    address: str | None = None,
    workers: int | None = None,
) -> dict:
    """The whole run. `backend` (local, ray), `address` and `workers` say where the rollouts are
    collected (collect_round); the gradient steps run here, in torch, on both."""
    import torch
    from rich.progress import Progress

    from onboard.planners.attention_policy import PolicyNet, save_safetensors

    check_backend(backend, address)
    torch.set_num_threads(cfg.threads)
    root = Path(cfg.out)
    root.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(cfg.seed)
    net = PolicyNet()
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr)
    step, log = (
        0,
        {
            "step": [],
            "loss": [],
            "val_step": [],
            "val_acc": [],
            "train_acc": [],
            "rounds": [],
            "wall_s": 0.0,
            "config": asdict(cfg),
        },
    )
    if resume and (root / CKPT_DIR / "state.json").exists():
        step, log = load_checkpoint(root, net, opt)
        say(f"resumed at step {step}")
    (root / "config.json").write_text(json.dumps(asdict(cfg), indent=1))
    run: dict[str, Any] = {"backend": backend, "address": address, "workers": workers, "collect": []}
    log.setdefault("collect", [])
    round_len = cfg.steps // (cfg.dagger_rounds + 1)
    t_start = time.time() - float(log["wall_s"])

    def data(rounds: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        parts = [np.load(root / f"data_{r}.npz") for r in range(rounds)]
        maps = np.concatenate([p["maps"] for p in parts])
        trajs = np.concatenate([p["trajs"] for p in parts])
        labels = np.concatenate([p["labels"] for p in parts])
        train_ep = np.array(
            [i for i in range(len(maps)) if not (cfg.episodes <= i < cfg.episodes + cfg.val_episodes)]
        )
        return maps, trajs, labels, train_ep

    _collect(cfg, root, 0, None, say, run)
    rounds_ready = 1 + min(cfg.dagger_rounds, step // round_len) if round_len else 1
    for r in range(1, rounds_ready):
        _collect(cfg, root, r, net, say, run)  # resumed: already on disk
    maps, trajs, labels, train_ep = data(rounds_ready)
    vrng = np.random.default_rng(cfg.seed + 999)
    val_ep = vrng.integers(cfg.episodes, cfg.episodes + cfg.val_episodes, cfg.val_states)
    val_t = vrng.integers(0, cfg.budget, cfg.val_states)

    def accuracy(ep: np.ndarray, t: np.ndarray) -> float:
        net.eval()
        hits = 0
        for i in range(0, len(ep), 32):
            obs = batch_observations(maps, trajs, ep[i : i + 32], t[i : i + 32])
            with torch.no_grad():
                pred = net(*(obs[k] for k in INPUT_NAMES)).argmax(-1).numpy()
            hits += int((pred == labels[ep[i : i + 32], t[i : i + 32]]).sum())
        net.train()
        return hits / len(ep)

    log["collect"].extend(run["collect"])
    with Progress(*_columns("{task.description}")) as bar:
        task = bar.add_task("train", total=cfg.steps, completed=step, info="")
        net.train()
        while step < cfg.steps:
            if round_len and step > 0 and step % round_len == 0 and step // round_len < cfg.dagger_rounds + 1:
                rnd = step // round_len
                if rnd >= rounds_ready:
                    run["collect"], run["progress"] = [], bar
                    _collect(cfg, root, rnd, net, bar.console.print, run)
                    log["collect"].extend(run["collect"])
                    rounds_ready = rnd + 1
                    maps, trajs, labels, train_ep = data(rounds_ready)
                    log["rounds"].append(step)
            rng = np.random.default_rng([cfg.seed, step])
            ep = train_ep[rng.integers(0, len(train_ep), cfg.batch)]
            t = rng.integers(0, cfg.budget, cfg.batch)
            obs = batch_observations(maps, trajs, ep, t)
            target = torch.from_numpy(labels[ep, t].astype(np.int64))
            for g in opt.param_groups:
                g["lr"] = lr_at(step, cfg)
            logp = net(*(obs[k] for k in INPUT_NAMES))
            loss = torch.nn.functional.nll_loss(logp, target)
            opt.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(net.parameters(), 1.0)
            opt.step()
            step += 1
            log["step"].append(step)
            log["loss"].append(loss.item())
            if step % cfg.eval_every == 0 or step == cfg.steps:
                tr = rng.integers(0, len(train_ep), 64)
                log["val_step"].append(step)
                log["val_acc"].append(accuracy(val_ep, val_t))
                log["train_acc"].append(accuracy(train_ep[tr], rng.integers(0, cfg.budget, 64)))
            info = f"loss {np.mean(log['loss'][-20:]):.3f}"
            if log["val_acc"]:
                info += f" held-out agreement {log['val_acc'][-1]:.2f}"
            bar.update(task, completed=step, info=info)
            if step % cfg.checkpoint_every == 0 or step == cfg.steps:
                log["wall_s"] = time.time() - t_start
                save_checkpoint(root, net, opt, step, log)
    log["wall_s"] = time.time() - t_start
    log["states"] = int(len(train_ep) * cfg.budget)
    save_checkpoint(root, net, opt, step, log)
    save_safetensors(net, root / "policy.safetensors", metadata={"source": "searchtta export train-policy"})
    (root / "training_log.json").write_text(json.dumps(log))
    plot_curve(log, root / "rl_training_curve.png")
    return log


def export_trained(root: Path, say: Any = print, parity_count: int = 1000) -> dict:
    from export.policy_onnx import export_policy, policy_parity
    from onboard.planners.attention_policy import load_safetensors

    net = load_safetensors(root / "policy.safetensors")
    export_policy(net, root / "policy.onnx")
    result = policy_parity(net, root / "policy.onnx", count=parity_count)
    (root / "parity.json").write_text(json.dumps(result, indent=1))
    say(f"ONNX parity: {result}")
    if result["argmax_agree"] != result["observations"] or result["max_abs_logp_diff"] > 1e-4:
        raise UserError(f"ONNX parity failed: {result}")
    return result


def add_arguments(p: argparse.ArgumentParser) -> None:
    d = TrainConfig(out="")
    p.add_argument("--out", required=True, metavar="DIR", help="run directory (data, checkpoints, outputs)")
    p.add_argument(
        "--split", default=d.split, choices=("train", "in", "out"), help=f"SynthAVS split ({d.split})"
    )
    p.add_argument(
        "--world-seed", type=int, default=d.world_seed, help=f"SynthAVS world seed ({d.world_seed})"
    )
    p.add_argument(
        "--episodes", type=int, default=d.episodes, help=f"expert episodes, round 0 ({d.episodes})"
    )
    p.add_argument(
        "--val-episodes", type=int, default=d.val_episodes, help=f"held-out episodes ({d.val_episodes})"
    )
    p.add_argument(
        "--dagger-rounds", type=int, default=d.dagger_rounds, help=f"DAgger rounds ({d.dagger_rounds})"
    )
    p.add_argument(
        "--dagger-episodes",
        type=int,
        default=d.dagger_episodes,
        help=f"episodes per round ({d.dagger_episodes})",
    )
    p.add_argument(
        "--beta", type=float, default=d.beta, help=f"expert share of the moves in DAgger rounds ({d.beta})"
    )
    p.add_argument("--budget", type=int, default=d.budget, help=f"moves per episode ({d.budget})")
    p.add_argument("--steps", type=int, default=d.steps, help=f"optimiser steps ({d.steps})")
    p.add_argument("--batch", type=int, default=d.batch, help=f"states per step ({d.batch})")
    p.add_argument("--lr", type=float, default=d.lr, help=f"peak learning rate ({d.lr})")
    p.add_argument("--seed", type=int, default=d.seed, help=f"init and batch seed ({d.seed})")
    p.add_argument("--threads", type=int, default=d.threads, help=f"torch threads ({d.threads})")
    p.add_argument(
        "--eval-every", type=int, default=d.eval_every, help=f"held-out check period ({d.eval_every})"
    )
    p.add_argument(
        "--backend",
        default="local",
        choices=("local", "ray"),
        help="where the rollouts are collected: local (this process, default) or ray (the episodes "
        "as Ray tasks, in chunks; the same data; the gradient steps stay here; see docs/rl.md)",
    )
    p.add_argument(
        "--address",
        metavar="ADDR",
        help="with --backend ray: a running Ray cluster (HOST:PORT, ray://HOST:PORT or auto); "
        "default: a local instance on 127.0.0.1 for each collection round",
    )
    p.add_argument(
        "--workers",
        type=int,
        help="with --backend ray: chunks in flight at most (a local instance gets that many CPUs "
        "x --threads; default: all CPUs)",
    )
    p.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint")
    p.add_argument("--no-export", action="store_true", help="skip the ONNX export and parity check")


def run(args: argparse.Namespace) -> int:
    fields = set(TrainConfig.__dataclass_fields__)
    cfg = TrainConfig(**{k: v for k, v in vars(args).items() if k in fields})
    if cfg.steps < 1 or cfg.batch < 1 or cfg.episodes < 1 or cfg.val_episodes < 1 or cfg.budget < 1:
        raise UserError("--steps, --batch, --episodes, --val-episodes and --budget must be >= 1")
    if not 0 <= cfg.beta <= 1:
        raise UserError("--beta must lie in [0, 1]")
    if args.workers is not None and args.backend != "ray":
        raise UserError("--workers: the local backend collects in this process; it needs --backend ray")
    log = train(cfg, resume=args.resume, backend=args.backend, address=args.address, workers=args.workers)
    print(
        json.dumps(
            {
                "steps": log["step"][-1] if log["step"] else 0,
                "wall_s": round(log["wall_s"], 1),
                "held_out_agreement": log["val_acc"][-1] if log["val_acc"] else None,
            }
        )
    )
    if not args.no_export:
        export_trained(Path(cfg.out))
    return 0


TRAIN_HELP = __doc__


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=TRAIN_HELP, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(p)
    return run(p.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
