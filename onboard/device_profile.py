"""Device profiles (profiles/*.yaml): execution provider, precision, threads, TTA schedule,
expected latencies with their sources and the budgets `searchtta profile` checks."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from onboard.config_yaml import ConfigError, _read_yaml, _Section

PROFILES_DIR = Path(__file__).resolve().parent.parent / "profiles"
DEFAULT_PROFILE = "cpu-default"
# What reference-mode TTA may adapt (onboard/vision/tta.py SCOPES; kept here so loading a profile
# does not import torch; tests/vision/test_tta_mlp.py checks they agree).
TTA_SCOPES = ("head", "last-k", "mlp", "full")
TTA_PRECISIONS = ("fp32", "bf16")  # onboard/vision/tta.py PRECISIONS: matmuls of the new map
EXECUTION_PROVIDERS = ("CPUExecutionProvider", "CUDAExecutionProvider", "TensorrtExecutionProvider")


@dataclass(frozen=True)
class TTAProfile:
    period_steps: int = 20  # reference trigger: every 20 steps, or after a positive
    deadline_s: float = 5.0  # real (wall) seconds an update may take before it is dropped
    scope: str = "head"  # what is adapted: head (last blocks), last-k, mlp (LN2 + MLP + proj), full
    precision: str = "fp32"  # new map's matmuls: fp32, or bf16 (CPUs with AMX / AVX512-BF16)


@dataclass(frozen=True)
class DeviceProfile:
    name: str
    execution_provider: str = "CPUExecutionProvider"
    precision: str = "fp32"
    threads: int = 2
    tta: TTAProfile = field(default_factory=TTAProfile)
    expected_latency_s: dict[str, float] = field(default_factory=dict)
    latency_source: str = ""
    path: Path | None = None
    # Added for `searchtta profile` (docs/profiles.md); optional, so older profiles still load.
    description: str = ""
    latency_notes: dict[str, str] = field(default_factory=dict)  # per-figure source: published/estimated
    budgets: dict[str, float] = field(default_factory=dict)  # BUDGET_KEYS -> limit checked by the profiler
    # onnxruntime session options (issue 16): the trunk runs once per tile, before the search, so it
    # may use more threads than the TTA worker; spin_wait false: idle pool threads sleep at once.
    trunk_threads: int | None = None  # intra-op threads of the trunk session (None: `threads`)
    spin_wait: bool = True  # onnxruntime session.intra_op.allow_spinning (its default: on)

    @property
    def trunk_intra_op_threads(self) -> int:
        return self.threads if self.trunk_threads is None else self.trunk_threads


# Limits `searchtta profile` checks: *_s and *_mb are maxima, min_speedup_vs_reference a minimum.
BUDGET_KEYS = (
    "first_map_s",
    "tta_update_s",
    "kmeans_s",
    "planner_step_s",
    "peak_rss_mb",
    "min_speedup_vs_reference",
)


def load_profile(name_or_path: str | Path) -> DeviceProfile:
    """A profile by name (profiles/<name>.yaml) or by file path."""
    p = Path(name_or_path)
    if p.suffix not in (".yaml", ".yml"):
        p = PROFILES_DIR / f"{name_or_path}.yaml"
        if not p.exists():
            known = ", ".join(sorted(q.stem for q in PROFILES_DIR.glob("*.yaml"))) or "none"
            raise ConfigError(f"unknown device profile {name_or_path!r} (known: {known})")
    s = _Section(_read_yaml(p), p.name)
    t = s.sub("tta")
    tta = TTAProfile(
        period_steps=t.pos_int("period_steps", 20),
        deadline_s=t.num("deadline_s", 5.0, lo=0.0, lo_open=True),
        scope=t.text("scope", "head", choices=TTA_SCOPES),
        precision=t.text("precision", "fp32", choices=TTA_PRECISIONS),
    )
    t.check_unknown()
    lat = s.sub("expected_latency_s")
    latencies = {str(k): lat.num(str(k), lo=0.0, required=True) for k in lat.data}  # null: an error
    profile = DeviceProfile(
        name=s.text("name", required=True),
        execution_provider=s.text("execution_provider", "CPUExecutionProvider", choices=EXECUTION_PROVIDERS),
        precision=s.text("precision", "fp32", choices=("fp32", "fp16", "int8")),
        threads=s.pos_int("threads", 2),
        tta=tta,
        expected_latency_s=latencies,
        latency_source=s.text("latency_source") or "",
        path=p,
        description=s.text("description") or "",
        latency_notes=_latency_notes(s.sub("latency_notes")),
        budgets=_budgets(s.sub("budgets")),
        trunk_threads=s.pos_int("trunk_threads"),
        spin_wait=s.boolean("spin_wait", True),
    )
    s.check_unknown()
    return profile


def _latency_notes(n: _Section) -> dict[str, str]:
    return {str(k): n.text(str(k), required=True) for k in n.data}


def _budgets(b: _Section) -> dict[str, float]:
    for k in b.data:
        if k not in BUDGET_KEYS:
            raise b.error(str(k), f"unknown budget (known: {', '.join(BUDGET_KEYS)})")
    return {str(k): b.num(str(k), required=True, lo=0.0, lo_open=True) for k in b.data}
