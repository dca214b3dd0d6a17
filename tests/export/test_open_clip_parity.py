"""BioCLIP export against open_clip's own ViT-B-16 (random weights): loader and exported bundle.

(Tokenizer parity with open_clip: tests/vision/test_query_tokenizer.py.)

open_clip is a test/export extra installed without its dependencies
(`pip install --no-deps open_clip_torch ftfy`): its required torchvision cannot be installed
beside this project's torch. open_clip imports torchvision at import time only for image
transforms and FrozenBatchNorm2d, neither of which a ViT-B-16 forward touches, so when
torchvision is absent the fixture puts a stub in `sys.modules` for the import (any use of it
raises) and removes it again before the tests run.
"""

from __future__ import annotations

import importlib.machinery
import importlib.util
import json
import sys
import types

import numpy as np
import pytest
import torch

from export.bioclip import export_bioclip
from export.bioclip_model import load_open_clip
from onboard.vision.query_bundle import load_query_bundle
from onboard.vision.query_clip import TextQueryEncoder

TORCHVISION_MODULES = (
    "torchvision",
    "torchvision.transforms",
    "torchvision.transforms.functional",
    "torchvision.ops",
    "torchvision.ops.misc",
)
TEXTS = ("Animalia Chordata Aves Passeriformes Corvidae Corvus corax", "a photo of a Kingfisher, river bank!")


class _AnyAttr(type):
    def __getattr__(cls, name):
        if name.startswith("__"):
            raise AttributeError(name)
        return f"{cls.__name__}.{name}"


class _StubModule(types.ModuleType):
    def __getattr__(self, name):
        if name.startswith("__"):
            raise AttributeError(name)

        def _refuse(*_args, **_kwargs):
            raise RuntimeError(f"torchvision stub: {self.__name__}.{name} was used")

        cls = _AnyAttr(name, (), {"__init__": _refuse})
        setattr(self, name, cls)
        return cls


def _import_open_clip():
    if importlib.util.find_spec("open_clip") is None:
        pytest.skip("open_clip_torch not installed (test extra: pip install --no-deps open_clip_torch ftfy)")
    if importlib.util.find_spec("torchvision") is not None:
        import open_clip

        return open_clip
    before = set(sys.modules)
    for name in TORCHVISION_MODULES:
        stub = _StubModule(name)
        stub.__spec__ = importlib.machinery.ModuleSpec(name, None)
        sys.modules[name] = stub
    for name in TORCHVISION_MODULES[1:]:
        parent, _, child = name.rpartition(".")
        setattr(sys.modules[parent], child, sys.modules[name])
    try:
        import open_clip
    finally:
        for name in set(sys.modules) - before:  # the stub and open_clip leave no trace
            if name.split(".")[0] in ("torchvision", "open_clip"):
                del sys.modules[name]
    return open_clip


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """open_clip's ViT-B-16 with random weights, saved in the published BioCLIP layout."""
    open_clip = _import_open_clip()
    torch.manual_seed(0)
    model = open_clip.create_model("ViT-B-16", pretrained=None).eval()
    tokenizer = open_clip.get_tokenizer("ViT-B-16")
    root = tmp_path_factory.mktemp("open_clip")
    src = root / "bioclip"
    src.mkdir()
    (src / "open_clip_config.json").write_text(
        json.dumps({"model_cfg": open_clip.get_model_config("ViT-B-16"), "preprocess_cfg": {}})
    )
    from safetensors.torch import save_file

    save_file(
        {k: v.contiguous() for k, v in model.state_dict().items()}, str(src / "open_clip_model.safetensors")
    )
    vocab = open_clip.tokenizer.default_bpe()
    return model, tokenizer, src, vocab, root


def _cos_rows(a: torch.Tensor, b: torch.Tensor) -> np.ndarray:
    return torch.nn.functional.cosine_similarity(a.double(), b.double(), dim=-1).numpy()


def test_loader_matches_open_clip_image_and_text_towers(reference):
    model, tokenizer, src, _, _ = reference
    ours = load_open_clip(src)
    pixels = torch.randn(2, 3, 224, 224, generator=torch.Generator().manual_seed(1))
    tokens = tokenizer(list(TEXTS))
    with torch.no_grad():
        ref_img, ref_txt = model.encode_image(pixels), model.encode_text(tokens)
        img, txt = ours.encode_image(pixels), ours.encode_text(tokens)
    assert img.shape == ref_img.shape == (2, 512)
    assert _cos_rows(img, ref_img).min() > 0.99999 and _cos_rows(txt, ref_txt).min() > 0.99999
    torch.testing.assert_close(img, ref_img, atol=1e-4, rtol=1e-4)
    torch.testing.assert_close(txt, ref_txt, atol=1e-4, rtol=1e-4)


def test_exported_text_bundle_matches_open_clip_end_to_end(reference):
    model, tokenizer, src, vocab, root = reference
    result = export_bioclip(src, root / "bundle", vocab=vocab)
    assert min(p["cosine"] for p in result.parity) > 0.9999
    encoder = TextQueryEncoder(load_query_bundle(result.bundle_dir))
    for text in TEXTS:
        with torch.no_grad():
            ref = torch.nn.functional.normalize(model.encode_text(tokenizer([text])), dim=-1)[0].numpy()
        got = encoder.embed(text)
        assert float(got @ ref) > 0.9999
