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
    num_hidden_layers: 4
    num_attention_heads: 4
    intermediate_size: 512
    projection_dim: 512
    layer_norm_eps: 1.0e-05
    hidden_act: quick_gelu
    num_channels: 3
    model_type: clip_vision_model
  split_block: 3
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
  sha256: d6693ae149c649825586e76ccec038dbd0fc70a2486371d35ec27538a09dddb4
  precision: fp32
  bytes: 1057136
- path: trunk.onnx
  role: trunk
  sha256: c4f81d91cffed94aacca82440967b03b386d9973a0a7c6aedb97e24f75d76aa8
  precision: fp32
  bytes: 3024144
- path: trunk_int8.onnx
  role: trunk
  sha256: 910acefa1257aab0c4964ea38479eab7c6a5b1c5d41f7ac98e20a5dc804cad55
  precision: int8
  bytes: 1281934
- path: head.onnx
  role: head
  sha256: 1fcb00ae63f2351122a56a08ada325409f94551b6bc1593531e49693bd5ca91c
  precision: fp32
  bytes: 1070618
- path: head_int8.onnx
  role: head
  sha256: 9056383205f92facd5568f6264fdf8c49f99b9fa2b3ffd55c04810b248fcd9b4
  precision: int8
  bytes: 295750
- path: queries.safetensors
  role: query_embeddings
  sha256: 1f7fc441177eb08ec0166904fc18ed73413d8fd2e861273c3c3e0172d356661e
  precision: fp32
  bytes: 51016
- path: parity.json
  role: parity_report
  sha256: a26c27ce4edbb4d135cc7a804c6cf9f581dbbef8c4c55f878ee718ffb26c579f
  precision: fp32
  bytes: 1709
parity:
  trunk fp32 + head onnx-fp32:
    min_cosine: 1.0
    score_map_rmse: 4.73e-08
    ok: true
  trunk fp32 + head torch-fp32:
    min_cosine: 1.0
    score_map_rmse: 4.6e-08
    ok: true
  trunk int8 + head onnx-int8:
    min_cosine: 0.999479
    score_map_rmse: 0.00148
    ok: true
  trunk int8 + head torch-fp32:
    min_cosine: 0.999548
    score_map_rmse: 0.000749
    ok: true
extra:
  trained_on: SynthAVS train split, in-domain species only (world seed 20250917)
  objective: patch-level multi-positive contrastive (temperature 0.07) + sigmoid calibration
  full_weights:
    path: full.safetensors
    sha256: 4bb596f1d894b011de9f5fb069acdd4e3ed356dc661cf1f812bd6401b097b344
  training:
    settings:
      minutes: 18.0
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
      num_hidden_layers: 4
      num_attention_heads: 4
      intermediate_size: 512
      projection_dim: 512
      layer_norm_eps: 1.0e-05
      hidden_act: quick_gelu
      num_channels: 3
      model_type: clip_vision_model
    steps: 812
    train_seconds: 1081.5
    pool_size: 800
    final_loss_mean_last_20: 7.092164301872254
    pool_seconds: 51.5
