"""Satellite encoder runtime: the `Encoder` boundary, the bundle-backed implementation, and a fake.

    encoder = SatelliteEncoder(load_bundle("bundles/x"), precision="int8", intra_op_threads=4)
    encoder.encode(rgb_tile)                   # trunk (+ head) run ONCE per tile, tokens cached
    base = encoder.score_map(query_embedding)  # ScoreMap: probabilities + planner map
    head = encoder.build_torch_head()          # fresh torch copy of the base head, for TTA
    adapted = encoder.patch_embeddings_with(head)

The trunk always runs in onnxruntime. The base patch embeddings come from the ONNX head of the
same precision when the bundle has one (`head_runtime="onnx"`), else from the torch head.
Requested execution providers must really be active: onnxruntime silently drops a provider it
cannot load (e.g. CUDA without its libraries), which here is an error, not a fallback.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from onboard.core.scoremap import LOGIT_SCALE, ScoreMap
from onboard.errors import UserError
from onboard.vision.bundle import HEAD_INPUT, HEAD_OUTPUT, TRUNK_INPUT, TRUNK_OUTPUT, ModelBundle
from onboard.vision.preprocess import preprocess_rgb
from onboard.vision.vit import ClipVisionHead

if TYPE_CHECKING:  # onnxruntime ships no type information (pyproject: ignore_missing_imports): Any
    import onnxruntime as ort

    from onboard.device_profile import DeviceProfile


class Encoder(ABC):
    """Satellite tile -> patch embeddings -> score maps (one tile at a time)."""

    grid: int
    embedding_dim: int
    logit_scale: float = LOGIT_SCALE

    @abstractmethod
    def encode(self, rgb: np.ndarray) -> None:
        """Set the current tile (RGB uint8, H x W x 3) and compute its base embeddings."""

    @abstractmethod
    def patch_embeddings(self) -> np.ndarray:
        """(grid*grid, embedding_dim) L2-normalised base embeddings of the current tile, row-major."""

    def score_map(self, query_embedding: np.ndarray) -> ScoreMap:
        query = np.asarray(query_embedding, dtype=np.float64).reshape(-1)
        if query.shape != (self.embedding_dim,) or not np.all(np.isfinite(query)):
            raise UserError(
                f"query embedding must be {self.embedding_dim} finite values, got shape {query.shape}"
            )
        return ScoreMap.from_embeddings(self.patch_embeddings(), query, self.grid, self.logit_scale)


def _session_options(
    intra_op_threads: int | None,
    inter_op_threads: int | None,
    profile_prefix: str | Path | None,
    allow_spinning: bool | None = None,
) -> ort.SessionOptions:
    import onnxruntime as ort

    opts = ort.SessionOptions()
    if intra_op_threads is not None:
        opts.intra_op_num_threads = int(intra_op_threads)
    if inter_op_threads is not None:
        opts.inter_op_num_threads = int(inter_op_threads)
    if allow_spinning is not None:  # off: pool threads sleep instead of spinning (shared / busy cores)
        opts.add_session_config_entry("session.intra_op.allow_spinning", "1" if allow_spinning else "0")
    if profile_prefix is not None:
        opts.enable_profiling = True
        opts.profile_file_prefix = str(profile_prefix)
    return opts


def open_session(
    path: str | Path,
    providers: Sequence[str],
    intra_op_threads: int | None = None,
    inter_op_threads: int | None = None,
    profile_prefix: str | Path | None = None,
    allow_spinning: bool | None = None,
) -> ort.InferenceSession:
    """An onnxruntime session that really uses the first requested provider (no silent CPU fallback).

    `profile_prefix`: turn on onnxruntime's profiler; `session.end_profiling()` returns its JSON path.
    """
    import onnxruntime as ort

    available = ort.get_available_providers()
    missing = [p for p in providers if p not in available]
    if missing:
        raise UserError(
            f"onnxruntime provider(s) {', '.join(missing)} not available (have {', '.join(available)})"
        )
    try:
        session = ort.InferenceSession(
            str(path),
            _session_options(intra_op_threads, inter_op_threads, profile_prefix, allow_spinning),
            providers=list(providers),
        )
    except Exception as exc:  # onnxruntime raises its own Fail / InvalidGraph types
        raise UserError(f"{path}: onnxruntime cannot load it ({str(exc).splitlines()[0]})") from exc
    if session.get_providers()[0] != providers[0]:
        raise UserError(
            f"{path}: {providers[0]} requested but onnxruntime runs on {session.get_providers()[0]}"
        )
    return session


class SatelliteEncoder(Encoder):
    def __init__(
        self,
        bundle: ModelBundle,
        precision: str = "fp32",
        providers: Sequence[str] = ("CPUExecutionProvider",),
        intra_op_threads: int | None = None,
        inter_op_threads: int | None = None,
        head_runtime: str = "onnx",
        trunk_threads: int | None = None,
        allow_spinning: bool | None = None,
    ) -> None:
        if head_runtime not in ("onnx", "torch"):
            raise UserError(f"head_runtime must be 'onnx' or 'torch', got {head_runtime!r}")
        m = bundle.manifest
        self.bundle = bundle
        self.config = m.vision_config
        self.split_block = m.split_block
        self.grid = m.grid
        self.embedding_dim = m.embedding_dim
        self.logit_scale = m.logit_scale
        self.precision = precision
        trunk = intra_op_threads if trunk_threads is None else trunk_threads
        self._trunk = open_session(
            bundle.path("trunk", precision), providers, trunk, inter_op_threads, allow_spinning=allow_spinning
        )
        self._head_session = None
        if head_runtime == "onnx":
            head_path = bundle.find("head", precision) or bundle.find("head", "fp32")
            if head_path is None:
                raise UserError(f"bundle {bundle.root}: no ONNX head (use head_runtime='torch')")
            self._head_session = open_session(
                head_path, providers, intra_op_threads, inter_op_threads, allow_spinning=allow_spinning
            )
        self._base_head_state = {k: v.float() for k, v in bundle.head_state_dict().items()}
        self._torch_head: ClipVisionHead | None = None
        if head_runtime == "torch":
            self._torch_head = self.build_torch_head()  # also validates head.safetensors up front
        self._tokens: np.ndarray | None = None
        self._patches: np.ndarray | None = None

    @classmethod
    def from_profile(
        cls, bundle: ModelBundle, profile: DeviceProfile, precision: str | None = None
    ) -> SatelliteEncoder:
        """The encoder a device profile asks for: provider, precision (default the profile's),
        `threads` for the head session, `trunk_threads` for the trunk, `spin_wait`."""
        return cls(
            bundle,
            precision or profile.precision,
            (profile.execution_provider,),
            intra_op_threads=profile.threads,
            trunk_threads=profile.trunk_intra_op_threads,
            allow_spinning=profile.spin_wait,
        )

    def encode(self, rgb: np.ndarray) -> None:
        pre = self.bundle.manifest.preprocessing
        pixels = preprocess_rgb(rgb, pre.image_size, tuple(pre.mean), tuple(pre.std))
        tokens = self._trunk.run([TRUNK_OUTPUT], {TRUNK_INPUT: pixels})[0]
        expected = (1, self.config.num_tokens, self.config.hidden_size)
        if tokens.shape != expected:
            raise UserError(f"trunk output has shape {tokens.shape}, manifest implies {expected}")
        if not np.all(np.isfinite(tokens)):
            raise UserError("trunk produced NaN/inf tokens (corrupt model or input?)")
        if self._head_session is not None:
            patches = self._head_session.run([HEAD_OUTPUT], {HEAD_INPUT: tokens})[0][0]
        else:
            assert self._torch_head is not None  # head_runtime "torch" (checked in __init__)
            with torch.no_grad():
                patches = self._torch_head(torch.from_numpy(tokens))[0].numpy()
        self._tokens = tokens
        self._patches = patches.astype(np.float32)

    def _require_tile(self) -> tuple[np.ndarray, np.ndarray]:
        """The current tile's (trunk tokens, base patch embeddings); encode() sets both together."""
        if self._tokens is None or self._patches is None:
            raise RuntimeError("no tile encoded yet: call encode(rgb) first")
        return self._tokens, self._patches

    def patch_embeddings(self) -> np.ndarray:
        return self._require_tile()[1]

    def trunk_tokens(self) -> torch.Tensor:
        """The cached trunk output (1, num_tokens, hidden) of the current tile, as a torch tensor."""
        return torch.from_numpy(self._require_tile()[0])

    @property
    def manifest_extra(self) -> Mapping[str, Any]:
        """The bundle manifest's free-form `extra` (TorchHeadEncoder, onboard/vision/encoder_protocol.py)."""
        return self.bundle.manifest.extra

    def build_torch_head(self) -> ClipVisionHead:
        """A new fp32 torch head initialised to the base weights (independent copy)."""
        state = {k: v.clone() for k, v in self._base_head_state.items()}
        return ClipVisionHead.from_state_dict(
            self.config, self.split_block, state, str(self.bundle.path("head_weights"))
        )

    def patch_embeddings_with(self, head: ClipVisionHead) -> np.ndarray:
        """(grid*grid, D) embeddings of the current tile under a (possibly adapted) torch head."""
        with torch.no_grad():
            out: torch.Tensor = head(self.trunk_tokens())  # nn.Module.__call__ returns Any
            return out[0].numpy()
