"""`searchtta models get` and `searchtta data get avs-bench`: the published weights and data."""

from __future__ import annotations

import argparse
from pathlib import Path

from onboard.errors import UserError

MODELS_HELP = """\
Download the published encoders from the Hugging Face hub with huggingface_hub, into its cache,
and export them to model bundles (the same exports as `searchtta export ...`):

  sat      derektan95/search-tta-sat     -> OUT/sat       satellite encoder (CLIP ViT-L/14 @ 336),
                                                          `export satellite` (split at the last block)
  bioclip  imageomics/bioclip            -> OUT/bioclip   ground-image + text queries,
                                                          `export query-bioclip`
  sound    derektan95/search-tta-sound   -> OUT/sound     sound queries (CLAP audio tower),
           + laion/clap-htsat-fused (its feature-extractor settings only), `export query-sound --base`

Only the config and the weights are fetched (safetensors where the repo has them). The cache is
--cache-dir, else $HF_HUB_CACHE (default ~/.cache/huggingface/hub); a later run, or one with
--offline / HF_HUB_OFFLINE=1, reads the cache only. The ViT-L export takes a few minutes and
several GB of memory. Then: `model: {bundle: OUT/sat}` and `query: {text: ..., encoder:
OUT/bioclip}` in a mission (docs/mission.md).
"""

DATA_HELP = """\
Fetch AVS-Bench's search target sets from the Hugging Face hub (dataset derektan95/avs-bench)
into the folder the avs-bench / avs-gt benches read (docs/bench.md, "Data"):

  search_val_in.json, search_val_out.json   the 4,000-episode in- and out-domain validation sets
                                            (the config chosen from the dataset card: --config)
  envs_val_starts.json, gt_maps_with_targets/MSK_*.png
                                            start positions and the 776 ground-truth maps: taken
                                            from the dataset if it holds them, else from --maps DIR
                                            (a folder holding them, e.g. of the Search-TTA code release)

Default OUT: $SEARCHTTA_AVS_BENCH, else ./avs-bench. The benches read --data DIR, else
$SEARCHTTA_AVS_BENCH, else shared/data/avs-bench beside the checkout. Exit 1 (after writing the
target sets) when no start positions were found: every avs suite needs them.
"""


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--cache-dir",
        type=Path,
        default=None,
        help="hub cache (default: $HF_HUB_CACHE or ~/.cache/huggingface/hub)",
    )
    p.add_argument(
        "--revision", default=None, help="a branch, tag or commit of the repository (default: main)"
    )
    p.add_argument("--offline", action="store_true", help="read the hub cache only (also: HF_HUB_OFFLINE=1)")


def register_models(subparsers) -> None:
    from export.hub import MODELS

    parser = subparsers.add_parser(
        "models",
        help="download the published Search-TTA encoders and export bundles",
        description="Published model weights, as bundles.",
    )
    sub = parser.add_subparsers(dest="models_command", metavar="ACTION")
    get = sub.add_parser(
        "get",
        help="download (hub cache) and export to bundles",
        description=MODELS_HELP,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    get.add_argument("--out", type=Path, default=Path("bundles"), help="bundles folder (default: ./bundles)")
    get.add_argument("--only", default=",".join(MODELS), help=f"comma-separated subset of {','.join(MODELS)}")
    get.add_argument("--overwrite", action="store_true", help="replace existing bundles")
    get.add_argument("--download-only", action="store_true", help="fill the hub cache, export nothing")
    get.add_argument("--no-int8", action="store_true", help="satellite bundle: skip the int8 (CPU) variant")
    get.add_argument("--no-fp16", action="store_true", help="satellite bundle: skip the fp16 (GPU) variant")
    get.add_argument("--vocab", type=Path, default=None, help="BioCLIP BPE vocabulary (default: open_clip's)")
    _common(get)
    get.set_defaults(func=run_models_get)
    parser.set_defaults(func=lambda _a: parser.print_help() or 2)


def register_data(subparsers) -> None:
    parser = subparsers.add_parser(
        "data",
        help="download benchmark data (AVS-Bench) into the layout the benches read",
        description="Benchmark data.",
    )
    sub = parser.add_subparsers(dest="data_command", metavar="ACTION")
    get = sub.add_parser(
        "get",
        help="fetch a dataset (avs-bench)",
        description=DATA_HELP,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    get.add_argument("dataset", choices=("avs-bench",), help="the dataset")
    get.add_argument(
        "--out",
        type=Path,
        default=None,
        help="target folder (default: $SEARCHTTA_AVS_BENCH, else ./avs-bench)",
    )
    get.add_argument(
        "--config",
        default=None,
        help="dataset config with the search sets (default: the card's search tri-modal one)",
    )
    get.add_argument(
        "--maps", type=Path, default=None, help="folder with envs_val_starts.json and MSK_*.png GT maps"
    )
    _common(get)
    get.set_defaults(func=run_data_get)
    parser.set_defaults(func=lambda _a: parser.print_help() or 2)


def run_models_get(args) -> int:
    from rich.console import Console

    from export.hub import MODELS, export_models, fetch_models, offline

    keys = [k.strip() for k in args.only.split(",") if k.strip()]
    unknown = [k for k in keys if k not in MODELS]
    if unknown or not keys:
        raise UserError(
            f"--only: unknown model {unknown[0] if unknown else '(none)'}; choose from {', '.join(MODELS)}"
        )
    if args.revision is not None and len(keys) != 1:
        raise UserError("--revision pins one repository: give it with --only MODEL")
    if not args.overwrite and not args.download_only:
        for k in keys:
            if (args.out / k).exists() and any((args.out / k).iterdir()):
                raise UserError(f"{args.out / k}: not empty (use --overwrite to replace the bundle)")
    snapshots = fetch_models(
        keys,
        revision=args.revision,
        cache_dir=args.cache_dir,
        offline_only=offline(args.offline),
        say=lambda m: print(f"hub: {m}", flush=True),
    )
    for key, path in snapshots.items():
        print(f"  {key}: {path}")
    if args.download_only:
        return 0
    with Console().status("exporting") as status:
        bundles = export_models(
            snapshots,
            args.out,
            overwrite=args.overwrite,
            int8=not args.no_int8,
            fp16=not args.no_fp16,
            vocab=args.vocab,
            progress=lambda m: status.update(m),
        )
    for key, path in bundles.items():
        print(f"bundle {key}: {path}")
    return 0


def run_data_get(args) -> int:
    import os

    from export.hub import DATASET_REPO, get_avs_bench, offline

    out = args.out or Path(os.environ.get("SEARCHTTA_AVS_BENCH") or "avs-bench")
    result = get_avs_bench(
        out,
        config=args.config,
        revision=args.revision,
        cache_dir=args.cache_dir,
        offline_only=offline(args.offline),
        maps=args.maps,
        say=lambda m: print(f"hub: {m}"),
    )
    for split, n in result["episodes"].items():
        print(f"{out}/{split}: {n} episodes (config {result['config']})")
    print(
        f"{out}: start positions {'yes' if result['starts'] else 'no'}, ground-truth maps {result['gt_maps']}"
    )
    if not result["starts"]:
        print(
            f"searchtta data: incomplete: {DATASET_REPO} holds no envs_val_starts.json, which every avs suite "
            f"needs; give --maps DIR (a folder holding it and the MSK_*.png maps)"
        )
        return 1
    return 0
