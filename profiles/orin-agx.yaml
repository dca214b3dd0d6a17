# NVIDIA Jetson AGX Orin (64 GB: 2048-core Ampere GPU, 64 Tensor Cores; 12-core Cortex-A78AE @ 2.2 GHz;
# 275 INT8 TOPS sparse / 137 dense, NVIDIA's published module figures). Schema: docs/profiles.md.
# The trunk runs in onnxruntime-gpu with TensorRT (fp16 engine); the TTA head runs in torch on the
# ARM CPU cores (the runtime's TTA engine is CPU torch), so its figures are CPU estimates.
name: orin-agx
description: "Jetson AGX Orin 64 GB, TensorRT EP fp16 trunk, TTA head on the 12 A78AE cores"
execution_provider: TensorrtExecutionProvider
precision: fp16
threads: 8             # CPU threads for the TTA head (leave cores for MAVLink, detector, OS)
tta:
  period_steps: 20
  deadline_s: 1.0
  scope: mlp             # last block's LN2 + MLP + projection on its cached attention output
  precision: fp32        # the A78AE cores have no bf16 matmul instructions
expected_latency_s:
  first_map: 0.14
  trunk_floor: 0.030
  tta_update: 0.19
  tta_update_head: 0.24
  tta_update_reference: 0.37
  kmeans: 0.97
  planner_step: 0.002
latency_notes:
  first_map: "published: Search-TTA paper (CoRL 2025), CLIP inference 0.14 s on Orin AGX (full ViT-L/14)"
  tta_update_reference: "published: Search-TTA paper, TTA update 0.37 s on Orin AGX (reference full-encoder update, GPU)"
  kmeans: "published: Search-TTA paper, k-means 0.97 s on Orin AGX"
  trunk_floor: "estimated, from FLOPs and bandwidth: ViT-L/14@336 forward 381.9 GFLOP at 30% of ~43 dense fp16 TFLOPS (64 Tensor Cores, 1.3 GHz) = 0.030 s; ~1 GB of fp16 weights + activations at 204.8 GB/s = 0.005 s, so compute-bound"
  tta_update: "estimated, from FLOPs and bandwidth: mlp scope, ~15.6 GFLOP (loss pass on ~100 visited rows 5.3 + new map on 576 rows 10.3) on 8 A78AE threads (8 x 2.2 GHz x 16 fp32 FLOP/cycle = 282 GFLOP/s peak) at ~30% = 0.19 s; ~0.3 GB of weight/gradient traffic at ~60 GB/s = 0.005 s"
  tta_update_head: "estimated: ~30 GFLOP head-scope update on 12 A78AE cores (422 GFLOP/s fp32 peak) at ~30% efficiency"
  planner_step: "estimated: Information Surfing numpy step, ~2x a 2-core x86 VM"
latency_source: "Search-TTA paper timings (Orin AGX) and estimates from FLOPs and bandwidth; measure on the device (docs/profiles.md, Measuring on a Jetson)"
budgets:
  first_map_s: 5.0       # includes TensorRT engine build only if cached; first build takes minutes
  tta_update_s: 1.0
  kmeans_s: 2.0
  planner_step_s: 0.05
  peak_rss_mb: 12000
