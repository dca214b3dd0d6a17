"""Model bundle: a directory with manifest.yaml and the ONNX / safetensors files it lists.

manifest.yaml (format_version 1):

    format: search-tta-bundle
    format_version: 1
    name: clip-vit-l14-336-searchtta
    description: free text
    model:
      architecture: clip_vision_transformer
      vision_config: {image_size: 336, patch_size: 14, hidden_size: 1024, ...}  # HF names
      split_block: 23          # trunk = blocks [0, 23), head = blocks [23, 24) + projection
      embedding_dim: 512
      logit_scale: 14.285714   # p = sigmoid(logit_scale * cos)
    preprocessing: {image_size: 336, resize: bilinear_antialias, scale: 0.00392156862745098,
                    mean: [0.485, 0.456, 0.406], std: [0.229, 0.224, 0.225]}
    grid: 24
    token_layout: {cls_tokens: 1, patch_tokens: 576, order: row_major}
    files:
      - {path: trunk.onnx, role: trunk, precision: fp32, sha256: <64 hex>, bytes: 1234}
      - {path: head.onnx, role: head, precision: fp32, sha256: ..., bytes: ...}
      - {path: head.safetensors, role: head_weights, precision: fp32, sha256: ..., bytes: ...}
      - {path: trunk_int8.onnx, role: trunk, precision: int8, ...}     # optional variants
      - {path: queries.safetensors, role: query_embeddings, ...}       # optional
    parity: {...}   # optional summary written by the exporter
    extra: {...}    # optional, free-form (training provenance etc.)

ONNX contracts: trunk `pixels` (B, 3, S, S) float32 -> `tokens` (B, 1 + grid^2, hidden) float32;
head `tokens` -> `patch_embeddings` (B, grid^2, D) float32, L2-normalised (fp16 variants keep
float32 inputs/outputs). head.safetensors holds the head parameters under full-model HF keys.

Loading verifies the sha256 of every listed file and fails with one-line `UserError`s; only
safetensors / ONNX / text files may be listed, so nothing is ever unpickled.
"""

from __future__ import annotations

import hashlib
import math
import re
from dataclasses import asdict, dataclass, field
from pathlib import Path, PurePosixPath
from typing import Any, cast

import numpy as np
import yaml

from onboard.errors import UserError
from onboard.vision.vit import ClipVisionConfig, check_split_block

MANIFEST_NAME = "manifest.yaml"
FORMAT_NAME = "search-tta-bundle"
FORMAT_VERSION = 1
ROLES = ("trunk", "head", "head_weights", "query_embeddings", "query_encoder", "parity_report")
PRECISIONS = ("fp32", "fp16", "int8")
ALLOWED_SUFFIXES = (".onnx", ".safetensors", ".json", ".txt", ".yaml")  # no pickle-capable formats
TRUNK_INPUT, TRUNK_OUTPUT = "pixels", "tokens"
HEAD_INPUT, HEAD_OUTPUT = "tokens", "patch_embeddings"
_SHA256 = re.compile(r"^[0-9a-f]{64}$")


def sha256_of(path: Path, chunk: int = 1 << 20) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            digest.update(block)
    return digest.hexdigest()


def _require(cond: bool, where: str, msg: str) -> None:
    if not cond:
        raise UserError(f"{where}: {msg}")


def _mapping(data: Any, where: str) -> dict[str, Any]:
    _require(isinstance(data, dict), where, f"expected a mapping, got {type(data).__name__}")
    return cast("dict[str, Any]", data)  # a dict: checked just above


@dataclass(frozen=True)
class BundleFile:
    path: str  # relative POSIX path inside the bundle
    role: str
    sha256: str
    precision: str = "fp32"
    bytes: int | None = None

    def __post_init__(self) -> None:
        where = f"manifest file {self.path!r}"
        p = PurePosixPath(str(self.path))
        _require(
            isinstance(self.path, str) and bool(self.path) and not p.is_absolute() and ".." not in p.parts,
            where,
            "path must be relative and stay inside the bundle",
        )
        _require(
            p.suffix in ALLOWED_SUFFIXES,
            where,
            f"file type {p.suffix!r} not allowed ({', '.join(ALLOWED_SUFFIXES)})",
        )
        _require(self.role in ROLES, where, f"role {self.role!r} not one of {', '.join(ROLES)}")
        _require(
            self.precision in PRECISIONS,
            where,
            f"precision {self.precision!r} not one of {', '.join(PRECISIONS)}",
        )
        _require(
            isinstance(self.sha256, str) and bool(_SHA256.match(self.sha256)),
            where,
            "sha256 must be 64 hex digits",
        )


@dataclass(frozen=True)
class Preprocessing:
    image_size: int
    resize: str = "bilinear_antialias"
    scale: float = 1.0 / 255.0
    mean: tuple[float, float, float] = (0.485, 0.456, 0.406)
    std: tuple[float, float, float] = (0.229, 0.224, 0.225)

    def __post_init__(self) -> None:
        _require(
            self.resize == "bilinear_antialias",
            "manifest preprocessing",
            f"resize {self.resize!r} unsupported",
        )
        _require(
            isinstance(self.image_size, int) and self.image_size > 0,
            "manifest preprocessing",
            "bad image_size",
        )
        _require(
            math.isclose(self.scale, 1 / 255, rel_tol=1e-9), "manifest preprocessing", "scale must be 1/255"
        )
        ok = len(self.mean) == 3 and len(self.std) == 3 and all(s > 0 for s in self.std)
        _require(ok, "manifest preprocessing", "need 3 means and 3 positive stds")


@dataclass(frozen=True)
class TokenLayout:
    cls_tokens: int = 1
    patch_tokens: int = 576
    order: str = "row_major"

    def __post_init__(self) -> None:
        _require(
            self.cls_tokens == 1 and self.order == "row_major",
            "manifest token_layout",
            "need 1 CLS token, row_major",
        )


@dataclass(frozen=True)
class BundleManifest:
    name: str
    vision_config: ClipVisionConfig
    split_block: int
    embedding_dim: int
    logit_scale: float
    preprocessing: Preprocessing
    grid: int
    token_layout: TokenLayout
    files: tuple[BundleFile, ...]
    description: str = ""
    architecture: str = "clip_vision_transformer"
    parity: dict[str, Any] = field(default_factory=dict)
    extra: dict[str, Any] = field(default_factory=dict)
    format_version: int = FORMAT_VERSION

    def __post_init__(self) -> None:
        w = "manifest"
        cfg = self.vision_config
        _require(isinstance(self.name, str) and bool(self.name), w, "name must be a non-empty string")
        _require(
            self.architecture == "clip_vision_transformer",
            w,
            f"architecture {self.architecture!r} unsupported",
        )
        check_split_block(cfg, self.split_block)
        _require(self.embedding_dim == cfg.projection_dim, w, "embedding_dim != vision_config.projection_dim")
        _require(self.grid == cfg.grid, w, f"grid {self.grid} != image_size/patch_size = {cfg.grid}")
        _require(self.token_layout.patch_tokens == self.grid**2, w, "token_layout.patch_tokens != grid^2")
        _require(
            self.preprocessing.image_size == cfg.image_size, w, "preprocessing.image_size != model image_size"
        )
        _require(
            isinstance(self.logit_scale, (int, float))
            and math.isfinite(self.logit_scale)
            and self.logit_scale > 0,
            w,
            "logit_scale must be a positive number",
        )
        keys = [(f.role, f.precision) for f in self.files]
        _require(len(set(keys)) == len(keys), w, "two files share the same role and precision")
        _require(len({f.path for f in self.files}) == len(self.files), w, "a file is listed twice")
        for needed in ("trunk", "head_weights"):
            _require(any(f.role == needed for f in self.files), w, f"no {needed} file listed")

    def to_dict(self) -> dict[str, Any]:
        return {
            "format": FORMAT_NAME,
            "format_version": self.format_version,
            "name": self.name,
            "description": self.description,
            "model": {
                "architecture": self.architecture,
                "vision_config": self.vision_config.to_dict(),
                "split_block": self.split_block,
                "embedding_dim": self.embedding_dim,
                "logit_scale": float(self.logit_scale),
            },
            "preprocessing": {
                **asdict(self.preprocessing),
                "mean": list(self.preprocessing.mean),
                "std": list(self.preprocessing.std),
            },
            "grid": self.grid,
            "token_layout": asdict(self.token_layout),
            "files": [{k: v for k, v in asdict(f).items() if v is not None} for f in self.files],
            "parity": self.parity,
            "extra": self.extra,
        }

    @classmethod
    def from_dict(cls, data: Any) -> BundleManifest:
        data = _mapping(data, "manifest")
        _require(data.get("format") == FORMAT_NAME, "manifest", f"format must be {FORMAT_NAME!r}")
        _require(
            data.get("format_version") == FORMAT_VERSION,
            "manifest",
            f"unsupported format_version {data.get('format_version')!r}",
        )
        # raw YAML values, as `data`'s: BundleManifest.__post_init__ checks them
        model: Any = _mapping(data.get("model"), "manifest model")
        files = data.get("files")
        _require(isinstance(files, list) and bool(files), "manifest", "files must be a non-empty list")
        try:
            return cls(
                name=data.get("name"),
                description=str(data.get("description", "")),
                architecture=model.get("architecture"),
                vision_config=ClipVisionConfig.from_dict(
                    _mapping(model.get("vision_config"), "manifest vision_config")
                ),
                split_block=model.get("split_block"),
                embedding_dim=model.get("embedding_dim"),
                logit_scale=model.get("logit_scale"),
                preprocessing=Preprocessing(**_mapping(data.get("preprocessing"), "manifest preprocessing")),
                grid=data.get("grid"),
                token_layout=TokenLayout(**_mapping(data.get("token_layout"), "manifest token_layout")),
                files=tuple(BundleFile(**_mapping(f, "manifest files entry")) for f in files),
                parity=_mapping(data.get("parity") or {}, "manifest parity"),
                extra=_mapping(data.get("extra") or {}, "manifest extra"),
            )
        except TypeError as exc:  # unknown / missing keys in a sub-mapping
            raise UserError(f"manifest: bad field ({exc})") from exc


def file_entry(root: Path, relpath: str, role: str, precision: str = "fp32") -> BundleFile:
    path = Path(root) / relpath
    return BundleFile(
        path=relpath, role=role, precision=precision, sha256=sha256_of(path), bytes=path.stat().st_size
    )


def write_manifest(root: str | Path, manifest: BundleManifest) -> Path:
    path = Path(root) / MANIFEST_NAME
    path.write_text(yaml.safe_dump(manifest.to_dict(), sort_keys=False))
    return path


@dataclass(frozen=True)
class ModelBundle:
    """A verified bundle on disk."""

    root: Path
    manifest: BundleManifest

    def find(self, role: str, precision: str = "fp32") -> Path | None:
        for f in self.manifest.files:
            if f.role == role and f.precision == precision:
                return self.root / f.path
        return None

    def path(self, role: str, precision: str = "fp32") -> Path:
        found = self.find(role, precision)
        if found is None:
            have = ", ".join(self.precisions(role)) or "none"
            raise UserError(f"bundle {self.root}: no {role} file in {precision} (available: {have})")
        return found

    def precisions(self, role: str) -> list[str]:
        return [f.precision for f in self.manifest.files if f.role == role]

    def extra_path(self, key: str, purpose: str) -> Path:
        """A file the manifest's `extra` names (verified with its sha256 when the bundle loaded)."""
        entry = self.manifest.extra.get(key)
        if not (isinstance(entry, dict) and "path" in entry):
            raise UserError(f"bundle {self.root}: {purpose} needs extra.{key} (a file with its sha256)")
        return self.root / str(entry["path"])

    def head_state_dict(self) -> dict[str, Any]:
        """Head parameters (torch tensors, full-model keys) from head.safetensors."""
        from onboard.vision.checkpoint import read_safetensors

        return read_safetensors(self.path("head_weights"))[0]

    def query_embeddings(self) -> dict[str, np.ndarray]:
        """Named query embeddings (each (embedding_dim,), float32) from the query_embeddings file."""
        from onboard.vision.checkpoint import read_safetensors

        tensors = read_safetensors(self.path("query_embeddings"))[0]
        out = {}
        for name, t in tensors.items():
            arr = t.float().numpy().reshape(-1)
            _require(
                arr.shape == (self.manifest.embedding_dim,), f"query embedding {name!r}", "wrong dimension"
            )
            out[name] = arr
        return out


def load_bundle(root: str | Path) -> ModelBundle:
    """Parse + validate manifest.yaml and verify every listed file's size and sha256."""
    root = Path(root)
    manifest_path = root / MANIFEST_NAME
    if not manifest_path.is_file():
        raise UserError(f"{root}: not a model bundle (no {MANIFEST_NAME})")
    try:
        data = yaml.safe_load(manifest_path.read_text())
    except (yaml.YAMLError, UnicodeDecodeError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise UserError(f"{manifest_path}: invalid YAML ({first})") from exc
    manifest = BundleManifest.from_dict(data)
    verify_files(root, [(f.path, f.sha256, f.bytes) for f in manifest.files])
    verify_files(root, extra_files(manifest.extra))
    return ModelBundle(root=root, manifest=manifest)


def extra_files(extra: dict[str, Any]) -> list[tuple[str, str, int | None]]:
    """Files a manifest's `extra` section names with a sha256 (e.g. full_weights: the whole encoder
    for full-scope TTA): they are loaded too, so they are verified like the listed files."""
    out = []
    for key, entry in extra.items():
        if isinstance(entry, dict) and "path" in entry:
            _require(
                isinstance(entry.get("sha256"), str) and bool(_SHA256.match(entry["sha256"])),
                f"manifest extra.{key}",
                "a file needs its sha256 (64 hex digits)",
            )
            out.append((str(entry["path"]), entry["sha256"], entry.get("bytes")))
    return out


def verify_files(root: Path, files: list[tuple[str, str, int | None]]) -> None:
    """The one check every bundle kind runs on every file it loads: a relative path that stays
    inside the bundle (no '..', no symlink out), present, of the recorded size, with the recorded
    sha256. One-line UserError on the first failure."""
    root = Path(root)
    for rel, digest, size in files:
        p = PurePosixPath(rel)
        if not rel or p.is_absolute() or ".." in p.parts:
            raise UserError(f"bundle {root}: file {rel!r} must be a relative path inside the bundle")
        path = root / rel
        if not path.is_file():
            raise UserError(f"bundle {root}: listed file {rel} is missing")
        if not path.resolve().is_relative_to(root.resolve()):
            raise UserError(f"bundle {root}: {rel} resolves outside the bundle (symlink?)")
        if size is not None and path.stat().st_size != size:
            raise UserError(f"bundle {root}: {rel} has {path.stat().st_size} bytes, manifest says {size}")
        if sha256_of(path) != digest:
            raise UserError(f"bundle {root}: sha256 mismatch for {rel} (corrupt or modified file)")
