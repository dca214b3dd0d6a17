# x86-64 Linux box with 2 CPU cores and no accelerator (e.g. a small cloud VM or a NUC-class
# companion computer limited to 2 cores). Device profiles are data: the runtime reads the
# execution provider, precision, threads and TTA schedule from here. Schema: docs/profiles.md.
name: x86-cpu-2
description: "x86-64 CPU, 2 cores, onnxruntime CPU EP with the int8 trunk; TTA scope mlp in torch (bf16 map)"
execution_provider: CPUExecutionProvider
precision: int8        # dynamic-quantised trunk/head ONNX (bundle variant *_int8.onnx)
# onnxruntime intra-op threads and torch threads of the TTA worker. One: the second core stays with the
# mission loop, MAVLink and the detector. Measured on a shared 2-core VM (load ~4): with 2 threads the
# OpenMP barriers waited on a descheduled core and the head-scope update took 6.6 s; with 1 thread 0.36 s.
threads: 1
# The trunk runs once per tile, before the search starts: it may take both cores. Spin-waiting off:
# on a shared 2-core VM (load ~9) the int8 ViT-L trunk took 3.9 s with 2 sleeping threads, 6.4 s with
# 2 spinning and 5.9 s with 1 (medians of 3, interleaved).
trunk_threads: 2
spin_wait: false
tta:
  period_steps: 20     # reference trigger: every 20 steps, or after a step that found a target
  deadline_s: 2.0      # real seconds; a later update is dropped, the last map stays in use
  scope: mlp           # last block's LN2 + MLP + projection; its attention output cached per tile
  precision: bf16      # the new map's matmuls in bf16 (AMX-BF16 on this Xeon); use fp32 on a CPU without
# Expected latencies (seconds) with the real ViT-L/14 @ 336 architecture (random weights: dense-layer
# timings do not depend on the values). See latency_notes for where each figure comes from.
expected_latency_s:
  first_map: 0.94
  tta_update: 0.15
  tta_update_head: 0.31
  tta_update_reference: 20.0
  kmeans: 0.17
  planner_step: 0.00004
latency_notes:
  first_map: "measured: searchtta profile --bundle VIT_L_BUNDLE --profile x86-cpu-2 (int8 trunk on 2 non-spinning threads + head + map), 0.938 s and 0.931 s in two runs (2026-12-15, load 3.7-10); fp32 trunk 4.16 s and 3.64 s in the same runs; int8 patch cosine vs fp32 min 0.99955"
  tta_update: "measured: same runs, scope mlp with the bf16 map, 151 samples (104 distinct cells), medians 0.150 s and 0.136 s (new map alone 0.047 s and 0.045 s; at fp32 0.178 s and 0.176 s)"
  tta_update_head: "measured: same runs, scope head (last block + projection), 0.313 s and 0.308 s"
  tta_update_reference: "measured: same runs, whole-encoder forward + backward + Adam + forward (304 M parameters): 26.1 s and 14.0 s (174x and 102x the mlp update)"
  kmeans: "measured: same runs, select_regions on 576 x 512 (k = 1..8 + silhouettes): 0.174 s and 0.139 s"
  planner_step: "measured: same runs, Information Surfing next_cell, median of 50"
latency_source: "`searchtta profile` with a random-weight ViT-L/14@336 bundle on the project's shared 2-core x86-64 VM (2026-12-15; issue 16)"
# Limits `searchtta profile` checks (pass/fail): issue 16's targets for ViT-L on this class of machine.
# *_s / *_mb are maxima; min_speedup_vs_reference is the profile scope's required speed-up over the
# reference procedure in the same run.
budgets:
  first_map_s: 1.2           # once per tile, before the search starts (int8 trunk)
  tta_update_s: 0.15         # mlp scope: one step + new map
  kmeans_s: 2.0              # once per episode
  planner_step_s: 0.05       # per cell; a cell takes seconds to fly
  peak_rss_mb: 1500          # the runtime path alone, in a fresh process (docs/profiles.md)
  min_speedup_vs_reference: 80
