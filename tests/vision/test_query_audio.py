"""CLAP sound-query features (numpy) against transformers' ClapFeatureExtractor, and WAV reading."""

from __future__ import annotations

import wave

import numpy as np
import pytest

from onboard.errors import UserError
from onboard.vision.query_audio import MAX_SAMPLES, SAMPLE_RATE, clap_features, mel_filters_htk, read_wav


@pytest.fixture(scope="module")
def hf_extractor():
    transformers = pytest.importorskip("transformers")
    return transformers.ClapFeatureExtractor()


@pytest.mark.parametrize("samples", [1000, 48_000 * 3 + 17, MAX_SAMPLES, MAX_SAMPLES + 100, 48_000 * 23 + 5])
def test_features_match_transformers(hf_extractor, samples):
    wav = (np.random.default_rng(samples).normal(size=samples) * 0.1).astype(np.float32)
    np.random.seed(5)  # transformers' long-clip crops come from the global numpy RNG
    ref = hf_extractor(wav, sampling_rate=SAMPLE_RATE, return_tensors="np")["input_features"]
    ours = clap_features(wav, seed=5)
    assert ours.shape == ref.shape == (1, 4, 1001, 64) and ours.dtype == np.float32
    np.testing.assert_allclose(ours, ref, atol=1e-3)  # dB values around -100..0


def test_short_clip_is_repeat_padded_and_stacked(hf_extractor):
    wav = np.random.default_rng(0).normal(size=30_000)
    f = clap_features(wav)
    assert all(np.array_equal(f[0, 0], f[0, i]) for i in range(1, 4))
    np.testing.assert_allclose(mel_filters_htk(), hf_extractor.mel_filters, atol=1e-12)


def test_long_clip_crops_follow_the_seed():
    wav = np.random.default_rng(1).normal(size=MAX_SAMPLES * 3)
    assert np.array_equal(clap_features(wav, seed=1), clap_features(wav, seed=1))
    assert not np.array_equal(clap_features(wav, seed=1), clap_features(wav, seed=2))


def test_bad_waveforms_are_user_errors():
    with pytest.raises(UserError, match="empty or has NaN"):
        clap_features(np.array([]))
    with pytest.raises(UserError, match="empty or has NaN"):
        clap_features(np.array([0.1, np.nan]))


def _write_wav(path, data: bytes, channels: int, width: int, rate: int = SAMPLE_RATE) -> None:
    with wave.open(str(path), "wb") as w:
        w.setnchannels(channels)
        w.setsampwidth(width)
        w.setframerate(rate)
        w.writeframes(data)


def test_read_wav_decodes_pcm_widths_and_mixes_to_mono(tmp_path):
    x = np.array([0.5, -0.25, 0.0, 0.75])
    stereo16 = np.stack([x, -x], axis=1).reshape(-1)
    _write_wav(tmp_path / "s16.wav", (stereo16 * 32767).astype("<i2").tobytes(), 2, 2)
    mono, rate = read_wav(tmp_path / "s16.wav")
    assert rate == SAMPLE_RATE and np.allclose(mono, 0, atol=1e-4)
    _write_wav(tmp_path / "m8.wav", (x * 127 + 128).astype(np.uint8).tobytes(), 1, 1)
    np.testing.assert_allclose(read_wav(tmp_path / "m8.wav")[0], x, atol=1e-2)
    ints = (x * ((1 << 23) - 1)).astype("<i4")
    _write_wav(
        tmp_path / "m24.wav", b"".join(int(v).to_bytes(4, "little", signed=True)[:3] for v in ints), 1, 3
    )
    np.testing.assert_allclose(read_wav(tmp_path / "m24.wav")[0], x, atol=1e-5)


def test_read_wav_rejects_non_wav_and_empty_files(tmp_path):
    (tmp_path / "x.wav").write_bytes(b"not a wav at all")
    with pytest.raises(UserError, match="not a readable PCM WAV"):
        read_wav(tmp_path / "x.wav")
    _write_wav(tmp_path / "e.wav", b"", 1, 2)
    with pytest.raises(UserError, match="no samples"):
        read_wav(tmp_path / "e.wav")
