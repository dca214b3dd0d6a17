"""The published Search-TTA weights and the AVS-Bench target sets, from the Hugging Face hub.

    fetch_models(["sat", "bioclip", "sound"])   # -> hub cache snapshots (config + weights only)
    export_models(snapshots, "bundles")         # -> bundles/sat, bundles/bioclip, bundles/sound
    get_avs_bench("shared/data/avs-bench")      # -> search_val_in.json / search_val_out.json (+ maps)

Host side (`searchtta models get` / `searchtta data get avs-bench`); the flashed runtime never
imports this. Downloads go through huggingface_hub's own cache (`--cache-dir`, else
$HF_HUB_CACHE / ~/.cache/huggingface/hub), so a second run, or a run with HF_HUB_OFFLINE=1 /
--offline, reads the cache only. Nothing is unpickled: the exports read safetensors, or torch
files with weights_only=True.
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from onboard.bench.avs import GT_DIR
from onboard.errors import UserError

DATASET_REPO = "derektan95/avs-bench"
WEIGHTS = (("*.safetensors", "*.safetensors.index.json"), ("*.bin",))  # preferred first
CLAP_BASE_FILES = ("config.json", "preprocessor_config.json")


@dataclass(frozen=True)
class HubModel:
    key: str  # bundle folder and --only name
    repo: str
    what: str
    config: str  # the config file the export reads
    base: str | None = None  # a second repo the export needs (its configs only)


MODELS = {
    m.key: m
    for m in (
        HubModel(
            "sat",
            "derektan95/search-tta-sat",
            "Search-TTA satellite encoder (CLIP ViT-L/14 @ 336)",
            "config.json",
        ),
        HubModel(
            "bioclip",
            "imageomics/bioclip",
            "BioCLIP image + text query encoder (open_clip ViT-B/16)",
            "open_clip_config.json",
        ),
        HubModel(
            "sound",
            "derektan95/search-tta-sound",
            "Search-TTA sound encoder (CLAP HTSAT-fused audio)",
            "config.json",
            base="laion/clap-htsat-fused",
        ),
    )
}


def offline(flag: bool = False) -> bool:
    """--offline, or HF_HUB_OFFLINE set (read now, not when huggingface_hub was imported)."""
    return flag or os.environ.get("HF_HUB_OFFLINE", "").strip().lower() in ("1", "true", "yes", "on")


def snapshot(
    repo: str,
    *,
    patterns: list[str] | None = None,
    repo_type: str = "model",
    revision: str | None = None,
    cache_dir: Path | None = None,
    offline_only: bool = False,
) -> Path:
    """A snapshot folder of `repo` in the hub cache (downloading what is missing unless offline)."""
    try:
        from huggingface_hub import errors as hub_errors
        from huggingface_hub import snapshot_download
    except ImportError:
        raise UserError("the hub download needs huggingface_hub (pip install huggingface_hub)") from None
    where = cache_dir or "the hub cache ($HF_HUB_CACHE or ~/.cache/huggingface/hub)"
    kind = "dataset " if repo_type == "dataset" else ""
    try:
        path = snapshot_download(
            repo,
            repo_type=repo_type,
            revision=revision,
            cache_dir=cache_dir,
            allow_patterns=patterns,
            local_files_only=offline_only,
        )
    except hub_errors.LocalEntryNotFoundError:
        if offline_only:
            raise UserError(
                f"{kind}{repo}{'@' + revision if revision else ''} is not in {where} and downloads "
                "are off (HF_HUB_OFFLINE / --offline): fetch it once online, or point --cache-dir "
                "at a cache that holds it"
            ) from None
        raise UserError(
            f"{kind}{repo}: the hub cannot be reached and it is not in {where}: check the "
            "network (or a proxy / HF_ENDPOINT), or use a cache that holds it"
        ) from None
    except (hub_errors.RepositoryNotFoundError, hub_errors.GatedRepoError) as exc:
        raise UserError(
            f"{kind}{repo}: not found or not accessible on the hub ({type(exc).__name__}); "
            "log in with `hf auth login` if it is gated"
        ) from None
    except hub_errors.RevisionNotFoundError:
        raise UserError(f"{kind}{repo}: no revision {revision!r} on the hub") from None
    except (hub_errors.HfHubHTTPError, OSError) as exc:
        first = next((line for line in str(exc).splitlines() if line.strip()), type(exc).__name__)
        raise UserError(f"{kind}{repo}: download failed: {first[:200]}") from None
    return Path(path)


def fetch_model(
    model: HubModel, *, revision: str | None = None, cache_dir: Path | None = None, offline_only: bool = False
) -> Path:
    """The model's config and weights (safetensors when the repo has them, else .bin)."""
    path = None
    for weights in WEIGHTS:
        path = snapshot(
            model.repo,
            patterns=[model.config, *weights],
            revision=revision,
            cache_dir=cache_dir,
            offline_only=offline_only,
        )
        if any(any(path.glob(p)) for p in weights):
            break
    else:
        raise UserError(f"{model.repo}: no weights (*.safetensors or *.bin) in {path}")
    if not (path / model.config).is_file():
        raise UserError(f"{model.repo}: no {model.config} in {path} (not the expected checkpoint layout)")
    return path


def fetch_models(
    keys: list[str],
    *,
    revision: str | None = None,
    cache_dir: Path | None = None,
    offline_only: bool = False,
    say: Callable[[str], None] = print,
) -> dict[str, Path]:
    """Snapshot folder per model key (and 'sound-base' for the CLAP base model's configs)."""
    out: dict[str, Path] = {}
    for key in keys:
        m = MODELS[key]
        say(f"{m.repo}: {m.what}")
        out[key] = fetch_model(m, revision=revision, cache_dir=cache_dir, offline_only=offline_only)
        if m.base:
            say(f"{m.base}: feature-extractor settings of the base model")
            out[f"{key}-base"] = snapshot(
                m.base, patterns=list(CLAP_BASE_FILES), cache_dir=cache_dir, offline_only=offline_only
            )
    return out


def _ref(path: Path, repo: str) -> str:
    return f"{repo}@{path.name}"  # a snapshot folder is named after its commit


def export_models(
    snapshots: dict[str, Path],
    out_root: Path,
    *,
    overwrite: bool = False,
    int8: bool = True,
    fp16: bool = True,
    vocab: Path | None = None,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Path]:
    """Run `searchtta export satellite / query-bioclip / query-sound` on fetched snapshots."""
    say = progress or (lambda _m: None)
    bundles: dict[str, Path] = {}
    if "sat" in snapshots:
        from export.satellite import export_bundle
        from onboard.vision.checkpoint import load_vit

        src = snapshots["sat"]
        model = load_vit(src)
        result = export_bundle(
            model,
            out_root / "sat",
            split_block=model.config.num_hidden_layers - 1,
            name="search-tta-sat",
            description=f"from {_ref(src, MODELS['sat'].repo)}",
            int8=int8,
            fp16=fp16,
            overwrite=overwrite,
            progress=say,
        )
        bundles["sat"] = result.bundle_dir
    if "bioclip" in snapshots:
        from export.bioclip import export_bioclip

        result = export_bioclip(
            snapshots["bioclip"],
            out_root / "bioclip",
            vocab=vocab,
            name="bioclip",
            overwrite=overwrite,
            progress=say,
        )
        bundles["bioclip"] = result.bundle_dir
    if "sound" in snapshots:
        from export.clap import export_clap

        result = export_clap(
            snapshots["sound"],
            out_root / "sound",
            name="search-tta-sound",
            overwrite=overwrite,
            base=snapshots.get("sound-base"),
            progress=say,
        )
        bundles["sound"] = result.bundle_dir
    return bundles


# AVS-Bench -------------------------------------------------------------------------------------
def _front_matter(readme: Path) -> dict:
    import yaml

    text = readme.read_text(encoding="utf-8")
    if not text.startswith("---"):
        return {}
    try:
        data = yaml.safe_load(text.split("---", 2)[1])
    except yaml.YAMLError:
        raise UserError(f"{readme}: the dataset card's YAML header does not parse") from None
    return data if isinstance(data, dict) else {}


def _split_kind(split: str) -> str | None:
    words = split.lower().replace("-", "_").split("_")
    if "in" in words:
        return "val_in"
    if "out" in words:
        return "val_out"
    return None


def search_splits(card: dict, config: str | None) -> tuple[str, dict[str, list[str]]]:
    """(config name, {val_in: [data file patterns], val_out: [...]}) from the dataset card's configs."""
    configs = [c for c in card.get("configs") or [] if isinstance(c, dict) and c.get("config_name")]
    names = [c["config_name"] for c in configs]
    if config is None:
        search = [n for n in names if n.startswith("search")]
        config = next((n for n in search if "tri" in n), search[0] if search else None)
        if config is None:
            raise UserError(
                f"{DATASET_REPO}: its card lists no search configs (has: {', '.join(names) or 'none'})"
            )
    entry = next((c for c in configs if c["config_name"] == config), None)
    if entry is None:
        raise UserError(f"{DATASET_REPO}: no config {config!r} (has: {', '.join(names) or 'none'})")
    files = entry.get("data_files") or []
    files = [files] if isinstance(files, (str, dict)) else files
    splits: dict[str, list[str]] = {}
    for f in files:
        if isinstance(f, dict) and _split_kind(str(f.get("split", ""))):
            paths = f.get("path")
            splits.setdefault(_split_kind(str(f["split"])), []).extend(
                [paths] if isinstance(paths, str) else paths
            )
    if set(splits) != {"val_in", "val_out"}:
        found = ", ".join(str(f.get("split")) for f in files if isinstance(f, dict)) or "none"
        raise UserError(
            f"{DATASET_REPO} config {config}: need an in-domain and an out-domain split, has {found}"
        )
    return config, splits


def read_records(path: Path) -> list[dict]:
    """Rows of a data file: a JSON list, JSON lines, or Parquet (needs pyarrow)."""
    if path.suffix == ".parquet":
        try:
            import pyarrow.parquet as pq
        except ImportError:
            raise UserError(f"{path.name}: Parquet data needs pyarrow (pip install pyarrow)") from None
        return pq.read_table(path).to_pylist()
    text = path.read_text(encoding="utf-8")
    try:
        data = json.loads(text)
        rows = data if isinstance(data, list) else [data]
    except ValueError:
        try:
            rows = [json.loads(line) for line in text.splitlines() if line.strip()]
        except ValueError as exc:
            raise UserError(f"{path.name}: neither a JSON list nor JSON lines ({exc})") from None
    if not all(isinstance(r, dict) for r in rows):
        raise UserError(f"{path.name}: expected JSON objects, one per episode")
    return rows


def _copy_maps(source: Path, out: Path) -> None:
    """envs_val_starts.json and the ground-truth maps (MSK_*.png) found under `source`. Several
    folders of MSK_*.png (e.g. masks with and without targets): the one named *with_t* (targets)."""
    starts = sorted(source.rglob("envs_val_starts.json"))
    if starts:
        shutil.copyfile(starts[0], out / "envs_val_starts.json")
    folders = sorted({p.parent for p in source.rglob("MSK_*.png")})
    if len(folders) > 1:
        folders = [f for f in folders if "with_t" in f.name] or folders
        if len(folders) > 1:
            raise UserError(
                f"{source}: several folders of MSK_*.png ({', '.join(str(f) for f in folders[:3])}); "
                "give the one with the target squares"
            )
    if folders:
        (out / GT_DIR).mkdir(exist_ok=True)
        for png in sorted(folders[0].glob("MSK_*.png")):
            shutil.copyfile(png, out / GT_DIR / png.name)


def get_avs_bench(
    out: Path,
    *,
    config: str | None = None,
    revision: str | None = None,
    cache_dir: Path | None = None,
    offline_only: bool = False,
    maps: Path | None = None,
    say: Callable[[str], None] = print,
) -> dict:
    """Fetch the search target sets into `out` in the layout onboard.bench.avs reads; the start
    positions and ground-truth maps come along if the dataset holds them, else from `maps`."""
    from onboard.bench.avs import SPLITS, load_starts, load_target_set

    if maps is not None and not maps.is_dir():
        raise UserError(f"--maps {maps}: not a directory")
    say(f"{DATASET_REPO}: dataset card")
    card_dir = snapshot(
        DATASET_REPO,
        repo_type="dataset",
        patterns=["README.md"],
        revision=revision,
        cache_dir=cache_dir,
        offline_only=offline_only,
    )
    if not (card_dir / "README.md").is_file():
        raise UserError(f"{DATASET_REPO}: no README.md (dataset card) in {card_dir}")
    config, splits = search_splits(_front_matter(card_dir / "README.md"), config)
    patterns = [p for ps in splits.values() for p in ps] + ["*envs_val_starts.json", "*MSK_*.png"]
    say(f"{DATASET_REPO}: config {config} ({', '.join(patterns[:-2])})")
    snap = snapshot(
        DATASET_REPO,
        repo_type="dataset",
        patterns=["README.md", *patterns],
        revision=revision,
        cache_dir=cache_dir,
        offline_only=offline_only,
    )
    out.mkdir(parents=True, exist_ok=True)
    written = {}
    for split, split_patterns in splits.items():
        files = sorted({f for p in split_patterns for f in snap.glob(p) if f.is_file()})
        if not files:
            raise UserError(f"{DATASET_REPO}: no files for {split} ({', '.join(split_patterns)}) in {snap}")
        rows = [r for f in files for r in read_records(f)]
        target = out / SPLITS[split]
        target.write_text(json.dumps(rows))
        written[split] = len(load_target_set(out, split))  # validated as the bench reads it
    _copy_maps(snap, out)
    if maps is not None:  # the start positions and GT maps ship with the Search-TTA code release
        _copy_maps(maps, out)
    has_starts = (out / "envs_val_starts.json").is_file()
    if has_starts:
        load_starts(out)  # validated as the bench reads it
    return {
        "dir": out,
        "config": config,
        "snapshot": snap,
        "episodes": written,
        "starts": has_starts,
        "gt_maps": len(list((out / GT_DIR).glob("MSK_*.png"))),
    }
