"""A tiny random-weight BioCLIP-architecture checkpoint (open_clip ViT keys and config) and its
exported query bundle: the real model class and export path, small widths, any embedding dim."""

from __future__ import annotations

from pathlib import Path

MERGES = ["a n", "i m", "an im", "c o", "co r", "v u", "vu s</w>", "cor vus</w>", "a l", "al ia</w>"]


def tiny_bioclip_config(embed_dim: int = 512):
    from export.bioclip_model import OpenClipConfig

    return OpenClipConfig(
        embed_dim=embed_dim,
        image_size=32,
        patch_size=8,
        vision_width=32,
        vision_layers=1,
        vision_head_width=16,
        context_length=16,
        vocab_size=512 + len(MERGES) + 2,
        text_width=24,
        text_heads=2,
        text_layers=1,
    )


def write_vocab(path: Path) -> Path:
    path.write_text("#version: test\n" + "\n".join(MERGES) + "\n")
    return path


def make_tiny_bioclip_checkpoint(
    folder: Path, embed_dim: int = 512, seed: int = 0, name: str = "open_clip_model.safetensors"
) -> Path:
    """open_clip_config.json + weights in the published BioCLIP layout."""
    import torch

    from export.bioclip_model import OpenClipModel, save_open_clip

    torch.manual_seed(seed)
    cfg = tiny_bioclip_config(embed_dim)
    return save_open_clip(OpenClipModel(cfg).eval().state_dict(), cfg, folder, name=name)


def make_tiny_bioclip_bundle(out: Path, embed_dim: int = 512) -> Path:
    from export.bioclip import export_bioclip

    src = make_tiny_bioclip_checkpoint(out.parent / f"{out.name}-checkpoint", embed_dim)
    export_bioclip(src, out, vocab=write_vocab(out.parent / f"{out.name}-vocab.txt"))
    return out
