# NVIDIA Jetson Orin NX 16 GB (1024-core Ampere GPU, 32 Tensor Cores; 8-core Cortex-A78AE @ 2.0 GHz;
# 100 INT8 TOPS sparse / 50 dense, NVIDIA's published module figures). Schema: docs/profiles.md.
# Nothing here is measured on an Orin NX: GPU figures are the paper's Orin AGX timings scaled by
# NVIDIA's published INT8 TOPS ratio (AGX 64 GB 275 : NX 16 GB 100, i.e. x2.75), CPU figures by
# cores x clock (AGX 12 x 2.2 GHz : NX 8 x 2.0 GHz, i.e. x1.65).
name: orin-nx
description: "Jetson Orin NX 16 GB, TensorRT EP fp16 trunk, TTA head on the 8 A78AE cores"
execution_provider: TensorrtExecutionProvider
precision: fp16
threads: 6
tta:
  period_steps: 20
  deadline_s: 1.5
  scope: head
expected_latency_s:
  first_map: 0.39
  tta_update: 0.40
  tta_update_reference: 1.02
  kmeans: 1.60
  planner_step: 0.003
latency_notes:
  first_map: "estimated, scaled from the paper's Orin AGX CLIP inference 0.14 s by the dense INT8 TOPS ratio x2.75"
  tta_update_reference: "estimated, scaled from the paper's Orin AGX TTA update 0.37 s by the TOPS ratio x2.75"
  kmeans: "estimated, scaled from the paper's Orin AGX k-means 0.97 s by CPU cores x clock x1.65"
  tta_update: "estimated, scaled from the orin-agx head-scope estimate by CPU cores x clock x1.65"
  planner_step: "estimated, scaled from orin-agx by CPU clock"
latency_source: "estimated, scaled from the Search-TTA paper's Orin AGX timings with NVIDIA's published TOPS / CPU figures"
budgets:
  first_map_s: 8.0
  tta_update_s: 1.5
  kmeans_s: 3.0
  planner_step_s: 0.05
  peak_rss_mb: 8000
