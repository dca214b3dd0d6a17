import json
from pathlib import Path

import pytest

from export.int8_study import (
    ATTENTION_MATMUL,
    BIAS_ADD,
    WEIGHT_MATMUL,
    breakdown,
    categorise_nodes,
    main,
    parse_size,
)
from onboard.errors import UserError

pytest.importorskip("onnx")


def test_parse_size_defaults_and_explicit():
    s = parse_size("384x8")
    assert (s.width, s.blocks, s.heads, s.mlp) == (384, 8, 6, 1536)
    s = parse_size("128x8x4")
    assert (s.heads, s.mlp) == (4, 512)
    s = parse_size("512X8x8x2048")
    assert (s.width, s.blocks, s.heads, s.mlp) == (512, 8, 8, 2048)


@pytest.mark.parametrize("bad", ["384", "axb", "100x8x3", "128x1", "0x8", "1x2x3x4x5"])
def test_parse_size_rejects_bad_input(bad):
    with pytest.raises(UserError):
        parse_size(bad)


def test_breakdown_shares_and_bound_by_hand():
    kernel_us = {"q": 30.0, "qb": 10.0, "att": 40.0, "sm": 20.0, "fused": 0.0}
    cats = {"q": WEIGHT_MATMUL, "qb": BIAS_ADD, "att": ATTENTION_MATMUL, "sm": "Softmax"}
    out = breakdown(kernel_us, cats, {"fused": "FusedMatMul"})
    assert out["weight_gemm_share"] == pytest.approx(0.4)
    assert out["bound_free_weight_gemms"] == pytest.approx(100 / 60)
    assert out["share"][ATTENTION_MATMUL] == pytest.approx(0.4)
    assert list(out["share"])[0] in (ATTENTION_MATMUL,)  # sorted, largest first
    with pytest.raises(ValueError):
        breakdown({}, {}, {})


def test_categorise_nodes_on_an_exported_trunk(tmp_path: Path):
    import onnx

    from export.onnx_tools import export_trunk_and_head
    from export.train_compact import compact_config
    from onboard.vision.vit import ClipVisionTransformer, init_weights

    model = init_weights(ClipVisionTransformer(compact_config(16, 3, 2)), seed=0)
    export_trunk_and_head(model, tmp_path / "t.onnx", tmp_path / "h.onnx")
    cats = categorise_nodes(onnx.load(str(tmp_path / "t.onnx")))
    values = list(cats.values())
    trunk_blocks = 2  # the head is the last of 3
    assert values.count(WEIGHT_MATMUL) == 6 * trunk_blocks  # q, k, v, out, fc1, fc2
    assert values.count(ATTENTION_MATMUL) == 2 * trunk_blocks  # scores and values
    assert values.count(BIAS_ADD) == 6 * trunk_blocks
    assert values.count("Softmax") == trunk_blocks


def test_main_writes_json_for_a_tiny_size(tmp_path: Path, capsys):
    out = tmp_path / "r.json"
    assert main(["--sizes", "16x3x2", "--repeats", "2", "--json", str(out)]) == 0
    res = json.loads(out.read_text())["results"][0]
    assert res["trunk"].startswith("16x3")
    assert res["fp32_s"] > 0 and res["int8_s"] > 0
    assert 0 < res["weight_gemm_share"] < 1
    assert res["bound_free_weight_gemms"] > 1
    assert res["token_cosine_min"] > 0.9
    assert sum(res["share"].values()) == pytest.approx(1.0)
    assert "int8 vs fp32 trunk" in capsys.readouterr().out


def test_main_bundle_mode_on_the_shipped_compact_model(tmp_path: Path):
    from onboard.runtime.assemble import COMPACT_BUNDLE

    out = tmp_path / "b.json"
    assert main(["--bundle", str(COMPACT_BUNDLE), "--repeats", "1", "--json", str(out)]) == 0
    res = json.loads(out.read_text())["results"][0]
    assert "assets/compact 128x8, trained" in res["trunk"]
    assert res["params_m"] == pytest.approx(1.8, abs=0.1)
    assert res["token_cosine_min"] >= 0.99


def test_main_errors_are_one_line(capsys):
    assert main([]) == 2
    assert main(["--sizes", "12x8x5"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all(line.startswith("int8_study: error:") for line in err)
