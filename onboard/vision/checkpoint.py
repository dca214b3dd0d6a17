"""Load `ClipVisionTransformer` weights from checkpoints, without `transformers` and without pickle.

Source formats:
- Hugging Face directory: config.json (`clip_vision_model`, or a full `clip` config whose
  `vision_config` is used) + model.safetensors (or a sharded model.safetensors.index.json), or
  pytorch_model.bin read with torch.load(weights_only=True) - tensors only, never arbitrary objects.
  A full CLIPModel checkpoint works too: its text tower is ignored.
- A single .safetensors written by `ClipVisionTransformer.save_safetensors` (config in metadata).
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import torch

from onboard.errors import UserError
from onboard.vision.vit import CONFIG_METADATA_KEY, ClipVisionConfig, ClipVisionTransformer

# Buffers some transformers versions store that carry no learned information.
_IGNORED_KEYS = ("vision_model.embeddings.position_ids",)
_OUR_PREFIXES = ("vision_model.", "visual_projection.")


def read_safetensors(path: Path) -> tuple[dict[str, torch.Tensor], dict[str, str]]:
    """Tensors and metadata of a safetensors file; a corrupt file is a UserError."""
    from safetensors import safe_open

    try:
        with safe_open(str(path), framework="pt") as f:
            meta = f.metadata() or {}
            return {k: f.get_tensor(k) for k in f.keys()}, meta  # noqa: SIM118 - safe_open has no items()
    except FileNotFoundError as exc:
        raise UserError(f"{path}: file not found") from exc
    except Exception as exc:  # safetensors raises several private error types
        raise UserError(f"{path}: not a valid safetensors file ({exc})") from exc


def read_torch_tensors(path: Path) -> object:
    """torch.load(weights_only=True): tensors and plain containers only, never arbitrary objects
    (whatever the file holds: callers check its shape, e.g. a dict of tensors).

    A pickle that needs more is refused in one line naming what it asked for (torch's own advice
    to set weights_only=False is not passed on); nothing in the file is executed.
    """
    try:
        return torch.load(str(path), map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise UserError(f"{path}: file not found") from None
    except Exception as exc:
        text = str(exc)
        if "Weights only load failed" in text:
            found = re.search(r"GLOBAL ([\w.]+)", text)
            what = f" ({found.group(1)})" if found else ""
            raise UserError(
                f"{path}: refused: this pickle loads more than tensors{what}; nothing in it was run. "
                "Use the checkpoint's .safetensors, or convert this file where you trust its source"
            ) from None
        first = next((line for line in text.splitlines() if line.strip()), type(exc).__name__)
        raise UserError(f"{path}: not a readable torch tensor file ({first[:160]})") from None


def _read_torch_bin(path: Path) -> dict[str, torch.Tensor]:
    state = read_torch_tensors(path)
    if not isinstance(state, dict):
        raise UserError(f"{path}: expected a state dict, got {type(state).__name__}")
    return state


def read_hf_weights(directory: Path) -> dict[str, torch.Tensor]:
    """A HF model directory's weights: model.safetensors, a sharded index, or a tensors-only .bin."""
    single = directory / "model.safetensors"
    index = directory / "model.safetensors.index.json"
    binary = directory / "pytorch_model.bin"
    if single.is_file():
        return read_safetensors(single)[0]
    if index.is_file():
        try:
            shards = sorted(set(json.loads(index.read_text())["weight_map"].values()))
        except (ValueError, KeyError, TypeError) as exc:
            raise UserError(f"{index}: malformed safetensors index ({exc})") from exc
        state: dict[str, torch.Tensor] = {}
        for shard in shards:
            state.update(read_safetensors(directory / shard)[0])
        return state
    if binary.is_file():
        return _read_torch_bin(binary)
    raise UserError(f"{directory}: no model.safetensors, model.safetensors.index.json or pytorch_model.bin")


def load_state_dict_checked(
    model: ClipVisionTransformer, state: dict[str, torch.Tensor], source: str
) -> None:
    """Strict load of the vision keys (other towers ignored) with one-line errors on mismatch."""
    ours = {k: v for k, v in state.items() if k.startswith(_OUR_PREFIXES) and k not in _IGNORED_KEYS}
    expected = model.state_dict()
    missing = sorted(set(expected) - set(ours))
    unexpected = sorted(set(ours) - set(expected))
    if missing:
        raise UserError(f"{source}: {len(missing)} weights missing, e.g. {missing[0]}")
    if unexpected:
        raise UserError(
            f"{source}: {len(unexpected)} unexpected weights, e.g. {unexpected[0]} (config mismatch?)"
        )
    for key, value in ours.items():
        if tuple(value.shape) != tuple(expected[key].shape):
            raise UserError(
                f"{source}: {key} has shape {tuple(value.shape)}, config expects {tuple(expected[key].shape)}"
            )
        if not value.is_floating_point():
            raise UserError(f"{source}: {key} is not a floating-point tensor ({value.dtype})")
    model.load_state_dict({k: v.float() for k, v in ours.items()})


def load_hf_directory(directory: str | Path, split_block: int | None = None) -> ClipVisionTransformer:
    """A HF `CLIPVisionModelWithProjection` (or `CLIPModel`) directory -> fp32 eval-mode model."""
    directory = Path(directory)
    config_path = directory / "config.json"
    if not config_path.is_file():
        raise UserError(f"{directory}: no config.json (expected a Hugging Face model directory)")
    try:
        config = ClipVisionConfig.from_dict(json.loads(config_path.read_text()))
    except ValueError as exc:
        raise UserError(f"{config_path}: invalid JSON ({exc})") from exc
    except TypeError as exc:
        raise UserError(f"{config_path}: bad field ({exc})") from exc
    model = ClipVisionTransformer(config, split_block=split_block)
    load_state_dict_checked(model, read_hf_weights(directory), str(directory))
    return model.eval()


def load_vit_safetensors(path: str | Path, split_block: int | None = None) -> ClipVisionTransformer:
    """A file from `ClipVisionTransformer.save_safetensors` -> fp32 eval-mode model."""
    path = Path(path)
    state, meta = read_safetensors(path)
    if CONFIG_METADATA_KEY not in meta:
        raise UserError(f"{path}: no '{CONFIG_METADATA_KEY}' metadata (not written by save_safetensors?)")
    try:
        config = ClipVisionConfig.from_dict(json.loads(meta[CONFIG_METADATA_KEY]))
    except (ValueError, TypeError) as exc:
        raise UserError(f"{path}: bad config metadata ({exc})") from exc
    if split_block is None and meta.get("split_block", "").isdigit():
        split_block = int(meta["split_block"])
    model = ClipVisionTransformer(config, split_block=split_block)
    load_state_dict_checked(model, state, str(path))
    return model.eval()


def load_vit(source: str | Path, split_block: int | None = None) -> ClipVisionTransformer:
    """Either source format (directory -> HF, file -> our safetensors)."""
    source = Path(source)
    if source.is_dir():
        return load_hf_directory(source, split_block)
    if source.is_file():
        if source.suffix != ".safetensors":
            raise UserError(f"{source}: expected a HF model directory or a .safetensors file")
        return load_vit_safetensors(source, split_block)
    raise UserError(f"{source}: no such file or directory")
