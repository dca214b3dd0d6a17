"""The shipped RL attention policy (policy.onnx; MODEL_CARD.md)."""
