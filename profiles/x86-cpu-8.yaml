# x86-64 Linux box with 8 CPU cores and no accelerator. Schema: docs/profiles.md.
name: x86-cpu-8
description: "x86-64 CPU, 8 cores, onnxruntime CPU EP with the int8 trunk; TTA head in torch fp32"
execution_provider: CPUExecutionProvider
precision: int8
threads: 8
tta:
  period_steps: 20
  deadline_s: 1.0
  scope: mlp
  precision: fp32      # bf16 pays only with AMX-BF16 / AVX512-BF16 (x86-cpu-2's Xeon has it)
expected_latency_s:
  first_map: 0.2
  tta_update: 0.03
  tta_update_head: 0.06
  tta_update_reference: 4.3
  kmeans: 0.1
  planner_step: 0.0001
latency_notes:
  first_map: "estimated, scaled from the int8 ViT-L trunk measured at 1 thread on the x86-cpu-2 VM (1.24 s, docs/profiles.md int8 table) by 8 threads at ~80% efficiency, plus head and map"
  tta_update: "estimated, from FLOPs: mlp scope ~15.6 GFLOP at 8 threads x 132 GFLOP/s (fp32 matmul, one core of the x86-cpu-2 Xeon, measured) at ~50% efficiency"
  tta_update_head: "estimated, scaled from the x86-cpu-2 measured 1-thread head-scope figure (0.36 s) by 8 threads at ~75% efficiency"
  tta_update_reference: "estimated, scaled from the x86-cpu-2 measured 1-thread figure (27.2 s) by 8 threads at ~80% efficiency"
  kmeans: "estimated: OpenCV k-means is partly multi-threaded, silhouettes are numpy (BLAS); x86-cpu-2 measured 0.18 s"
  planner_step: "estimated: single-threaded numpy, same as x86-cpu-2 (measured 0.0001 s)"
latency_source: "estimates scaled from the x86-cpu-2 measurements; re-measure with `searchtta profile --profile x86-cpu-8`"
budgets:
  first_map_s: 10.0
  tta_update_s: 0.25
  kmeans_s: 1.0
  planner_step_s: 0.05
  peak_rss_mb: 6000
  min_speedup_vs_reference: 25
