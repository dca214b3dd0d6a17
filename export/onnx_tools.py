"""ONNX export of the trunk / head of a `ClipVisionTransformer`, plus int8 and fp16 variants.

- Export: torch's TorchScript-based exporter (`dynamo=False`), opset 17, dynamic batch axis.
  It is deterministic and handles `scaled_dot_product_attention` (decomposed into MatMul /
  Softmax), so the graph runs on every onnxruntime execution provider.
- int8: `onnxruntime.quantization.quantize_dynamic` (weights int8, activations quantised at
  run time) - the CPU variant; needs no calibration data.
- fp16: `onnxruntime.transformers.float16.convert_float_to_float16` with float32 inputs and
  outputs kept (`keep_io_types`), so callers never handle half floats - the GPU variant.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import torch
from torch import nn

from onboard.vision.bundle import HEAD_INPUT, HEAD_OUTPUT, TRUNK_INPUT, TRUNK_OUTPUT
from onboard.vision.vit import ClipVisionTransformer

DEFAULT_OPSET = 17


class _Trunk(nn.Module):
    def __init__(self, model: ClipVisionTransformer) -> None:
        super().__init__()
        self.model = model

    def forward(self, pixels: torch.Tensor) -> torch.Tensor:
        return self.model.forward_trunk(pixels)


class _Head(nn.Module):
    def __init__(self, model: ClipVisionTransformer) -> None:
        super().__init__()
        self.model = model

    def forward(self, tokens: torch.Tensor) -> torch.Tensor:
        return self.model.forward_head(tokens)


def _export(module: nn.Module, example: torch.Tensor, path: Path, names: tuple[str, str], opset: int) -> None:
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # TracerWarnings about shape checks evaluated at trace time
        torch.onnx.export(
            module,
            (example,),
            str(path),
            input_names=[names[0]],
            output_names=[names[1]],
            dynamic_axes={names[0]: {0: "batch"}, names[1]: {0: "batch"}},
            opset_version=opset,
            do_constant_folding=True,
            dynamo=False,
        )
    import onnx

    onnx.checker.check_model(str(path))


def export_trunk_and_head(
    model: ClipVisionTransformer, trunk_path: Path, head_path: Path, opset: int = DEFAULT_OPSET
) -> None:
    """Write trunk.onnx (pixels -> tokens) and head.onnx (tokens -> patch_embeddings) in fp32."""
    cfg = model.config
    model = model.eval()
    pixels = torch.zeros(1, cfg.num_channels, cfg.image_size, cfg.image_size)
    with torch.no_grad():
        tokens = model.forward_trunk(pixels)
    _export(_Trunk(model), pixels, trunk_path, (TRUNK_INPUT, TRUNK_OUTPUT), opset)
    _export(_Head(model), tokens, head_path, (HEAD_INPUT, HEAD_OUTPUT), opset)


def quantize_int8(src: Path, dst: Path) -> None:
    """Dynamic int8 quantisation (MatMul/Gemm weights; per-channel for accuracy)."""
    from onnxruntime.quantization import QuantType, quantize_dynamic
    from onnxruntime.quantization.shape_inference import quant_pre_process

    with tempfile.TemporaryDirectory() as tmp:
        prepared = Path(tmp) / "prepared.onnx"
        # Pre-processing (shape inference + graph optimisation) is what the ORT docs recommend
        # before quantising transformers; it lets MatMuls be recognised and fused.
        quant_pre_process(str(src), str(prepared), skip_symbolic_shape=True)
        quantize_dynamic(
            str(prepared),
            str(dst),
            weight_type=QuantType.QInt8,
            per_channel=True,
            op_types_to_quantize=["MatMul", "Gemm"],
        )


def convert_fp16(src: Path, dst: Path) -> None:
    """Float16 weights and compute with float32 graph inputs/outputs."""
    import onnx
    from onnxruntime.transformers.float16 import convert_float_to_float16

    model = convert_float_to_float16(onnx.load(str(src)), keep_io_types=True)
    onnx.save(model, str(dst))
