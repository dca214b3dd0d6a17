"""Session options per device profile: trunk threads, head threads, spin-waiting (issue 16)."""

import pytest

from onboard.config import load_profile
from onboard.vision.bundle import load_bundle
from onboard.vision.encoder import SatelliteEncoder


def _opts(session):
    return session.get_session_options()


def test_trunk_and_head_sessions_get_their_own_threads_and_spinning(tiny_bundle_dir):
    enc = SatelliteEncoder(
        load_bundle(tiny_bundle_dir), intra_op_threads=1, trunk_threads=2, allow_spinning=False
    )
    trunk, head = _opts(enc._trunk), _opts(enc._head_session)
    assert trunk.intra_op_num_threads == 2 and head.intra_op_num_threads == 1
    for opts in (trunk, head):
        assert opts.get_session_config_entry("session.intra_op.allow_spinning") == "0"


def test_default_leaves_onnxruntime_spinning_alone(tiny_bundle_dir):
    enc = SatelliteEncoder(load_bundle(tiny_bundle_dir), intra_op_threads=1)
    assert _opts(enc._trunk).intra_op_num_threads == 1
    with pytest.raises(RuntimeError):  # never set: onnxruntime's default applies
        _opts(enc._trunk).get_session_config_entry("session.intra_op.allow_spinning")


def test_from_profile_reads_threads_trunk_threads_and_spin_wait(tiny_bundle_dir, tmp_path):
    prof = tmp_path / "p.yaml"
    prof.write_text("name: p\nprecision: fp32\nthreads: 1\ntrunk_threads: 2\nspin_wait: false\n")
    profile = load_profile(prof)
    assert profile.trunk_intra_op_threads == 2 and profile.spin_wait is False
    enc = SatelliteEncoder.from_profile(load_bundle(tiny_bundle_dir), profile)
    assert _opts(enc._trunk).intra_op_num_threads == 2 and _opts(enc._head_session).intra_op_num_threads == 1
    assert _opts(enc._trunk).get_session_config_entry("session.intra_op.allow_spinning") == "0"
    x86 = load_profile("x86-cpu-2")
    assert (x86.threads, x86.trunk_intra_op_threads, x86.spin_wait) == (1, 2, False)
    assert load_profile("cpu-default").trunk_intra_op_threads == load_profile("cpu-default").threads
