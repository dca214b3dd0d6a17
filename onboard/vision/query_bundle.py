"""Query-encoder bundle: a directory with manifest.yaml and the ONNX files of one query encoder.

manifest.yaml (format_version 1):

    format: search-tta-query-bundle
    format_version: 1
    name: clap-htsat-fused
    kind: sound                      # sound (CLAP) or image+text (BioCLIP: both towers + BPE vocab)
    embedding_dim: 512
    preprocessing: {...}             # what the runtime feeds the encoder (see query_audio.py)
    files:
      - {path: audio_encoder.onnx, role: audio_encoder, sha256: <64 hex>, bytes: 1234}
      - {path: parity.json, role: parity_report, sha256: ..., bytes: ...}
    parity: {...}                    # summary written by the exporter
    source: {...}                    # provenance (free-form)

Loading verifies every file's sha256 (one-line `UserError` on mismatch) and accepts only ONNX /
JSON / text files, so nothing is ever unpickled.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from typing import Any

import yaml

from onboard.errors import UserError
from onboard.vision.bundle import MANIFEST_NAME, sha256_of, verify_files

FORMAT_NAME = "search-tta-query-bundle"
FORMAT_VERSION = 1
KINDS = ("sound", "image+text")  # image+text: BioCLIP (both towers, one bundle)
ROLES = ("audio_encoder", "image_encoder", "text_encoder", "tokenizer_vocab", "parity_report")
ALLOWED_SUFFIXES = (".onnx", ".json", ".txt", ".yaml")


@dataclass(frozen=True)
class QueryBundle:
    root: Path
    name: str
    kind: str
    embedding_dim: int
    files: dict[str, str]  # role -> relative path
    preprocessing: dict[str, Any] = field(default_factory=dict)
    parity: dict[str, Any] = field(default_factory=dict)
    source: dict[str, Any] = field(default_factory=dict)

    def path(self, role: str) -> Path:
        if role not in self.files:
            raise UserError(f"query bundle {self.root}: no {role} file")
        return self.root / self.files[role]


def file_entry(root: Path, rel: str, role: str) -> dict[str, Any]:
    p = root / rel
    return {"path": rel, "role": role, "sha256": sha256_of(p), "bytes": p.stat().st_size}


def write_query_manifest(
    root: Path,
    name: str,
    kind: str,
    embedding_dim: int,
    files: list[dict[str, Any]],
    preprocessing: dict[str, Any],
    parity: dict[str, Any],
    source: dict[str, Any],
) -> None:
    data = {
        "format": FORMAT_NAME,
        "format_version": FORMAT_VERSION,
        "name": name,
        "kind": kind,
        "embedding_dim": int(embedding_dim),
        "preprocessing": preprocessing,
        "files": files,
        "parity": parity,
        "source": source,
    }
    (Path(root) / MANIFEST_NAME).write_text(yaml.safe_dump(data, sort_keys=False))


def load_query_bundle(root: str | Path) -> QueryBundle:
    root = Path(root)
    where = str(root / MANIFEST_NAME)
    if not (root / MANIFEST_NAME).is_file():
        raise UserError(f"{root}: not a query bundle (no {MANIFEST_NAME})")
    try:
        data = yaml.safe_load((root / MANIFEST_NAME).read_text())
    except yaml.YAMLError as exc:
        raise UserError(f"{where}: invalid YAML ({str(exc).splitlines()[0]})") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT_NAME:
        raise UserError(f"{where}: not a {FORMAT_NAME} manifest")
    if data.get("format_version") != FORMAT_VERSION:
        raise UserError(f"{where}: format_version {data.get('format_version')!r} unsupported (need 1)")
    kind, dim = data.get("kind"), data.get("embedding_dim")
    if kind not in KINDS:
        raise UserError(f"{where}: kind {kind!r} not one of {', '.join(KINDS)}")
    if not isinstance(dim, int) or isinstance(dim, bool) or dim <= 0:
        raise UserError(f"{where}: embedding_dim must be a positive integer, got {dim!r}")
    files: dict[str, str] = {}
    for entry in data.get("files") or []:
        if not isinstance(entry, dict):
            raise UserError(f"{where}: files: each entry must be a mapping")
        rel, role, digest = str(entry.get("path", "")), entry.get("role"), entry.get("sha256")
        p = PurePosixPath(rel)
        if not rel or p.is_absolute() or ".." in p.parts or p.suffix not in ALLOWED_SUFFIXES:
            raise UserError(
                f"{where}: file {rel!r}: must be a relative {'/'.join(ALLOWED_SUFFIXES)} path inside the bundle"
            )
        if role not in ROLES:
            raise UserError(f"{where}: file {rel!r}: role {role!r} not one of {', '.join(ROLES)}")
        if not isinstance(digest, str):
            raise UserError(f"{where}: file {rel!r}: needs its sha256")
        verify_files(root, [(rel, digest, entry.get("bytes"))])  # the model bundle's own checks
        files[role] = rel
    return QueryBundle(
        root=root,
        name=str(data.get("name") or root.name),
        kind=kind,
        embedding_dim=dim,
        files=files,
        preprocessing=dict(data.get("preprocessing") or {}),
        parity=dict(data.get("parity") or {}),
        source=dict(data.get("source") or {}),
    )
