"""One call from a query (sound file, ground image file, or text) to its embedding, for the runtime
and the CLI: picks the encoder from the query bundle's kind.

    embedding = embed_query("bundles/clap", "sound", "call.wav")          # (512,) float32, unit norm
    embedding = embed_query("bundles/bioclip", "text", "Animalia Chordata Aves ...")
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from onboard.errors import UserError
from onboard.vision.query_bundle import load_query_bundle

QUERY_KINDS = ("sound", "image", "text")


def embed_query(
    bundle_dir: str | Path,
    kind: str,
    value: str | Path,
    seed: int = 0,
    providers: Sequence[str] = ("CPUExecutionProvider",),
    threads: int | None = None,
) -> np.ndarray:
    if kind not in QUERY_KINDS:
        raise UserError(f"query kind {kind!r} not one of {', '.join(QUERY_KINDS)}")
    bundle = load_query_bundle(bundle_dir)
    wanted = "sound" if kind == "sound" else "image+text"
    if bundle.kind != wanted:
        raise UserError(
            f"query bundle {bundle.root} is a {bundle.kind} encoder; a {kind} query needs {wanted}"
        )
    if kind == "sound":
        from onboard.vision.query_audio import SoundQueryEncoder

        return SoundQueryEncoder(bundle, providers, threads).embed_file(value, seed=seed)
    from onboard.vision.query_clip import ImageQueryEncoder, TextQueryEncoder

    if kind == "image":
        return ImageQueryEncoder(bundle, providers, threads).embed_file(value)
    return TextQueryEncoder(bundle, providers, threads).embed(str(value))
