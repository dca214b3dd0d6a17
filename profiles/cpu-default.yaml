# Default device profile: any x86-64 / ARM64 Linux CPU, no accelerator.
# Device profiles are data: the runtime reads the execution provider, precision, thread count
# and the TTA schedule from here (never `if jetson:` branches in code).
name: cpu-default
execution_provider: CPUExecutionProvider
precision: fp32
threads: 2            # onnxruntime intra-op threads and torch threads for the TTA worker
tta:
  period_steps: 20    # reference trigger: every 20 steps, or on a step that found a target
  deadline_s: 5.0     # real (wall) seconds; a later update is dropped and the last map stays
  scope: head         # adapt only the encoder head (the last blocks), not the whole encoder
# Expected latencies (seconds) for the compact bundle on a 2-core x86 VM; used for planning the
# schedule and checked against `searchtta profile`. They are estimates until measured there.
expected_latency_s:
  score_map: 0.2
  tta_update: 1.0
latency_source: "estimate for the compact model on a 2-core x86-64 VM; replace with `searchtta profile` output"
