format: search-tta-bundle
format_version: 1
name: synthavs-compact
description: Compact CLIP-style satellite encoder trained on SynthAVS (embedded default).
model:
  architecture: clip_vision_transformer
  vision_config:
    image_size: 336
    patch_size: 14
    hidden_size: 128
    num_hidden_layers: 8
    num_attention_heads: 4
    intermediate_size: 512
    projection_dim: 512
    layer_norm_eps: 1.0e-05
    hidden_act: quick_gelu
    num_channels: 3
    model_type: clip_vision_model
  split_block: 7
  embedding_dim: 512
  logit_scale: 14.285714285714285
preprocessing:
  image_size: 336
  resize: bilinear_antialias
  scale: 0.00392156862745098
  mean:
  - 0.485
  - 0.456
  - 0.406
  std:
  - 0.229
  - 0.224
  - 0.225
grid: 24
token_layout:
  cls_tokens: 1
  patch_tokens: 576
  order: row_major
files:
- path: head.safetensors
  role: head_weights
  sha256: f4d7fc0a8e2c490ea77383c0c65f6489d45d968984e4d94bcdc2b5e6dd44a1a2
  precision: fp32
  bytes: 1057136
- path: trunk.onnx
  role: trunk
  sha256: 1d9f1b5da44b5ec8bfae4cae15aaae77c4ef9cba44c1405736d14137f32469e5
  precision: fp32
  bytes: 6253274
- path: trunk_int8.onnx
  role: trunk
  sha256: bd2fd300d27b1f27765552a7a7df176ea2317950a97bf56b8a761887cc9b91c2
  precision: int8
  bytes: 2187864
- path: head.onnx
  role: head
  sha256: a7b29b0bccefc2256f6087e50479cf0463f8074fcee579a2820e8d444200184e
  precision: fp32
  bytes: 1070622
- path: head_int8.onnx
  role: head
  sha256: 194ec99487005dceaab3ec1eff451ea0cde290905d4dcd60429b687d6c899c85
  precision: int8
  bytes: 295690
- path: queries.safetensors
  role: query_embeddings
  sha256: dd746e7ae325dd1099f968e57be7dd66709c60e2d24b60f5f706b04f71bc5bcb
  precision: fp32
  bytes: 51016
- path: parity.json
  role: parity_report
  sha256: ac6da3b3c0ab083249d9a909ce7065133a6651071ad290dc6da5ea10a703e004
  precision: fp32
  bytes: 1707
parity:
  trunk fp32 + head onnx-fp32:
    min_cosine: 1.0
    score_map_rmse: 5.53e-08
    ok: true
  trunk fp32 + head torch-fp32:
    min_cosine: 1.0
    score_map_rmse: 5.51e-08
    ok: true
  trunk int8 + head onnx-int8:
    min_cosine: 0.997747
    score_map_rmse: 0.00134
    ok: true
  trunk int8 + head torch-fp32:
    min_cosine: 0.997592
    score_map_rmse: 0.00101
    ok: true
extra:
  trained_on: SynthAVS train split, in-domain species only (world seed 20250917)
  objective: patch-level multi-positive contrastive (temperature 0.07) + sigmoid calibration
  tta_lr_scale:
    head: 700.0
    last-k: 700.0
    mlp: 1000.0
    full: 100.0
  full_weights:
    path: full.safetensors
    sha256: eb912641f0cae875df28672f11cfc5197086d05cd0e4d9689bacf4f409b51580
  training:
    settings:
      minutes: 24.0
      seed: 0
      batch_size: 8
      pool_size: 800
      lr: 0.002
      weight_decay: 0.05
      warmup_fraction: 0.03
      workers: 2
      max_steps: null
    config:
      image_size: 336
      patch_size: 14
      hidden_size: 128
      num_hidden_layers: 8
      num_attention_heads: 4
      intermediate_size: 512
      projection_dim: 512
      layer_norm_eps: 1.0e-05
      hidden_act: quick_gelu
      num_channels: 3
      model_type: clip_vision_model
    steps: 1573
    train_seconds: 1440.5
    pool_size: 800
    final_loss_mean_last_20: 7.01839063167572
    pool_seconds: 35.6
