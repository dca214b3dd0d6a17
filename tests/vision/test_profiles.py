"""The shipped device profiles (profiles/*.yaml) load through the runtime's loader and say where
every expected latency comes from."""

from __future__ import annotations

import pytest

from onboard.config import BUDGET_KEYS, PROFILES_DIR, ConfigError, load_profile

SHIPPED = ("x86-cpu-2", "x86-cpu-8", "orin-agx", "orin-nx", "orin-nano")


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_profile_loads_with_budgets_and_sourced_latencies(name):
    p = load_profile(name)
    assert p.name == name and p.path == PROFILES_DIR / f"{name}.yaml"
    assert p.tta.scope in ("head", "mlp") and p.tta.period_steps == 20 and p.tta.deadline_s > 0
    assert set(p.budgets) <= set(BUDGET_KEYS) and {"tta_update_s", "first_map_s", "kmeans_s"} <= set(
        p.budgets
    )
    assert p.expected_latency_s and set(p.expected_latency_s) == set(p.latency_notes)
    for key, note in p.latency_notes.items():
        assert note.split(":")[0].split(",")[0] in ("published", "estimated", "measured"), (key, note)
    if name.startswith("orin"):
        assert p.execution_provider == "TensorrtExecutionProvider" and p.precision == "fp16"
    else:
        assert p.execution_provider == "CPUExecutionProvider" and p.precision == "int8"


def test_orin_agx_quotes_the_paper_timings():
    p = load_profile("orin-agx")
    assert p.expected_latency_s["first_map"] == 0.14 and p.expected_latency_s["tta_update_reference"] == 0.37
    assert p.expected_latency_s["kmeans"] == 0.97 and "published" in p.latency_notes["kmeans"]


def test_unknown_budget_and_bad_budget_value_are_one_line_errors(tmp_path):
    bad = tmp_path / "p.yaml"
    bad.write_text("name: x\nbudgets: {tta_update: 1.0}\n")
    with pytest.raises(
        ConfigError, match=r"^p.yaml: budgets.tta_update: unknown budget \(known: first_map_s"
    ):
        load_profile(bad)
    bad.write_text("name: x\nbudgets: {tta_update_s: -1}\n")
    with pytest.raises(ConfigError, match=r"^p.yaml: budgets.tta_update_s: must be > 0.0, got -1$"):
        load_profile(bad)
    bad.write_text("name: x\n")
    assert load_profile(bad).budgets == {} and load_profile(bad).latency_source == ""


def test_a_null_expected_latency_is_an_error_naming_the_key(tmp_path):
    p = tmp_path / "p.yaml"
    p.write_text("name: x\nexpected_latency_s: {first_map: null}\n")
    with pytest.raises(ConfigError, match="expected_latency_s.first_map"):
        load_profile(str(p))
