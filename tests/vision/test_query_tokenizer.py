"""The CLIP BPE tokenizer: the algorithm on a small vocabulary, and parity with open_clip's
SimpleTokenizer on the real vocabulary when open_clip (and ftfy) are installed (test extra)."""

from __future__ import annotations

import gzip
import importlib.util
import sys
import types

import numpy as np
import pytest

from onboard.errors import UserError
from onboard.vision.query_tokenizer import ClipTokenizer, bytes_to_unicode, clean

SMALL_MERGES = [("c", "o"), ("co", "r"), ("v", "u"), ("vu", "s</w>"), ("cor", "vus</w>")]


def test_bpe_merges_in_rank_order_and_special_tokens():
    tok = ClipTokenizer(SMALL_MERGES, context_length=8)
    assert len(tok.encoder) == 512 + len(SMALL_MERGES) + 2 and tok.eot == len(tok.encoder) - 1
    assert tok.bpe("corvus") == "corvus</w>" and tok.bpe("vus") == "vus</w>" and tok.bpe("sv") == "s v</w>"
    ids = tok("Corvus  CORVUS")
    assert ids.dtype == np.int64 and ids.shape == (8,)
    assert list(ids[:4]) == [tok.sot, tok.encoder["corvus</w>"], tok.encoder["corvus</w>"], tok.eot]
    assert not ids[4:].any()


def test_truncation_keeps_end_of_text_last():
    tok = ClipTokenizer(SMALL_MERGES, context_length=5)
    ids = tok("corvus " * 10)
    assert len(ids) == 5 and ids[0] == tok.sot and ids[-1] == tok.eot


def test_clean_matches_open_clips_rules_on_clean_text():
    assert clean("  It’s  “Quoted” &amp;amp; ﬁne\tＡＢＣ ") == 'it\'s "quoted" & fine abc'
    assert len(bytes_to_unicode()) == 256 and len(set(bytes_to_unicode().values())) == 256


def test_bad_input_and_bad_vocab_files(tmp_path):
    tok = ClipTokenizer(SMALL_MERGES)
    with pytest.raises(UserError, match="non-empty string"):
        tok("   ")
    (tmp_path / "v.txt").write_text("#version\nnot-a-pair-line-with three parts\n")
    with pytest.raises(UserError, match="not a CLIP BPE merges file"):
        ClipTokenizer.from_vocab(tmp_path / "v.txt")
    (tmp_path / "v.gz").write_bytes(b"\x1f\x8bbroken")
    with pytest.raises(UserError, match="cannot read the BPE vocabulary"):
        ClipTokenizer.from_vocab(tmp_path / "v.gz")
    (tmp_path / "ok.txt.gz").write_bytes(gzip.compress(b"#version\nc o\nco r\n"))
    assert ClipTokenizer.from_vocab(tmp_path / "ok.txt.gz").bpe_ranks == {("c", "o"): 0, ("co", "r"): 1}


def _open_clip_tokenizer():
    """open_clip's SimpleTokenizer without running open_clip/__init__ (which imports torchvision)."""
    pytest.importorskip("ftfy")
    spec = importlib.util.find_spec("open_clip")
    if spec is None:
        pytest.skip("open_clip_torch not installed (test extra: pip install --no-deps open_clip_torch ftfy)")
    shell = "open_clip" not in sys.modules
    if shell:
        pkg = types.ModuleType("open_clip")
        pkg.__path__ = list(spec.submodule_search_locations)
        sys.modules["open_clip"] = pkg
    try:
        from open_clip.tokenizer import SimpleTokenizer, default_bpe

        return SimpleTokenizer(), default_bpe()
    finally:  # the package shell must not stand in for the real open_clip in later tests
        if shell:
            for name in [m for m in sys.modules if m == "open_clip" or m.startswith("open_clip.")]:
                del sys.modules[name]


TEXTS = [
    "Animalia Chordata Aves Passeriformes Corvidae Corvus corax",
    "Plantae Tracheophyta Magnoliopsida Fabales Fabaceae Acacia koa",
    "Animalia Arthropoda Insecta Lepidoptera Nymphalidae Danaus plexippus",
    "a photo of a  RED car!!",
    "It’s “quoted” &amp; escaped &lt;b&gt;",
    "snake_case__name -- 12345",
    "Ünïcödé café naïve",
    "ﬁne ｆｕｌｌｗｉｄｔｈ",
    "don't you'll we've",
    "word " * 100,
    "<start_of_text>hi<end_of_text>",
    "émoji 🐍🦅 tab\tnewline\n end",
]


def test_matches_open_clip_simple_tokenizer():
    ref, vocab = _open_clip_tokenizer()
    ours = ClipTokenizer.from_vocab(vocab)
    assert len(ours.encoder) == 49408
    for text in TEXTS:
        np.testing.assert_array_equal(ours(text), ref(text)[0].numpy(), err_msg=text)
