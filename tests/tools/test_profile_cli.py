"""`searchtta profile` end to end on tiny architectures and a tiny bundle (figures not asserted)."""

from __future__ import annotations

import json

import pytest

from onboard.cli import main
from onboard.tools.profile_cli import _budget_checks

# Width 64: at width 32 the int8 trunk + int8 head fall just under the export's parity gate
# (min cosine 0.9887 < 0.99 with the 2026-12 onnx/onnxruntime/torch exporter stack) and the export
# rightly drops int8, which these tests need; at width 64 the same stack gives 0.995-0.997.
TINY = {
    "image_size": 56,
    "patch_size": 14,
    "hidden_size": 64,
    "num_hidden_layers": 2,
    "num_attention_heads": 2,
    "intermediate_size": 128,
    "projection_dim": 512,
}
FAST = ["--repeats", "1", "--tiles", "1", "--threads", "1", "--steps", "30", "--positives", "2"]


@pytest.fixture(scope="module")
def tiny_config(tmp_path_factory):
    path = tmp_path_factory.mktemp("arch") / "tiny.json"
    path.write_text(json.dumps(TINY))
    return path


def _figures_are_sane(out: dict, scopes=("head", "last-k", "mlp", "full")) -> None:
    for key in ("first_map_s", "reference_update_s", "kmeans_s", "planner_step_s", "peak_rss_mb"):
        assert isinstance(out[key], float) and out[key] > 0, key
    assert set(out["tta_update_s"]) == set(scopes)
    scope = out["profile_tta_scope"] if out["profile_tta_scope"] in scopes else scopes[0]
    assert out["speedup_vs_reference"] == pytest.approx(
        out["reference_update_s"] / out["tta_update_s"][scope]
    )
    by_scope = out["speedup_vs_reference_by_scope"]
    assert set(by_scope) == set(scopes)
    for scope in scopes:
        assert by_scope[scope] == pytest.approx(out["reference_update_s"] / out["tta_update_s"][scope])
    assert set(out["tta_map_regen_s"]) == set(scopes) - {"full"}
    assert out["samples"]["count"] == 31 and out["samples"]["positives"] == 2
    assert out["peak_rss_mb_total"] >= out.get("peak_rss_mb_this_process", out["peak_rss_mb"])
    assert out["budgets"] and all(isinstance(b["pass"], bool) for b in out["budgets"].values())
    assert out["all_pass"] == all(b["pass"] for b in out["budgets"].values())


def test_profile_arch_config_writes_every_figure_and_verdict(tiny_config, tmp_path, capsys):
    out_path = tmp_path / "p.json"
    rc = main(
        [
            "profile",
            "--arch-config",
            str(tiny_config),
            "--profile",
            "x86-cpu-2",
            "--json",
            str(out_path),
            *FAST,
        ]
    )
    assert rc == 0
    out = json.loads(out_path.read_text())
    _figures_are_sane(out)
    assert out["source"]["trunk"].startswith("torch fp32") and out["architecture"]["layers"] == 2
    assert set(out["budgets"]) == {
        "first_map_s",
        "tta_update_s",
        "kmeans_s",
        "planner_step_s",
        "peak_rss_mb",
        "min_speedup_vs_reference",
    }
    assert out["budgets"]["tta_update_s"]["measured"] == out["tta_update_s"][out["profile_tta_scope"]]
    assert "speed-up vs reference" in capsys.readouterr().out


def test_profile_bundle_compares_trunk_precisions(tmp_path):
    from export.satellite import export_bundle
    from onboard.vision.vit import ClipVisionConfig, ClipVisionTransformer, init_weights

    model = init_weights(ClipVisionTransformer(ClipVisionConfig.from_dict(TINY), split_block=1), seed=1)
    export_bundle(model, tmp_path / "b", int8=True, fp16=False, parity_image_count=1)
    out_path = tmp_path / "p.json"
    rc = main(
        ["profile", "--bundle", str(tmp_path / "b"), "--profile", "x86-cpu-2", "--json", str(out_path), *FAST]
    )
    assert rc == 0
    out = json.loads(out_path.read_text())
    _figures_are_sane(out)
    check = out["tta_precision_check"]  # x86-cpu-2: mlp scope with a bf16 map, checked against fp32
    assert check["scope"] == "mlp" and check["precision"] == "bf16" and check["fp32_update_s"] > 0
    assert 0 <= check["planner_map_max_abs_diff"] < 0.05
    assert out["source"]["trunk"] == "onnxruntime CPUExecutionProvider int8"
    assert set(out["trunk_precisions"]) == {"fp32", "int8"} == set(out["first_map_by_precision"])
    assert -1 <= out["int8_patch_cosine_min"] <= 1 and out["int8_trunk_speedup_vs_fp32"] > 0
    assert out["int8_parity_holds"] == (out["int8_patch_cosine_min"] >= 0.999)
    probe = out["runtime_path"]  # the mission's memory, measured in a fresh process
    assert out["peak_rss_mb"] == probe["peak_rss_mb"] >= probe["peak_rss_mb_after_first_map"] > 0
    assert probe["precision"] == "int8" and probe["scope"] == out["profile_tta_scope"]


def test_budget_checks_handle_maxima_minima_and_missing_figures():
    result = {"tta_update_s": {"head": 0.4}, "speedup_vs_reference": 20.0, "kmeans_s": None}
    checks = _budget_checks(
        result, {"tta_update_s": 0.5, "min_speedup_vs_reference": 25, "kmeans_s": 1}, "head"
    )
    assert checks["tta_update_s"]["pass"] is True and checks["tta_update_s"]["measured"] == 0.4
    assert checks["min_speedup_vs_reference"]["pass"] is False
    assert checks["kmeans_s"]["pass"] is None


@pytest.mark.parametrize(
    "argv, message",
    [
        (["profile"], "give exactly one of --bundle DIR, --arch NAME or --arch-config FILE"),
        (
            ["profile", "--arch-config", "/nonexistent.json"],
            "--arch-config /nonexistent.json: cannot read JSON",
        ),
        (["profile", "--arch", "vit-l-14-336", "--profile", "orin-xyz"], "unknown device profile 'orin-xyz'"),
        (["profile", "--arch", "vit-l-14-336", "--scopes", "head,everything"], "--scopes: choose from"),
        (["profile", "--bundle", "/nonexistent"], "/nonexistent"),
    ],
)
def test_bad_input_is_a_one_line_error(argv, message, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and "\n" not in err


def test_profile_help_documents_the_measurements(capsys):
    with pytest.raises(SystemExit):
        main(["profile", "--help"])
    text = capsys.readouterr().out
    assert "reference procedure" in text and "--arch-trunk" in text and "budgets" in text


def test_profile_arch_with_a_temporary_onnx_export(tiny_config, tmp_path):
    out_path = tmp_path / "p.json"
    argv = [
        "profile",
        "--arch-config",
        str(tiny_config),
        "--arch-trunk",
        "onnx",
        "--scopes",
        "head",
        "--profile",
        "x86-cpu-2",
        "--json",
        str(out_path),
        *FAST,
    ]
    assert main(argv) == 0
    out = json.loads(out_path.read_text())
    assert out["source"]["trunk"] == "onnxruntime CPUExecutionProvider int8 (temporary export)"
    assert set(out["tta_update_s"]) == {"head"} and set(out["trunk_precisions"]) == {"fp32", "int8"}
