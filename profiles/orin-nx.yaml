# NVIDIA Jetson Orin NX 16 GB (1024-core Ampere GPU, 32 Tensor Cores; 8-core Cortex-A78AE @ 2.0 GHz;
# 100 INT8 TOPS sparse / 50 dense, NVIDIA's published module figures). Schema: docs/profiles.md.
# Nothing here is measured on an Orin NX: the first map and the TTA update are estimated from FLOPs
# and memory bandwidth (latency_notes), k-means and the planner by CPU cores x clock
# (AGX 12 x 2.2 GHz : NX 8 x 2.0 GHz, i.e. x1.65).
name: orin-nx
description: "Jetson Orin NX 16 GB, TensorRT EP fp16 trunk, TTA head on the 8 A78AE cores"
execution_provider: TensorrtExecutionProvider
precision: fp16
threads: 6
tta:
  period_steps: 20
  deadline_s: 1.5
  scope: mlp
  precision: fp32
expected_latency_s:
  first_map: 0.094
  tta_update: 0.27
  tta_update_reference: 1.05
  kmeans: 1.60
  planner_step: 0.003
latency_notes:
  first_map: "estimated, from FLOPs and bandwidth: 381.9 GFLOP at 30% of ~15 dense fp16 TFLOPS (32 Tensor Cores at 918 MHz: AGX's ~43 x 32/64 x 918/1300) = 0.084 s; ~1 GB at 102.4 GB/s = 0.010 s; plus ~0.01 s preprocessing, head and map"
  tta_update_reference: "estimated, from FLOPs: the reference update is ~1.53 TFLOP (forward 382 + backward 764 + forward 382 GFLOP), which the paper's 0.37 s on Orin AGX puts at ~4.1 TFLOP/s effective; scaled by CUDA cores x clock (1024 x 918 MHz vs AGX 2048 x 1300 MHz, x0.353)"
  kmeans: "estimated, scaled from the paper's Orin AGX k-means 0.97 s by CPU cores x clock x1.65"
  tta_update: "estimated, from FLOPs and bandwidth: mlp scope ~15.6 GFLOP on 6 A78AE threads (6 x 2.0 GHz x 16 = 192 GFLOP/s fp32 peak) at ~30% = 0.27 s; ~0.3 GB at ~40 GB/s = 0.008 s"
  planner_step: "estimated, scaled from orin-agx by CPU clock"
latency_source: "estimated from FLOPs and bandwidth with NVIDIA's published module figures (CPU figures by cores x clock); nothing measured on the device: docs/profiles.md, Measuring on a Jetson"
budgets:
  first_map_s: 8.0
  tta_update_s: 1.5
  kmeans_s: 3.0
  planner_step_s: 0.05
  peak_rss_mb: 8000
