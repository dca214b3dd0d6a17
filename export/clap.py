"""CLAP (HTSAT-fused) audio tower -> query bundle (ONNX + parity report + manifest).

    from export.clap import export_clap
    result = export_clap("checkpoints/clap-htsat-fused", "bundles/clap")   # an HF ClapModel directory

Host side only: needs the `transformers` export extra. The directory is read locally
(`local_files_only=True`: never a hub download). What is exported is the audio branch the
Search-TTA reference uses for sound queries: `audio_model` + `audio_projection`, with `is_longer`
fixed to True (transformers' feature extractor marks the single clip of a batch as longer, see
onboard/vision/query_audio.py). Parity: the runtime path (numpy features + ONNX) against
transformers' `ClapFeatureExtractor` + `ClapModel.get_audio_features` on seeded waveforms
(short, exactly 10 s and long clips); the export fails if the cosine is below 0.9999.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from onboard.errors import UserError
from onboard.vision.query_audio import (
    AUDIO_INPUT,
    AUDIO_OUTPUT,
    CHUNK_FRAMES,
    MAX_SECONDS,
    N_MELS,
    SAMPLE_RATE,
)
from onboard.vision.query_bundle import file_entry, load_query_bundle, write_query_manifest

MIN_COSINE = 0.9999
PARITY_SECONDS = (3.3, 10.0, 14.2)


class _AudioTower(nn.Module):
    def __init__(self, clap) -> None:
        super().__init__()
        self.audio_model = clap.audio_model
        self.audio_projection = clap.audio_projection

    def forward(self, input_features: torch.Tensor) -> torch.Tensor:
        is_longer = torch.ones(input_features.shape[0], 1, dtype=torch.bool)
        pooled = self.audio_model(input_features=input_features, is_longer=is_longer).pooler_output
        return self.audio_projection(pooled)


@dataclass(frozen=True)
class ClapExportResult:
    bundle_dir: Path
    parity: list[dict]


def load_clap(source: str | Path):
    try:
        from transformers import ClapModel
    except ImportError as exc:
        raise UserError("CLAP export needs transformers (pip install 'search-tta-onboard[export]')") from exc
    source = Path(source)
    if not (source / "config.json").is_file():
        raise UserError(f"{source}: not an HF ClapModel directory (no config.json)")
    try:
        model = ClapModel.from_pretrained(str(source), local_files_only=True)
    except (OSError, ValueError) as exc:
        raise UserError(f"{source}: cannot load as ClapModel ({str(exc).splitlines()[0]})") from None
    if not model.config.audio_config.enable_fusion:
        raise UserError(
            f"{source}: audio_config.enable_fusion is false; Search-TTA uses the HTSAT-fused model"
        )
    return model.float().eval()


def _reference_embedding(model, waveform: np.ndarray, seed: int) -> np.ndarray:
    from transformers import ClapFeatureExtractor

    fe = ClapFeatureExtractor()
    np.random.seed(seed)  # transformers draws the long-clip crops from the global numpy RNG
    feats = fe(waveform, sampling_rate=SAMPLE_RATE, return_tensors="pt")
    with torch.no_grad():
        out = model.get_audio_features(input_features=feats["input_features"], is_longer=feats["is_longer"])
    out = getattr(out, "pooler_output", out)  # transformers 5 returns a model output
    return out[0].double().numpy()


def export_clap(source, out_dir, *, name: str | None = None, overwrite: bool = False, opset: int = 17,
                progress=None) -> ClapExportResult:  # fmt: skip
    from onboard.vision.encoder import open_session
    from onboard.vision.query_audio import clap_features

    say = progress or (lambda _m: None)
    out_dir = Path(out_dir)
    if out_dir.exists() and any(out_dir.iterdir()):
        if not overwrite:
            raise UserError(f"{out_dir}: not empty (use --overwrite to replace its contents)")
        shutil.rmtree(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    say("loading the CLAP model")
    model = load_clap(source)
    dim = int(model.config.projection_dim)
    say("exporting the audio tower to ONNX")
    example = torch.zeros(1, 4, CHUNK_FRAMES, N_MELS)
    onnx_path = out_dir / "audio_encoder.onnx"
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # tracer warnings about the fixed is_longer branch
        torch.onnx.export(_AudioTower(model).eval(), (example,), str(onnx_path), input_names=[AUDIO_INPUT],
                          output_names=[AUDIO_OUTPUT], opset_version=opset, dynamo=False)  # fmt: skip

    say("checking parity against transformers")
    session = open_session(onnx_path, ("CPUExecutionProvider",))
    rng = np.random.default_rng(0)
    parity = []
    for i, seconds in enumerate(PARITY_SECONDS):
        t = np.arange(int(seconds * SAMPLE_RATE)) / SAMPLE_RATE
        wav = (0.3 * np.sin(2 * np.pi * (300 + 200 * i) * t) + 0.05 * rng.normal(size=t.size)).astype(
            np.float32
        )
        ours = session.run([AUDIO_OUTPUT], {AUDIO_INPUT: clap_features(wav, seed=i)})[0][0].astype(np.float64)
        ref = _reference_embedding(model, wav, seed=i)
        ours_n, ref_n = ours / np.linalg.norm(ours), ref / np.linalg.norm(ref)
        parity.append({"seconds": seconds, "max_abs_diff": float(np.abs(ours_n - ref_n).max()),
                       "cosine": float(ours_n @ ref_n)})  # fmt: skip
    (out_dir / "parity.json").write_text(
        json.dumps({"waveforms": parity, "min_cosine": MIN_COSINE}, indent=2)
    )
    worst = min(p["cosine"] for p in parity)
    if worst < MIN_COSINE:
        raise UserError(
            f"CLAP ONNX export does not match transformers (min cosine {worst:.6f}): export is broken"
        )
    files = [
        file_entry(out_dir, "audio_encoder.onnx", "audio_encoder"),
        file_entry(out_dir, "parity.json", "parity_report"),
    ]
    write_query_manifest(
        out_dir,
        name=name or out_dir.name,
        kind="sound",
        embedding_dim=dim,
        files=files,
        preprocessing={"sample_rate": SAMPLE_RATE, "channels": 1, "max_seconds": MAX_SECONDS,
                       "padding": "repeatpad", "truncation": "fusion", "features": "log-mel 64 HTK, hop 480, n_fft 1024"},
        parity={"min_cosine": worst, "max_abs_diff": max(p["max_abs_diff"] for p in parity)},
        source={"format": "hf ClapModel directory", "path": str(Path(source).resolve()), "fusion": True},
    )  # fmt: skip
    load_query_bundle(out_dir)
    say(f"query bundle written to {out_dir}")
    return ClapExportResult(out_dir, parity)
