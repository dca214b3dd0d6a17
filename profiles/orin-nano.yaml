# NVIDIA Jetson Orin Nano 8 GB (1024-core Ampere GPU, 32 Tensor Cores; 6-core Cortex-A78AE @ 1.5 GHz;
# 40 INT8 TOPS sparse / 20 dense, NVIDIA's published module figures, original power mode).
# Schema: docs/profiles.md. Nothing here is measured on an Orin Nano: the first map and the TTA
# update are estimated from FLOPs and memory bandwidth (latency_notes), k-means and the planner by
# CPU cores x clock (AGX 12 x 2.2 GHz : Nano 6 x 1.5 GHz, i.e. x2.9). 8 GB is shared by CPU and GPU:
# the reference full-encoder update (Adam state for 304 M parameters, ~5 GB) does not fit next to
# the runtime, one reason a partial scope (mlp) is the default.
name: orin-nano
description: "Jetson Orin Nano 8 GB, TensorRT EP fp16 trunk, TTA head on the 6 A78AE cores"
execution_provider: TensorrtExecutionProvider
precision: fp16
threads: 4
tta:
  period_steps: 20
  deadline_s: 3.0
  scope: mlp
  precision: fp32
expected_latency_s:
  first_map: 0.135
  tta_update: 0.54
  tta_update_reference: 1.54
  kmeans: 2.84
  planner_step: 0.004
latency_notes:
  first_map: "estimated, from FLOPs and bandwidth: 381.9 GFLOP at 30% of ~10 dense fp16 TFLOPS (32 Tensor Cores at 625 MHz: AGX's ~43 x 32/64 x 625/1300) = 0.124 s; ~1 GB at 68 GB/s = 0.015 s; plus ~0.01 s preprocessing, head and map"
  tta_update_reference: "estimated, from FLOPs: the reference update is ~1.53 TFLOP (forward 382 + backward 764 + forward 382 GFLOP), which the paper's 0.37 s on Orin AGX puts at ~4.1 TFLOP/s effective; scaled by CUDA cores x clock (1024 x 625 MHz vs AGX 2048 x 1300 MHz, x0.240)"
  kmeans: "estimated, scaled from the paper's Orin AGX k-means 0.97 s by CPU cores x clock x2.9"
  tta_update: "estimated, from FLOPs and bandwidth: mlp scope ~15.6 GFLOP on 4 A78AE threads (4 x 1.5 GHz x 16 = 96 GFLOP/s fp32 peak) at ~30% = 0.54 s; ~0.3 GB at ~30 GB/s = 0.01 s"
  planner_step: "estimated, scaled from orin-agx by CPU clock"
latency_source: "estimated from FLOPs and bandwidth with NVIDIA's published module figures (CPU figures by cores x clock); nothing measured on the device: docs/profiles.md, Measuring on a Jetson"
budgets:
  first_map_s: 15.0
  tta_update_s: 3.0
  kmeans_s: 5.0
  planner_step_s: 0.05
  peak_rss_mb: 5000
