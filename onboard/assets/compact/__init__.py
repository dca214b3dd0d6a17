"""Compact SynthAVS encoder bundle (data files; see manifest.yaml and docs/model_card.md)."""
