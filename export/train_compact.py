"""Train the compact default satellite encoder on SynthAVS (in-domain species only).

    python -m export.train_compact --out build/compact --minutes 24 --seed 0

The model is the project's pure-torch CLIP ViT (`onboard.vision.vit`) in a small
configuration with the Search-TTA I/O contract: 336 px input, patch 14 -> 24x24 patches,
512-d projection, patch scores sigmoid(cos / 0.07).

Objective: the patch-level contrastive loss of Search-TTA's satellite encoder - patch
embeddings against species query embeddings at temperature 0.07 (logit scale 1/0.07, the
same scale the score map uses), multi-positive: every patch inside the habitat of a species
is a positive for that species' query (labels from the SynthAVS ground-truth suitability),
with a same-species mask across the batch. It is symmetric:

  * query -> patches (per tile): softmax over the tile's 576 patches, target proportional to
    the species' suitability on that tile (tiles without its habitat are skipped);
  * patch -> queries: softmax over the K in-domain species, target proportional to each
    species' suitability at that patch (all species whose habitat it is are positives).

Queries are fresh noisy "ground observations" every step. Training is time-budgeted: the
learning-rate schedule (warm-up, cosine decay) follows elapsed time, so the run ends on time
on whatever CPU it gets; the number of steps done is recorded in the training log.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from export.compact_model import compact_config
from export.synth_data import TrainPool, build_pool, dihedral
from onboard.core.scoremap import LOGIT_SCALE
from onboard.errors import UserError
from onboard.sim.synthavs import family_species
from onboard.vision.preprocess import IMAGENET_MEAN, IMAGENET_STD
from onboard.vision.vit import ClipVisionConfig, ClipVisionTransformer, init_weights

POSITIVE_MIN = 0.3  # a (tile, species) or patch counts as labelled when its best suitability >= this


@dataclass(frozen=True)
class TrainSettings:
    minutes: float = 24.0
    seed: int = 0
    batch_size: int = 8
    pool_size: int = 800
    lr: float = 2e-3
    weight_decay: float = 0.05
    warmup_fraction: float = 0.03
    workers: int = 2
    max_steps: int | None = None  # stop early after this many steps (tests, quick looks)

    def __post_init__(self) -> None:
        if not self.minutes > 0:
            raise UserError(f"--minutes must be > 0, got {self.minutes}")
        if self.batch_size < 1 or self.pool_size < 1:
            raise UserError("batch size and pool size must be >= 1")
        if self.seed < 0:
            raise UserError(f"--seed must be >= 0, got {self.seed}")


def contrastive_loss(
    patches: torch.Tensor,
    queries: torch.Tensor,
    labels: torch.Tensor,
    logit_scale: float = LOGIT_SCALE,
    calibration_weight: float = 1.0,
) -> tuple[torch.Tensor, dict[str, float]]:
    """Multi-positive patch-level contrastive loss.

    patches: (B, N, D) and queries: (K, D), both L2-normalised; labels: (B, N, K) suitability >= 0.
    """
    logits = logit_scale * torch.einsum("bnd,kd->bnk", patches, queries)
    # query -> patches of one tile.
    tile_mass = labels.sum(dim=1, keepdim=True)  # (B, 1, K)
    tile_valid = labels.amax(dim=1) >= POSITIVE_MIN  # (B, K)
    target_q = labels / tile_mass.clamp_min(1e-6)
    loss_q = -(target_q * F.log_softmax(logits, dim=1)).sum(dim=1)  # (B, K)
    loss_q = loss_q[tile_valid].mean() if tile_valid.any() else logits.sum() * 0
    # patch -> queries.
    patch_mass = labels.sum(dim=2, keepdim=True)  # (B, N, 1)
    patch_valid = labels.amax(dim=2) >= POSITIVE_MIN  # (B, N)
    target_p = labels / patch_mass.clamp_min(1e-6)
    loss_p = -(target_p * F.log_softmax(logits, dim=2)).sum(dim=2)
    loss_p = loss_p[patch_valid].mean() if patch_valid.any() else logits.sum() * 0
    # Calibration: the runtime reads p = sigmoid(cos / 0.07) as a probability (map, SPPP loss).
    loss_cal = F.binary_cross_entropy_with_logits(logits, labels)
    loss = loss_q + loss_p + calibration_weight * loss_cal
    parts = {
        "loss_q": float(loss_q.detach()),
        "loss_p": float(loss_p.detach()),
        "loss_cal": float(loss_cal.detach()),
    }
    return loss, parts


def _normalise_batch(images_uint8: np.ndarray) -> torch.Tensor:
    x = torch.from_numpy(np.ascontiguousarray(images_uint8)).permute(0, 3, 1, 2).float() / 255.0
    mean = torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1)
    std = torch.tensor(IMAGENET_STD).view(1, 3, 1, 1)
    return (x - mean) / std


def _observations(rng: np.random.Generator) -> torch.Tensor:
    return torch.from_numpy(np.stack([sp.observe(rng) for sp in family_species("in")]))


def _lr_factor(progress: float, warmup: float) -> float:
    if progress < warmup:
        return max(progress / warmup, 0.02)
    t = min(1.0, (progress - warmup) / max(1e-9, 1.0 - warmup))
    return 0.1 + 0.9 * 0.5 * (1.0 + np.cos(np.pi * t))


def train(
    settings: TrainSettings,
    config: ClipVisionConfig | None = None,
    pool: TrainPool | None = None,
    on_step=None,
) -> tuple[ClipVisionTransformer, dict]:
    """Train from scratch; returns the model and a training log (dict).

    on_step: optional callable(step, elapsed_fraction, loss) for progress reporting.
    """
    config = config or compact_config()
    torch.manual_seed(settings.seed)
    rng = np.random.default_rng(settings.seed)
    if pool is None:
        pool = build_pool(settings.pool_size, settings.seed, config.image_size, settings.workers)
    if pool.image_size != config.image_size:
        raise ValueError(f"pool images are {pool.image_size} px, model wants {config.image_size}")
    model = init_weights(ClipVisionTransformer(config), seed=settings.seed)
    model.train()
    opt = torch.optim.AdamW(model.parameters(), lr=settings.lr, weight_decay=settings.weight_decay)
    budget_s = settings.minutes * 60.0
    start = time.perf_counter()
    history: list[dict] = []
    step = 0
    while True:
        elapsed = time.perf_counter() - start
        progress = elapsed / budget_s
        if progress >= 1.0 or (settings.max_steps is not None and step >= settings.max_steps):
            break
        for group in opt.param_groups:
            group["lr"] = settings.lr * _lr_factor(progress, settings.warmup_fraction)
        idx = rng.choice(len(pool), size=min(settings.batch_size, len(pool)), replace=False)
        images, labels = dihedral(pool.images[idx], pool.labels[idx], int(rng.integers(8)))
        pixels = _normalise_batch(images)
        target = torch.from_numpy(np.ascontiguousarray(labels, dtype=np.float32)).flatten(1, 2)  # (B, N, K)
        patches = model(pixels)
        loss, parts = contrastive_loss(patches, _observations(rng), target)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
        step += 1
        loss_value = float(loss.detach())
        if not np.isfinite(loss_value):
            raise RuntimeError(f"training diverged at step {step} (loss {loss_value})")
        history.append({"step": step, "t_s": round(elapsed, 1), "loss": loss_value, **parts})
        if on_step:
            on_step(step, min(1.0, progress), loss_value)
    model.eval()
    log = {
        "settings": asdict(settings),
        "config": config.to_dict(),
        "steps": step,
        "train_seconds": round(time.perf_counter() - start, 1),
        "pool_size": len(pool),
        "final_loss_mean_last_20": float(np.mean([h["loss"] for h in history[-20:]])) if history else None,
        "history": history[:: max(1, len(history) // 200)],
    }
    return model, log


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m export.train_compact",
        description=(
            "Train the compact default satellite encoder (small CLIP ViT, 336 px, 24x24 patches, 512-d) "
            "on SynthAVS in-domain species with the patch-level multi-positive contrastive loss, then "
            "write the model bundle (ONNX trunk fp32 + int8, ONNX head, safetensors head, manifest)."
        ),
    )
    p.add_argument("--out", required=True, type=Path, help="output directory for the bundle and training log")
    p.add_argument("--minutes", type=float, default=24.0, help="training time budget in minutes (default 24)")
    p.add_argument("--seed", type=int, default=0, help="seed for the training pool, init and sampling")
    p.add_argument(
        "--pool-size", type=int, default=800, help="SynthAVS train tiles to pre-generate (default 800)"
    )
    p.add_argument("--lr", type=float, default=2e-3, help="peak AdamW learning rate (default 2e-3)")
    p.add_argument("--batch-size", type=int, default=8, help="tiles per step (default 8)")
    p.add_argument("--threads", type=int, default=2, help="torch CPU threads (default 2)")
    p.add_argument("--no-export", action="store_true", help="only save the full safetensors checkpoint")
    arch = p.add_argument_group(
        "architecture (default: the shipped compact encoder, width 128, 8 blocks, 4 heads, MLP 512)"
    )
    arch.add_argument("--width", type=int, default=128, help="transformer width (default 128)")
    arch.add_argument(
        "--blocks", type=int, default=8, help="transformer blocks; the head is the last one (default 8)"
    )
    arch.add_argument(
        "--heads", type=int, default=4, help="attention heads, must divide the width (default 4)"
    )
    arch.add_argument("--mlp", type=int, default=None, help="MLP hidden size (default 4 x width)")
    return p


def main(argv: list[str] | None = None) -> int:
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    args = _parser().parse_args(argv)
    try:
        settings = TrainSettings(
            minutes=args.minutes,
            seed=args.seed,
            batch_size=args.batch_size,
            pool_size=args.pool_size,
            lr=args.lr,
        )
        if args.threads < 1:
            raise UserError(f"--threads must be >= 1, got {args.threads}")
        config = compact_config(args.width, args.blocks, args.heads, args.mlp)
    except UserError as exc:
        print(f"train_compact: error: {exc}", file=sys.stderr)
        return 2
    torch.set_num_threads(args.threads)
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    columns = (TextColumn("{task.description}"), BarColumn(), TextColumn("{task.fields[info]}"))
    with Progress(*columns, TimeElapsedColumn(), TimeRemainingColumn()) as bar:
        t_pool = time.perf_counter()
        task = bar.add_task("SynthAVS pool", total=settings.pool_size, info="")
        pool = build_pool(
            settings.pool_size,
            settings.seed,
            config.image_size,
            settings.workers,
            progress=lambda n: bar.update(task, completed=n, info=f"{n} tiles"),
        )
        pool_s = time.perf_counter() - t_pool
        task = bar.add_task("training", total=1.0, info="")
        model, log = train(
            settings,
            config,
            pool,
            on_step=lambda s, f, loss: bar.update(task, completed=f, info=f"step {s} loss {loss:.3f}"),
        )
        bar.update(task, completed=1.0)
    log["pool_seconds"] = round(pool_s, 1)
    if args.no_export:
        model.save_safetensors(out / "full.safetensors")
    else:
        from export.synth_bundle import write_compact_bundle

        log["bundle"] = write_compact_bundle(model, out, training=log)
    (out / "training_log.json").write_text(json.dumps(log, indent=1))
    print(f"trained {log['steps']} steps in {log['train_seconds']} s (pool {log['pool_seconds']} s) -> {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
