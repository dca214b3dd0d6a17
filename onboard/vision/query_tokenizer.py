"""The CLIP / OpenCLIP byte-level BPE tokenizer (BioCLIP's text queries), without ftfy or regex.

    tok = ClipTokenizer.from_vocab("bundle/bpe_simple_vocab_16e6.txt")
    ids = tok("Animalia Chordata Aves Passeriformes Corvidae Corvus corax")   # (77,) int64

Same algorithm and vocabulary as open_clip's `SimpleTokenizer` (clean='lower'): text cleaning,
the pre-tokenising pattern, byte-to-unicode mapping, BPE merges, <start_of_text> ... <end_of_text>,
truncation to the context length with the last token forced to <end_of_text>, zero padding.
Differences, on purpose, to avoid two dependencies at run time:
- ftfy.fix_text (mojibake repair) is replaced by NFC normalisation plus the ftfy fixes that touch
  clean text: curly quotes -> straight quotes, Latin ligatures and full-width forms -> ASCII.
- the pattern's \\p{L} / \\p{N} classes use the stdlib `re` equivalents [^\\W\\d_] and \\d; they
  differ only for combining marks and non-decimal numerals (e.g. superscripts), never for the
  Latin taxonomy strings Search-TTA uses (tests compare with open_clip on such strings).
"""

from __future__ import annotations

import gzip
import html
import re
import unicodedata
from pathlib import Path
from typing import cast

import numpy as np

from onboard.errors import UserError

CONTEXT_LENGTH = 77
SOT, EOT = "<start_of_text>", "<end_of_text>"
MERGES = 49152 - 256 - 2  # merges used by CLIP's 49408-token vocabulary
_QUOTES = str.maketrans(
    {
        "\u2018": "'",
        "\u2019": "'",
        "\u201a": "'",
        "\u201b": "'",
        "\u201c": '"',
        "\u201d": '"',
        "\u201e": '"',
        "\u201f": '"',
        "\u2032": "'",
        "\u2033": '"',
    }
)
_LIGATURES = {
    "\ufb00": "ff",
    "\ufb01": "fi",
    "\ufb02": "fl",
    "\ufb03": "ffi",
    "\ufb04": "ffl",
    "\ufb05": "st",
    "\ufb06": "st",
    "\u0132": "IJ",
    "\u0133": "ij",
    "\u01c7": "LJ",
    "\u01c8": "Lj",
    "\u01c9": "lj",
    "\u01ca": "NJ",
    "\u01cb": "Nj",
    "\u01cc": "nj",
}
_PATTERN = re.compile(
    re.escape(SOT) + "|" + re.escape(EOT) + r"|'s|'t|'re|'ve|'m|'ll|'d|[^\W\d_]+|\d|(?:[^\s\w]|_)+",
    re.IGNORECASE,
)


def bytes_to_unicode() -> dict[int, str]:
    """CLIP's reversible byte -> printable unicode character table."""
    bs = (
        list(range(ord("!"), ord("~") + 1))
        + list(range(ord("¡"), ord("¬") + 1))
        + list(range(ord("®"), ord("ÿ") + 1))
    )
    cs = bs[:]
    n = 0
    for b in range(256):
        if b not in bs:
            bs.append(b)
            cs.append(256 + n)
            n += 1
    return dict(zip(bs, (chr(c) for c in cs), strict=True))


def clean(text: str) -> str:
    """open_clip's clean='lower': fix text, unescape HTML twice, collapse whitespace, lower-case."""
    text = unicodedata.normalize("NFC", text).translate(_QUOTES)
    text = "".join(_LIGATURES.get(ch, ch) for ch in text)
    text = "".join(unicodedata.normalize("NFKC", ch) if 0xFF01 <= ord(ch) <= 0xFF5E else ch for ch in text)
    text = html.unescape(html.unescape(text)).strip()
    return " ".join(text.split()).strip().lower()


class ClipTokenizer:
    def __init__(self, merges: list[tuple[str, str]], context_length: int = CONTEXT_LENGTH) -> None:
        self.byte_encoder = bytes_to_unicode()
        vocab = list(self.byte_encoder.values())
        vocab = vocab + [v + "</w>" for v in vocab] + ["".join(m) for m in merges] + [SOT, EOT]
        self.encoder = {tok: i for i, tok in enumerate(vocab)}
        self.bpe_ranks = {m: i for i, m in enumerate(merges)}
        self.cache = {SOT: SOT, EOT: EOT}
        self.sot, self.eot = self.encoder[SOT], self.encoder[EOT]
        self.context_length = context_length

    @classmethod
    def from_vocab(cls, path: str | Path, context_length: int = CONTEXT_LENGTH) -> ClipTokenizer:
        """From bpe_simple_vocab_16e6.txt (plain) or .txt.gz (as shipped inside open_clip)."""
        path = Path(path)
        try:
            raw = path.read_bytes()
            text = (gzip.decompress(raw) if raw[:2] == b"\x1f\x8b" else raw).decode("utf-8")
        except (OSError, EOFError, UnicodeDecodeError, gzip.BadGzipFile) as exc:
            raise UserError(f"{path}: cannot read the BPE vocabulary ({exc})") from None
        lines = text.split("\n")[1 : MERGES + 1]  # a header line, then merges (CLIP uses the first MERGES)
        merges = [tuple(line.split()) for line in lines if line.strip()]
        if not merges or any(len(m) != 2 for m in merges):
            raise UserError(
                f"{path}: not a CLIP BPE merges file (need 'a b' merge lines after a header line)"
            )
        return cls(cast("list[tuple[str, str]]", merges), context_length)  # pairs: checked just above

    def bpe(self, token: str) -> str:
        if token in self.cache:
            return self.cache[token]
        word = tuple(token[:-1]) + (token[-1] + "</w>",)
        while len(word) > 1:
            pairs = set(zip(word, word[1:], strict=False))
            bigram = min(pairs, key=lambda p: self.bpe_ranks.get(p, float("inf")))
            if bigram not in self.bpe_ranks:
                break
            first, second = bigram
            merged, i = [], 0
            while i < len(word):
                if i < len(word) - 1 and word[i] == first and word[i + 1] == second:
                    merged.append(first + second)
                    i += 2
                else:
                    merged.append(word[i])
                    i += 1
            word = tuple(merged)
        out = " ".join(word)
        self.cache[token] = out
        return out

    def encode(self, text: str) -> list[int]:
        ids: list[int] = []
        for token in _PATTERN.findall(clean(text)):
            token = "".join(self.byte_encoder[b] for b in token.encode("utf-8"))
            ids.extend(self.encoder[t] for t in self.bpe(token).split(" "))
        return ids

    def __call__(self, text: str) -> np.ndarray:
        """(context_length,) int64: <start_of_text> ids <end_of_text>, truncated, zero-padded."""
        if not isinstance(text, str) or not text.strip():
            raise UserError("text query must be a non-empty string")
        ids = [self.sot, *self.encode(text), self.eot]
        if len(ids) > self.context_length:
            ids = ids[: self.context_length]
            ids[-1] = self.eot
        out = np.zeros(self.context_length, dtype=np.int64)
        out[: len(ids)] = ids
        return out
