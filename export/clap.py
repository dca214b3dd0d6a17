"""CLAP (HTSAT-fused) audio tower -> query bundle (ONNX + parity report + manifest).

    from export.clap import export_clap
    result = export_clap("checkpoints/clap-htsat-fused", "bundles/clap")   # an HF ClapModel directory
    export_clap("search-tta-sound", "bundles/sound", base="clap-htsat-fused")  # audio-only fine-tune

Host side only: needs the `transformers` export extra. Directories are read locally (never a
hub download; `searchtta models get` fetches them first) and nothing is unpickled: the model is
built from config.json and the weights read from safetensors or a tensors-only torch file. The
source is a full `ClapModel` or an audio-only `ClapAudioModelWithProjection` (the Search-TTA
sound encoder); `base` is the checkpoint whose preprocessor_config.json describes the feature
extractor (checked against the runtime's features and used as the parity reference).
What is exported is the audio branch the Search-TTA reference uses for sound queries:
`audio_model` + `audio_projection`, with `is_longer` fixed to True (transformers' feature
extractor marks the single clip of a batch as longer, see onboard/vision/query_audio.py).
Parity: the runtime path (numpy features + ONNX) against transformers' `ClapFeatureExtractor` +
the transformers model on seeded waveforms (short, exactly 10 s and long clips); the export
fails if the cosine is below 0.9999.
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
    F_MAX,
    F_MIN,
    HOP,
    MAX_SECONDS,
    N_FFT,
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


# The runtime's fixed log-mel (onboard.vision.query_audio) against a preprocessor_config.json.
_RUNTIME_FEATURES = {
    "sampling_rate": SAMPLE_RATE,
    "feature_size": N_MELS,
    "fft_window_size": N_FFT,
    "hop_length": HOP,
    "max_length_s": MAX_SECONDS,
    "frequency_min": F_MIN,
    "frequency_max": F_MAX,
    "truncation": "fusion",
    "padding": "repeatpad",
}
_AUDIO_PREFIXES = ("audio_model.", "audio_projection.")


def load_clap(source: str | Path):
    """The CLAP audio tower from a local HF directory, without unpickling anything.

    Either a full `ClapModel` (model_type "clap", e.g. laion/clap-htsat-fused) or an audio-only
    `ClapAudioModelWithProjection` (model_type "clap_audio_model", e.g. the Search-TTA sound
    encoder). The config is read as JSON, the model built from it and the weights loaded from
    model.safetensors (or a tensors-only pytorch_model.bin); every audio weight must be there.
    """
    try:
        from transformers import ClapAudioConfig, ClapAudioModelWithProjection, ClapConfig, ClapModel
    except ImportError as exc:
        raise UserError("CLAP export needs transformers (pip install 'search-tta-onboard[export]')") from exc
    from onboard.vision.checkpoint import read_hf_weights

    source = Path(source)
    config_path = source / "config.json"
    if not config_path.is_file():
        raise UserError(f"{source}: not an HF ClapModel directory (no config.json)")
    try:
        raw = json.loads(config_path.read_text())
    except ValueError as exc:
        raise UserError(f"{config_path}: invalid JSON ({exc})") from None
    kind = raw.get("model_type") if isinstance(raw, dict) else None
    if kind == "clap":
        config = ClapConfig.from_dict(raw)
        fusion, model_cls = config.audio_config.enable_fusion, ClapModel
    elif kind == "clap_audio_model":
        config = ClapAudioConfig.from_dict(raw)
        fusion, model_cls = config.enable_fusion, ClapAudioModelWithProjection
    else:
        raise UserError(f"{config_path}: model_type {kind!r}, expected 'clap' or 'clap_audio_model'")
    if not fusion:
        raise UserError(
            f"{source}: audio_config.enable_fusion is false; Search-TTA uses the HTSAT-fused model"
        )
    state = read_hf_weights(source)
    model = model_cls(config)
    expected = {k: v for k, v in model.state_dict().items() if k.startswith(_AUDIO_PREFIXES)}
    missing = sorted(set(expected) - set(state))
    if missing:
        raise UserError(f"{source}: {len(missing)} audio weights missing, e.g. {missing[0]}")
    for key, want in expected.items():
        if tuple(state[key].shape) != tuple(want.shape):
            raise UserError(
                f"{source}: {key} has shape {tuple(state[key].shape)}, the config expects {tuple(want.shape)}"
            )
    model.load_state_dict({k: state[k] for k in expected}, strict=False)  # the text tower plays no part
    return model.float().eval()


def check_feature_extractor(base: str | Path) -> dict:
    """preprocessor_config.json of a base CLAP checkpoint; it must describe the runtime's features."""
    path = Path(base) / "preprocessor_config.json"
    try:
        cfg = json.loads(path.read_text())
    except FileNotFoundError:
        raise UserError(
            f"{base}: no preprocessor_config.json (the CLAP feature extractor's settings)"
        ) from None
    except ValueError as exc:
        raise UserError(f"{path}: invalid JSON ({exc})") from None
    if not isinstance(cfg, dict):
        raise UserError(f"{path}: expected a JSON object")
    for key, ours in _RUNTIME_FEATURES.items():
        if key in cfg and cfg[key] != ours:
            raise UserError(f"{path}: {key} is {cfg[key]!r}; the onboard features use {ours!r}")
    return cfg


def _reference_embedding(model, waveform: np.ndarray, seed: int, extractor: dict | None = None) -> np.ndarray:
    from transformers import ClapFeatureExtractor

    known = set(ClapFeatureExtractor().to_dict())
    fe = ClapFeatureExtractor(**{k: v for k, v in (extractor or {}).items() if k in known})
    np.random.seed(seed)  # transformers draws the long-clip crops from the global numpy RNG
    feats = fe(waveform, sampling_rate=SAMPLE_RATE, return_tensors="pt")
    with torch.no_grad():
        if hasattr(model, "get_audio_features"):  # ClapModel
            out = model.get_audio_features(
                input_features=feats["input_features"], is_longer=feats["is_longer"]
            )
            out = getattr(out, "pooler_output", out)  # transformers 5 returns a model output
        else:  # ClapAudioModelWithProjection
            out = model(input_features=feats["input_features"], is_longer=feats["is_longer"]).audio_embeds
    return out[0].double().numpy()


def export_clap(
    source,
    out_dir,
    *,
    name: str | None = None,
    overwrite: bool = False,
    opset: int = 17,
    base=None,
    progress=None,
) -> ClapExportResult:
    """`base`: a CLAP checkpoint directory whose preprocessor_config.json sets the reference
    feature extractor (checked against the runtime's features); default transformers' defaults."""
    from onboard.vision.encoder import open_session
    from onboard.vision.query_audio import clap_features

    say = progress or (lambda _m: None)
    out_dir = Path(out_dir)
    if out_dir.exists() and any(out_dir.iterdir()):
        if not overwrite:
            raise UserError(f"{out_dir}: not empty (use --overwrite to replace its contents)")
        shutil.rmtree(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    extractor = check_feature_extractor(base) if base is not None else None
    say("loading the CLAP model")
    model = load_clap(source)
    dim = int(model.config.projection_dim)
    say("exporting the audio tower to ONNX")
    example = torch.zeros(1, 4, CHUNK_FRAMES, N_MELS)
    onnx_path = out_dir / "audio_encoder.onnx"
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # tracer warnings about the fixed is_longer branch
        torch.onnx.export(
            _AudioTower(model).eval(),
            (example,),
            str(onnx_path),
            input_names=[AUDIO_INPUT],
            output_names=[AUDIO_OUTPUT],
            opset_version=opset,
            dynamo=False,
        )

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
        ref = _reference_embedding(model, wav, seed=i, extractor=extractor)
        ours_n, ref_n = ours / np.linalg.norm(ours), ref / np.linalg.norm(ref)
        parity.append(
            {
                "seconds": seconds,
                "max_abs_diff": float(np.abs(ours_n - ref_n).max()),
                "cosine": float(ours_n @ ref_n),
            }
        )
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
        preprocessing={
            "sample_rate": SAMPLE_RATE,
            "channels": 1,
            "max_seconds": MAX_SECONDS,
            "padding": "repeatpad",
            "truncation": "fusion",
            "features": "log-mel 64 HTK, hop 480, n_fft 1024",
        },
        parity={"min_cosine": worst, "max_abs_diff": max(p["max_abs_diff"] for p in parity)},
        source={
            "format": f"hf {type(model).__name__} directory",
            "path": str(Path(source).resolve()),
            "fusion": True,
            "feature_extractor": str(Path(base).resolve()) if base is not None else "transformers defaults",
        },
    )
    load_query_bundle(out_dir)
    say(f"query bundle written to {out_dir}")
    return ClapExportResult(out_dir, parity)
