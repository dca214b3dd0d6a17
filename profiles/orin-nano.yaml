# NVIDIA Jetson Orin Nano 8 GB (1024-core Ampere GPU, 32 Tensor Cores; 6-core Cortex-A78AE @ 1.5 GHz;
# 40 INT8 TOPS sparse / 20 dense, NVIDIA's published module figures, original power mode).
# Schema: docs/profiles.md. Nothing here is measured on an Orin Nano: GPU figures are the paper's
# Orin AGX timings scaled by NVIDIA's published INT8 TOPS ratio (275 : 40, i.e. x6.9), CPU figures
# by cores x clock (AGX 12 x 2.2 GHz : Nano 6 x 1.5 GHz, i.e. x2.9). 8 GB is shared by CPU and GPU:
# the reference full-encoder update (Adam state for 304 M parameters, ~5 GB) does not fit next to
# the runtime, one reason the head scope is the default.
name: orin-nano
description: "Jetson Orin Nano 8 GB, TensorRT EP fp16 trunk, TTA head on the 6 A78AE cores"
execution_provider: TensorrtExecutionProvider
precision: fp16
threads: 4
tta:
  period_steps: 20
  deadline_s: 3.0
  scope: head
expected_latency_s:
  first_map: 0.96
  tta_update: 0.70
  tta_update_reference: 2.55
  kmeans: 2.84
  planner_step: 0.004
latency_notes:
  first_map: "estimated, scaled from the paper's Orin AGX CLIP inference 0.14 s by the INT8 TOPS ratio x6.9"
  tta_update_reference: "estimated, scaled from the paper's Orin AGX TTA update 0.37 s by the TOPS ratio x6.9 (memory permitting)"
  kmeans: "estimated, scaled from the paper's Orin AGX k-means 0.97 s by CPU cores x clock x2.9"
  tta_update: "estimated, scaled from the orin-agx head-scope estimate by CPU cores x clock x2.9"
  planner_step: "estimated, scaled from orin-agx by CPU clock"
latency_source: "estimated, scaled from the Search-TTA paper's Orin AGX timings with NVIDIA's published TOPS / CPU figures"
budgets:
  first_map_s: 15.0
  tta_update_s: 3.0
  kmeans_s: 5.0
  planner_step_s: 0.05
  peak_rss_mb: 5000
