"""BioCLIP (open_clip ViT-B/16) image and text towers -> one query bundle (ONNX + BPE vocab + manifest).

    from export.bioclip import export_bioclip
    export_bioclip("checkpoints/bioclip", "bundles/bioclip")    # open_clip_config.json + weights

Host side. The weights load through `export.bioclip_model` (open_clip's keys, no open_clip import:
it needs torchvision). The tokenizer's BPE merges file (bpe_simple_vocab_16e6.txt.gz, shipped
inside the open_clip package) is found in an installed open_clip package without importing it,
or given with `vocab=`; it is stored decompressed in the bundle. Parity: ONNX against the torch
model on seeded images (through the runtime preprocessing) and taxonomy strings (through the
runtime tokenizer); below cosine 0.9999 the export fails.
"""

from __future__ import annotations

import importlib.util
import json
import shutil
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from export.bioclip_model import OpenClipModel, load_open_clip
from onboard.errors import UserError
from onboard.vision.query_bundle import file_entry, load_query_bundle, write_query_manifest
from onboard.vision.query_clip import (
    CROP,
    IMAGE_INPUT,
    IMAGE_OUTPUT,
    RESIZE,
    TEXT_INPUT,
    TEXT_OUTPUT,
    preprocess_query_image,
)
from onboard.vision.query_tokenizer import ClipTokenizer

VOCAB_NAME = "bpe_simple_vocab_16e6.txt"
MIN_COSINE = 0.9999
PARITY_TEXTS = (
    "Animalia Chordata Aves Passeriformes Corvidae Corvus corax",
    "Animalia Chordata Mammalia Carnivora Felidae Puma concolor",
    "Plantae Tracheophyta Magnoliopsida Fabales Fabaceae Acacia koa",
)


class _Image(nn.Module):
    def __init__(self, model: OpenClipModel) -> None:
        super().__init__()
        self.model = model

    def forward(self, pixels: torch.Tensor) -> torch.Tensor:
        return self.model.encode_image(pixels)


class _Text(nn.Module):
    def __init__(self, model: OpenClipModel) -> None:
        super().__init__()
        self.model = model

    def forward(self, tokens: torch.Tensor) -> torch.Tensor:
        return self.model.encode_text(tokens)


@dataclass(frozen=True)
class BioclipExportResult:
    bundle_dir: Path
    parity: list[dict]


def find_open_clip_vocab() -> Path | None:
    """bpe_simple_vocab_16e6.txt.gz inside an installed open_clip package (located, not imported)."""
    spec = importlib.util.find_spec("open_clip")
    for folder in (spec.submodule_search_locations or []) if spec else []:
        path = Path(folder) / f"{VOCAB_NAME}.gz"
        if path.is_file():
            return path
    return None


def _cosine(a: np.ndarray, b: np.ndarray) -> float:
    a, b = np.asarray(a, np.float64).reshape(-1), np.asarray(b, np.float64).reshape(-1)
    return float(a @ b / (np.linalg.norm(a) * np.linalg.norm(b)))


def export_bioclip(
    source,
    out_dir,
    *,
    vocab=None,
    name: str | None = None,
    overwrite: bool = False,
    opset: int = 17,
    progress=None,
) -> BioclipExportResult:
    from onboard.vision.encoder import open_session

    say = progress or (lambda _m: None)
    out_dir = Path(out_dir)
    vocab = Path(vocab) if vocab else find_open_clip_vocab()
    if vocab is None or not vocab.is_file():
        raise UserError(
            f"BPE vocabulary {vocab or VOCAB_NAME + '.gz'} not found: give --vocab (it ships inside open_clip)"
        )
    say("loading the open_clip model")
    model = load_open_clip(source)
    cfg = model.config
    tokenizer = ClipTokenizer.from_vocab(vocab, cfg.context_length)
    if len(tokenizer.encoder) != cfg.vocab_size:
        raise UserError(
            f"{vocab}: {len(tokenizer.encoder)} tokens, the model's vocab_size is {cfg.vocab_size}"
        )
    if out_dir.exists() and any(out_dir.iterdir()):
        if not overwrite:
            raise UserError(f"{out_dir}: not empty (use --overwrite to replace its contents)")
        shutil.rmtree(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / VOCAB_NAME).write_text(
        "\n".join([f"#version: bpe (from {vocab.name})"] + [" ".join(m) for m in tokenizer.bpe_ranks]) + "\n"
    )

    say("exporting the image and text towers to ONNX")
    pixels = torch.zeros(1, 3, cfg.image_size, cfg.image_size)
    tokens = torch.from_numpy(tokenizer(PARITY_TEXTS[0])[None])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for module, example, path, names in (
            (_Image(model), pixels, out_dir / "image_encoder.onnx", (IMAGE_INPUT, IMAGE_OUTPUT)),
            (_Text(model), tokens, out_dir / "text_encoder.onnx", (TEXT_INPUT, TEXT_OUTPUT)),
        ):
            torch.onnx.export(
                module.eval(),
                (example,),
                str(path),
                input_names=[names[0]],
                output_names=[names[1]],
                opset_version=opset,
                dynamo=False,
            )

    say("checking parity (ONNX vs torch)")
    img_session = open_session(out_dir / "image_encoder.onnx", ("CPUExecutionProvider",))
    txt_session = open_session(out_dir / "text_encoder.onnx", ("CPUExecutionProvider",))
    rng = np.random.default_rng(0)
    parity = []
    for i in range(3):
        rgb = rng.integers(0, 256, size=(300 + 40 * i, 260, 3), dtype=np.uint8)
        px = preprocess_query_image(rgb, RESIZE * cfg.image_size // CROP, cfg.image_size)
        with torch.no_grad():
            ref = model.encode_image(torch.from_numpy(px))[0].numpy()
        ours = img_session.run([IMAGE_OUTPUT], {IMAGE_INPUT: px})[0][0]
        parity.append(
            {
                "tower": "image",
                "input": f"random {rgb.shape[0]}x{rgb.shape[1]}",
                "cosine": _cosine(ours, ref),
                "max_abs_diff": float(np.abs(ours - ref).max()),
            }
        )
    for text in PARITY_TEXTS:
        ids = tokenizer(text)[None]
        with torch.no_grad():
            ref = model.encode_text(torch.from_numpy(ids))[0].numpy()
        ours = txt_session.run([TEXT_OUTPUT], {TEXT_INPUT: ids})[0][0]
        parity.append(
            {
                "tower": "text",
                "input": text,
                "cosine": _cosine(ours, ref),
                "max_abs_diff": float(np.abs(ours - ref).max()),
            }
        )
    (out_dir / "parity.json").write_text(json.dumps({"checks": parity, "min_cosine": MIN_COSINE}, indent=2))
    worst = min(p["cosine"] for p in parity)
    if worst < MIN_COSINE:
        raise UserError(
            f"BioCLIP ONNX export does not match torch (min cosine {worst:.6f}): export is broken"
        )
    files = [
        file_entry(out_dir, "image_encoder.onnx", "image_encoder"),
        file_entry(out_dir, "text_encoder.onnx", "text_encoder"),
        file_entry(out_dir, VOCAB_NAME, "tokenizer_vocab"),
        file_entry(out_dir, "parity.json", "parity_report"),
    ]
    write_query_manifest(
        out_dir,
        name=name or out_dir.name,
        kind="image+text",
        embedding_dim=cfg.embed_dim,
        files=files,
        preprocessing={
            "resize": RESIZE * cfg.image_size // CROP,
            "crop": cfg.image_size,
            "mean": "imagenet",
            "context_length": cfg.context_length,
            "text": "raw taxonomy string, no prompt template",
        },
        parity={
            "min_cosine": worst,
            "reference": "torch (export.bioclip_model; matches open_clip ViT-B-16, see tests)",
        },
        source={"format": "open_clip", "path": str(Path(source).resolve()), "config": cfg.to_dict()},
    )
    load_query_bundle(out_dir)
    say(f"query bundle written to {out_dir}")
    return BioclipExportResult(out_dir, parity)
