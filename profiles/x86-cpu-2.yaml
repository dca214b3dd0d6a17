# x86-64 Linux box with 2 CPU cores and no accelerator (e.g. a small cloud VM or a NUC-class
# companion computer limited to 2 cores). Device profiles are data: the runtime reads the
# execution provider, precision, threads and TTA schedule from here. Schema: docs/profiles.md.
name: x86-cpu-2
description: "x86-64 CPU, 2 cores, onnxruntime CPU EP with the int8 trunk; TTA head in torch fp32"
execution_provider: CPUExecutionProvider
precision: int8        # dynamic-quantised trunk/head ONNX (bundle variant *_int8.onnx)
threads: 2             # onnxruntime intra-op threads and torch threads of the TTA worker
tta:
  period_steps: 20     # reference trigger: every 20 steps, or after a step that found a target
  deadline_s: 2.0      # real seconds; a later update is dropped, the last map stays in use
  scope: head          # adapt the bundle head (last block + projection) on cached trunk tokens
# Expected latencies (seconds) with the real ViT-L/14 @ 336 architecture. See latency_notes
# for where each figure comes from; `searchtta profile --profile x86-cpu-2` re-measures them.
expected_latency_s:
  first_map: 4.0
  tta_update: 0.5
  tta_update_reference: 40.0
  kmeans: 0.3
  planner_step: 0.001
latency_notes:
  first_map: "estimated: ~350 GFLOP ViT-L/14@336 forward at ~90 GFLOP/s (int8 VNNI, 2 cores); re-measure with searchtta profile"
  tta_update: "estimated: ~30 GFLOP (last block loss pass + backward + regeneration) + Adam on 13 M parameters"
  tta_update_reference: "estimated: full ViT-L forward + backward + Adam (304 M parameters) + forward, ~1.4 TFLOP fp32"
  kmeans: "estimated: OpenCV k-means k=1..8 + silhouettes on 576 x 512"
  planner_step: "estimated: Information Surfing, 11x11 window on a 24x24 map"
latency_source: "estimates until replaced by `searchtta profile --arch vit-l-14-336 --profile x86-cpu-2` output"
# Limits `searchtta profile` checks (pass/fail). *_s / *_mb are maxima; min_speedup_vs_reference
# is the head-scope update's required speed-up over the reference procedure in the same run.
budgets:
  first_map_s: 30.0          # once per tile, before the search starts
  tta_update_s: 0.5          # head scope: one step + map regeneration
  kmeans_s: 2.0              # once per episode
  planner_step_s: 0.05       # per cell; a cell takes seconds to fly
  peak_rss_mb: 6000          # runtime path (trunk session + head + TTA), before the reference timing
  min_speedup_vs_reference: 25
