"""Sound queries: CLAP (HTSAT-fused) log-mel features in numpy and the exported ONNX audio tower.

    encoder = SoundQueryEncoder(load_query_bundle("bundles/clap"))
    embedding = encoder.embed_file("call.wav")           # (512,) L2-normalised

Features reproduce transformers' `ClapFeatureExtractor` (defaults of the published HTSAT-fused
checkpoints; reference section 2: mono, 48 kHz, 10 s repeat-pad) without transformers at run time:
- <= 10 s: the clip is tiled whole (repeat-pad) and zero-padded to 480 000 samples; one log-mel
  (Hann 1024, hop 480, centred reflect padding, power 2, 64 HTK mel bands 0-14 kHz, no norm,
  10*log10 with floor 1e-10) stacked four times for the fusion input.
- > 10 s: the log-mel of the whole clip; the fusion input is the whole mel shrunk to 1001 frames
  (bilinear) plus three crops from the front/middle/back thirds. transformers picks the crops with
  the global numpy RNG; here they come from a seeded RNG (same draws as np.random.seed(seed)).
- `is_longer`: transformers marks the only clip of a batch of one as longer even when it is not
  (its "randomly select one" rule), so a single query always takes the fusion branch; the ONNX
  audio tower is exported with `is_longer` fixed to True for that reason.
"""

from __future__ import annotations

import wave
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from onboard.errors import UserError

if TYPE_CHECKING:
    from onboard.vision.query_bundle import QueryBundle

SAMPLE_RATE = 48_000
MAX_SECONDS = 10
N_FFT, HOP, N_MELS, F_MIN, F_MAX = 1024, 480, 64, 0.0, 14_000.0
MAX_SAMPLES = MAX_SECONDS * SAMPLE_RATE
CHUNK_FRAMES = MAX_SAMPLES // HOP + 1  # 1001
AUDIO_INPUT, AUDIO_OUTPUT = "input_features", "audio_embeds"


def _hz_to_mel_htk(f: npt.ArrayLike) -> np.ndarray:
    return 2595.0 * np.log10(1.0 + np.asarray(f, dtype=np.float64) / 700.0)


def _mel_to_hz_htk(m: npt.ArrayLike) -> np.ndarray:
    return 700.0 * (10.0 ** (np.asarray(m, dtype=np.float64) / 2595.0) - 1.0)


def mel_filters_htk(
    n_freqs: int = N_FFT // 2 + 1,
    n_mels: int = N_MELS,
    sr: int = SAMPLE_RATE,
    f_min: float = F_MIN,
    f_max: float = F_MAX,
) -> np.ndarray:
    """(n_freqs, n_mels) triangular HTK-scale filters without area norm (torchaudio's defaults)."""
    mels = np.linspace(_hz_to_mel_htk(f_min), _hz_to_mel_htk(f_max), n_mels + 2)
    edges = _mel_to_hz_htk(mels)
    fft_freqs = np.linspace(0, sr // 2, n_freqs)
    diff = np.diff(edges)
    slopes = edges[None, :] - fft_freqs[:, None]
    down = -slopes[:, :-2] / diff[:-1]
    up = slopes[:, 2:] / diff[1:]
    return np.asarray(np.maximum(0.0, np.minimum(down, up)))


_FILTERS = mel_filters_htk()
_WINDOW = np.hanning(N_FFT + 1)[:-1]  # periodic Hann


def log_mel(waveform: np.ndarray) -> np.ndarray:
    """(frames, 64) dB log-mel of a mono float waveform (centred frames, reflect padding)."""
    x = np.pad(np.asarray(waveform, dtype=np.float64), N_FFT // 2, mode="reflect")
    frames = 1 + (len(x) - N_FFT) // HOP
    idx = np.arange(N_FFT)[None, :] + HOP * np.arange(frames)[:, None]
    power = np.abs(np.fft.rfft(x[idx] * _WINDOW, n=N_FFT, axis=1)) ** 2  # (frames, 513)
    mel = np.maximum(1e-10, power @ _FILTERS)
    db: np.ndarray = 10.0 * np.log10(mel)  # numpy's ufuncs return Any
    return db


def _shrink(mel: np.ndarray, frames: int) -> np.ndarray:
    """Bilinear resize along time to `frames` rows (align_corners=False, as torch interpolate)."""
    n = mel.shape[0]
    scale = np.float32(n) / np.float32(frames)  # float32 source positions, as torch computes them
    pos = np.clip((np.arange(frames, dtype=np.float32) + np.float32(0.5)) * scale - np.float32(0.5), 0, n - 1)
    pos = pos.astype(np.float64)
    lo = np.floor(pos).astype(np.int64)
    hi = np.minimum(lo + 1, n - 1)
    w = (pos - lo)[:, None]
    shrunk: np.ndarray = mel[lo] * (1 - w) + mel[hi] * w
    return shrunk


def clap_features(waveform: np.ndarray, seed: int = 0) -> np.ndarray:
    """(1, 4, 1001, 64) float32 fusion input for a mono 48 kHz waveform (see the module docstring)."""
    wav = np.asarray(waveform, dtype=np.float64).reshape(-1)
    if wav.size == 0 or not np.all(np.isfinite(wav)):
        raise UserError("sound query: the waveform is empty or has NaN/inf samples")
    if wav.size > MAX_SAMPLES:
        mel = log_mel(wav)
        if mel.shape[0] == CHUNK_FRAMES:
            fused = np.stack([mel] * 4)
        else:
            ranges = np.array_split(np.arange(mel.shape[0] - CHUNK_FRAMES + 1), 3)
            ranges = [r if len(r) else np.array([0]) for r in ranges]
            rng = np.random.RandomState(seed)
            starts = [int(rng.choice(r)) for r in ranges]
            crops = [mel[s : s + CHUNK_FRAMES] for s in starts]
            fused = np.stack([_shrink(mel, CHUNK_FRAMES), *crops])
    else:
        if wav.size < MAX_SAMPLES:
            wav = np.tile(wav, MAX_SAMPLES // wav.size)  # repeat-pad: whole repeats, then zeros
            wav = np.pad(wav, (0, MAX_SAMPLES - wav.size))
        fused = np.stack([log_mel(wav)] * 4)
    return fused[None].astype(np.float32)


def read_wav(path: str | Path) -> tuple[np.ndarray, int]:
    """(mono float waveform in [-1, 1], sample rate) from a PCM WAV file (8/16/24/32-bit)."""
    try:
        with wave.open(str(path), "rb") as w:
            channels, width, rate, n = w.getnchannels(), w.getsampwidth(), w.getframerate(), w.getnframes()
            raw = w.readframes(n)
    except (OSError, EOFError, wave.Error) as exc:
        raise UserError(f"{path}: not a readable PCM WAV file ({exc})") from None
    data: np.ndarray
    if width == 3:
        b = np.frombuffer(raw, np.uint8).reshape(-1, 3)
        data = (
            b[:, 0].astype(np.int32)
            | b[:, 1].astype(np.int32) << 8
            | b[:, 2].astype(np.int8).astype(np.int32) << 16
        )
        data = data / float(1 << 23)
    elif width in (1, 2, 4):
        dtype = {1: np.uint8, 2: np.int16, 4: np.int32}[width]
        data = np.frombuffer(raw, dtype).astype(np.float64)
        data = (data - 128) / 128.0 if width == 1 else data / float(1 << (8 * width - 1))
    else:
        raise UserError(f"{path}: unsupported WAV sample width {width} bytes")
    if data.size == 0:
        raise UserError(f"{path}: the WAV file has no samples")
    return data.reshape(-1, channels).mean(axis=1), rate


class SoundQueryEncoder:
    """A CLAP audio tower ONNX session: waveform -> 512-d L2-normalised query embedding."""

    def __init__(
        self,
        bundle: QueryBundle,
        providers: Sequence[str] = ("CPUExecutionProvider",),
        threads: int | None = None,
    ) -> None:
        from onboard.vision.encoder import open_session

        if bundle.kind != "sound":
            raise UserError(f"query bundle {bundle.root} is a {bundle.kind} encoder, not a sound encoder")
        self.bundle = bundle
        self.session = open_session(bundle.path("audio_encoder"), providers, threads)
        self.embedding_dim = bundle.embedding_dim

    def embed(self, waveform: np.ndarray, sample_rate: int, seed: int = 0) -> np.ndarray:
        if sample_rate != SAMPLE_RATE:
            raise UserError(
                f"sound query: sample rate {sample_rate} Hz, CLAP needs {SAMPLE_RATE} Hz "
                "(resample first, e.g. `sox in.wav -r 48000 out.wav`)"
            )
        out = self.session.run([AUDIO_OUTPUT], {AUDIO_INPUT: clap_features(waveform, seed)})[0][0]
        return _unit(out, self.embedding_dim)

    def embed_file(self, path: str | Path, seed: int = 0) -> np.ndarray:
        return self.embed(*read_wav(path), seed=seed)


def _unit(vec: np.ndarray, dim: int) -> np.ndarray:
    vec = np.asarray(vec, dtype=np.float64).reshape(-1)
    if vec.shape != (dim,) or not np.all(np.isfinite(vec)) or not np.linalg.norm(vec) > 0:
        raise UserError(f"query encoder produced a bad embedding (shape {vec.shape}, expected ({dim},))")
    unit: np.ndarray = (vec / np.linalg.norm(vec)).astype(np.float32)
    return unit
