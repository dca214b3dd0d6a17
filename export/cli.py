"""`searchtta export`: turn a trained satellite encoder into a verified model bundle."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from onboard.errors import UserError

SATELLITE_HELP = """\
Export a CLIP-style satellite encoder to a model bundle: trunk.onnx + head.onnx (fp32),
head.safetensors (the head weights test-time adaptation starts from), int8 (CPU) and fp16 (GPU)
ONNX variants, parity.json and manifest.yaml (sha256 of every file).

SOURCE formats:
  HF directory   a Hugging Face CLIPVisionModelWithProjection (or CLIPModel: the text tower is
                 ignored) directory: config.json + model.safetensors, or a sharded
                 model.safetensors.index.json, or pytorch_model.bin (read with
                 torch.load(weights_only=True): tensors only, nothing is unpickled).
                 E.g. the published Search-TTA CLIP ViT-L/14 @ 336 checkpoint.
  .safetensors   a file written by onboard.vision.vit.ClipVisionTransformer.save_safetensors
                 (HF key names, config JSON in the file metadata), e.g. the compact model.

The model is split at --split-block K: the trunk (blocks 0..K-1) runs once per tile in ONNX,
the head (blocks K..L-1 + projection) is what TTA adapts. Every variant is checked against the
torch fp32 model (patch-embedding max |diff| and cosine, score-map RMSE); a quantised variant
below its cosine threshold is left out of the bundle, and a failing fp32 export is an error.
"""


def _read_images(folder: Path) -> list:
    import cv2

    if not folder.is_dir():
        raise UserError(f"--parity-images {folder}: not a directory")
    paths = sorted(
        p for p in folder.iterdir() if p.suffix.lower() in (".png", ".jpg", ".jpeg", ".tif", ".tiff")
    )
    if not paths:
        raise UserError(f"--parity-images {folder}: no .png/.jpg/.tif images")
    images = []
    for p in paths:
        bgr = cv2.imread(str(p), cv2.IMREAD_COLOR)
        if bgr is None:
            raise UserError(f"{p}: cannot be decoded as an image")
        images.append(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
    return images


def _read_queries(path: Path) -> dict:
    from onboard.vision.checkpoint import read_safetensors

    tensors, _ = read_safetensors(path)
    if not tensors:
        raise UserError(f"--queries {path}: no tensors")
    return {name: t.float().numpy().reshape(-1) for name, t in tensors.items()}


def run_satellite(args: argparse.Namespace) -> int:
    from rich.console import Console

    from export.parity import parity_table
    from export.satellite import export_bundle
    from onboard.vision.checkpoint import load_vit

    console = Console(stderr=False)
    model = load_vit(args.source)
    split = args.split_block if args.split_block is not None else model.config.num_hidden_layers - 1
    if args.parity_count < 1:
        raise UserError("--parity-count must be at least 1")
    images = _read_images(Path(args.parity_images)) if args.parity_images else None
    queries = _read_queries(Path(args.queries)) if args.queries else None
    with console.status("exporting") as status:
        result = export_bundle(
            model,
            args.out,
            split_block=split,
            name=args.name,
            description=args.description,
            int8=not args.no_int8,
            fp16=not args.no_fp16,
            query_embeddings=queries,
            parity_images=images,
            parity_image_count=args.parity_count,
            opset=args.opset,
            overwrite=args.overwrite,
            progress=lambda msg: status.update(msg),
        )
    console.print(parity_table(result.parity, title=f"Parity vs torch fp32 ({result.bundle_dir})"))
    if result.dropped:
        console.print(f"[yellow]left out (failed parity): {', '.join(result.dropped)}[/yellow]")
    console.print(f"bundle: {result.bundle_dir} ({len(result.manifest.files)} files, split_block {split})")
    if args.json:
        payload = {
            "bundle": str(result.bundle_dir),
            "split_block": split,
            "dropped_precisions": result.dropped,
            "variants": [p.to_dict() for p in result.parity],
        }
        Path(args.json).write_text(json.dumps(payload, indent=2))
    return 0


def run_verify(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.table import Table

    from onboard.vision.bundle import load_bundle

    bundle = load_bundle(args.bundle)
    m = bundle.manifest
    table = Table(title=f"{m.name}: all sha256 verified")
    for col in ("file", "role", "precision", "bytes"):
        table.add_column(col)
    for f in m.files:
        table.add_row(f.path, f.role, f.precision, str(f.bytes if f.bytes is not None else "?"))
    console = Console()
    console.print(table)
    cfg = m.vision_config
    console.print(
        f"{cfg.num_hidden_layers} blocks x {cfg.hidden_size} wide, {cfg.image_size} px / {cfg.patch_size} -> "
        f"{m.grid}x{m.grid} grid, split_block {m.split_block}, {m.embedding_dim}-d, logit scale {m.logit_scale:.4f}"
    )
    if args.json:
        Path(args.json).write_text(json.dumps(m.to_dict(), indent=2))
    return 0


QUERY_SOUND_HELP = """\
Export the CLAP (HTSAT-fused) audio encoder, used for sound queries, to a query bundle:
audio_encoder.onnx (log-mel fusion input (1, 4, 1001, 64) -> embedding), parity.json and
manifest.yaml (sha256 of every file). The runtime computes the log-mel features in numpy
(mono, 48 kHz, 10 s repeat-pad), so transformers is needed only here.

SOURCE formats (read locally, never downloaded; nothing is unpickled):
  HF directory   a Hugging Face ClapModel directory (config.json + model.safetensors, or a
                 pytorch_model.bin read with torch.load(weights_only=True)) with
                 audio_config.enable_fusion true, e.g. laion/clap-htsat-fused;
                 or an audio-only ClapAudioModelWithProjection directory (model_type
                 clap_audio_model), e.g. the Search-TTA sound encoder derektan95/search-tta-sound.
  --base DIR     the base checkpoint (laion/clap-htsat-fused) whose preprocessor_config.json
                 describes the feature extractor: checked against the runtime's log-mel and
                 used as the parity reference (default: transformers' ClapFeatureExtractor).

Parity: numpy features + ONNX against transformers' ClapFeatureExtractor + ClapModel on seeded
waveforms (3.3 s, 10 s, 14.2 s); below cosine 0.9999 the export fails.
"""


def run_query_sound(args: argparse.Namespace) -> int:
    from rich.console import Console

    from export.clap import export_clap

    console = Console()
    with console.status("exporting") as status:
        result = export_clap(
            args.source,
            args.out,
            name=args.name,
            overwrite=args.overwrite,
            base=args.base,
            progress=lambda m: status.update(m),
        )
    for p in result.parity:
        console.print(
            f"{p['seconds']:>5.1f} s clip: cosine {p['cosine']:.7f}, max |diff| {p['max_abs_diff']:.2e}"
        )
    console.print(f"query bundle: {result.bundle_dir}")
    _write_query_parity(args, result)
    return 0


QUERY_BIOCLIP_HELP = """\
Export BioCLIP (open_clip ViT-B/16), used for ground-image and text queries, to one query bundle:
image_encoder.onnx (pixels (1, 3, 224, 224) -> embedding), text_encoder.onnx (token ids (1, 77)
-> embedding), the CLIP BPE vocabulary (bpe_simple_vocab_16e6.txt), parity.json, manifest.yaml.

SOURCE formats (open_clip state-dict keys; open_clip itself is not imported):
  directory      open_clip_config.json + open_clip_model.safetensors or open_clip_pytorch_model.bin
                 (the layout of the published BioCLIP checkpoint); a .bin is read with
                 torch.load(weights_only=True): tensors only, nothing is unpickled.
  weights file   a .safetensors / .bin file; its config is open_clip_config.json beside it,
                 else open_clip's ViT-B-16.

The BPE vocabulary ships inside the open_clip package (bpe_simple_vocab_16e6.txt.gz); it is
found in an installed open_clip without importing it, or give --vocab FILE.
"""


def run_query_bioclip(args: argparse.Namespace) -> int:
    from rich.console import Console

    from export.bioclip import export_bioclip

    console = Console()
    with console.status("exporting") as status:
        result = export_bioclip(
            args.source,
            args.out,
            vocab=args.vocab,
            name=args.name,
            overwrite=args.overwrite,
            progress=lambda m: status.update(m),
        )
    for p in result.parity:
        console.print(f"{p['tower']:>5} {p['input'][:48]:<48} cosine {p['cosine']:.7f}")
    console.print(f"query bundle: {result.bundle_dir}")
    _write_query_parity(args, result)
    return 0


def run_query_embed(args: argparse.Namespace) -> int:
    import numpy as np

    from onboard.vision.query_bundle import load_query_bundle
    from onboard.vision.query_embed import embed_query

    bundle_kind = load_query_bundle(args.bundle).kind
    if bundle_kind == "sound" and args.text:
        raise UserError(f"query bundle {args.bundle} is a sound encoder: give a .wav file, not --text")
    kind = "sound" if bundle_kind == "sound" else ("text" if args.text else "image")
    embedding = embed_query(args.bundle, kind, args.query, seed=args.seed)
    out = Path(args.out)
    np.save(out, embedding)
    print(f"{out}: ({embedding.shape[0]},) L2-normalised {kind} query embedding")
    return 0


def _add_output_args(parser: argparse.ArgumentParser, what: str) -> None:
    """OUT, --name, --overwrite, --json: shared by every sub-command that writes a bundle."""
    parser.add_argument("out", help=f"{what} to create (must be empty unless --overwrite)")
    parser.add_argument(
        "--name", default=None, help="bundle name in the manifest (default: OUT's folder name)"
    )
    parser.add_argument("--overwrite", action="store_true", help="replace the contents of a non-empty OUT")
    parser.add_argument("--json", default=None, metavar="PATH", help="write the parity results as JSON")


def _write_query_parity(args: argparse.Namespace, result) -> None:
    if args.json:
        Path(args.json).write_text(
            json.dumps({"bundle": str(result.bundle_dir), "parity": result.parity}, indent=2)
        )


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "export",
        help="export trained encoders to verified model bundles (ONNX, safetensors, manifest)",
        description="Host-side export of trained encoders into model bundles for the onboard runtime.",
    )
    sub = parser.add_subparsers(dest="export_command", metavar="WHAT")
    sat = sub.add_parser(
        "satellite",
        help="export a CLIP-style satellite encoder (HF directory or .safetensors) to a bundle",
        description=SATELLITE_HELP,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sat.add_argument("source", help="HF model directory or .safetensors file (see SOURCE formats above)")
    _add_output_args(sat, "bundle directory")
    sat.add_argument(
        "--split-block",
        type=int,
        default=None,
        metavar="K",
        help="first block of the adapted head (default: last block, K = layers - 1)",
    )
    sat.add_argument("--description", default="", help="free-text description stored in the manifest")
    sat.add_argument(
        "--no-int8", action="store_true", help="skip the int8 (dynamic quantisation, CPU) variant"
    )
    sat.add_argument("--no-fp16", action="store_true", help="skip the fp16 (GPU) variant")
    sat.add_argument(
        "--queries",
        default=None,
        metavar="FILE",
        help="safetensors file of named query embeddings (each projection_dim) to ship in the bundle; "
        "also used as the parity queries",
    )
    sat.add_argument(
        "--parity-images",
        default=None,
        metavar="DIR",
        help="folder of satellite tiles (.png/.jpg/.tif) for the parity check (default: seeded synthetic images)",
    )
    sat.add_argument(
        "--parity-count", type=int, default=4, help="synthetic parity images if no --parity-images (4)"
    )
    sat.add_argument("--opset", type=int, default=17, help="ONNX opset (default 17)")
    sat.set_defaults(func=run_satellite)

    ver = sub.add_parser(
        "verify",
        help="check a bundle: manifest fields and every file's sha256",
        description="Validate a bundle's manifest.yaml and verify the sha256 and size of every file it lists.",
    )
    ver.add_argument("bundle", help="bundle directory")
    ver.add_argument("--json", default=None, metavar="PATH", help="write the manifest as JSON")
    ver.set_defaults(func=run_verify)

    qs = sub.add_parser(
        "query-sound",
        help="export the CLAP (HTSAT-fused) audio encoder (HF ClapModel / audio-only directory) to a query bundle",
        description=QUERY_SOUND_HELP,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    qs.add_argument("source", help="HF ClapModel or ClapAudioModelWithProjection directory (see above)")
    _add_output_args(qs, "query bundle directory")
    qs.add_argument(
        "--base",
        default=None,
        metavar="DIR",
        help="base CLAP checkpoint with preprocessor_config.json (feature-extractor settings)",
    )
    qs.set_defaults(func=run_query_sound)

    qb = sub.add_parser(
        "query-bioclip",
        help="export BioCLIP (open_clip ViT-B/16 image + text towers, BPE vocab) to a query bundle",
        description=QUERY_BIOCLIP_HELP,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    qb.add_argument("source", help="open_clip directory or weights file (see SOURCE formats above)")
    _add_output_args(qb, "query bundle directory")
    qb.add_argument(
        "--vocab", default=None, metavar="FILE", help="bpe_simple_vocab_16e6.txt(.gz) (default: open_clip's)"
    )
    qb.set_defaults(func=run_query_bioclip)

    qe = sub.add_parser(
        "query-embed",
        help="turn a query (sound .wav, ground image, or --text) into a .npy embedding with a query bundle",
        description="Embed one query with a query bundle. Sound bundle: a PCM WAV at 48 kHz (stereo is "
        "averaged to mono; other rates are refused, resample first). BioCLIP bundle: an image file "
        "(.png/.jpg), or with --text the raw taxonomy string (no prompt template). The output is a "
        "float32 .npy of the bundle's embedding_dim, L2-normalised, usable as a mission's query.embedding.",
    )
    qe.add_argument("bundle", help="query bundle directory (from export query-sound / query-bioclip)")
    qe.add_argument("query", help="the query: a .wav (sound), an image file, or the text with --text")
    qe.add_argument("--text", action="store_true", help="QUERY is a text (taxonomy string), not a file")
    qe.add_argument("--out", required=True, metavar="NPY", help="where to write the embedding (.npy)")
    qe.add_argument(
        "--seed", type=int, default=0, help="seed of the crops of sound clips longer than 10 s (0)"
    )
    qe.set_defaults(func=run_query_embed)

    from export.train_policy import TRAIN_HELP, add_arguments
    from export.train_policy import run as run_train_policy

    tp = sub.add_parser(
        "train-policy",
        help="train the RL attention policy by imitation of the look-ahead planner (DAgger) and export it to ONNX",
        description=TRAIN_HELP,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_arguments(tp)
    tp.set_defaults(func=run_train_policy)

    parser.set_defaults(func=lambda _args: parser.print_help() or 2)
