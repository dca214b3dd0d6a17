"""embed_query picks the right encoder and refuses mismatched bundles (real bundles: tests/export)."""

from __future__ import annotations

import pytest

from onboard.errors import UserError
from onboard.vision.query_bundle import file_entry, write_query_manifest
from onboard.vision.query_embed import embed_query


def _bundle(root, kind):
    root.mkdir()
    (root / "x.onnx").write_bytes(b"x")
    role = "audio_encoder" if kind == "sound" else "image_encoder"
    write_query_manifest(root, "q", kind, 8, [file_entry(root, "x.onnx", role)], {}, {}, {})
    return root


def test_kind_mismatches_are_one_line_errors(tmp_path):
    sound = _bundle(tmp_path / "s", "sound")
    clip = _bundle(tmp_path / "c", "image+text")
    with pytest.raises(UserError, match="is a sound encoder; a text query needs image\\+text"):
        embed_query(sound, "text", "Animalia")
    with pytest.raises(UserError, match="is a image\\+text encoder; a sound query needs sound"):
        embed_query(clip, "sound", "a.wav")
    with pytest.raises(UserError, match="query kind 'smell'"):
        embed_query(clip, "smell", "x")
