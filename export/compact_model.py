"""The compact SynthAVS encoder's architecture (its own module so that the bundle writer and the
trainer both import it without importing each other)."""

from __future__ import annotations

from onboard.errors import UserError
from onboard.vision.vit import ClipVisionConfig


def compact_config(
    width: int = 128, blocks: int = 8, heads: int = 4, mlp: int | None = None
) -> ClipVisionConfig:
    """The shipped compact encoder by default: width 128, 8 blocks, 4 heads (about 1.8 M parameters).

    Eight blocks so the adapted head (the last block + projection) is a small part of the
    encoder: a head-scope TTA update is then > 10x cheaper than a whole-encoder update.
    Other sizes (`--width/--blocks/--heads/--mlp`) keep the same I/O contract; they are for
    experiments such as the int8 width study in docs/profiles.md, not the embedded default.
    """
    if width < 8 or blocks < 2 or heads < 1 or width % heads:
        raise UserError(f"need width >= 8 divisible by heads and >= 2 blocks, got {width}/{blocks}/{heads}")
    mlp = 4 * width if mlp is None else mlp
    if mlp < 1:
        raise UserError(f"--mlp must be >= 1, got {mlp}")
    return ClipVisionConfig(
        image_size=336,
        patch_size=14,
        hidden_size=width,
        num_hidden_layers=blocks,
        num_attention_heads=heads,
        intermediate_size=mlp,
        projection_dim=512,
        hidden_act="quick_gelu",
    )
