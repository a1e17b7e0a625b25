"""Dynamics checkpoints carry a SHA-256 of their bytes: any changed byte is refused on load,
naming the file, while a file from before checksums still loads (with a warning)."""

import warnings

import numpy as np
import pytest

from puba_env.dynamics.checkpoint import CheckpointError, load_checkpoint
from puba_env.dynamics.inference import default_weights_path


def test_shipped_weights_carry_a_checksum():
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no "carries no checksum" warning
        load_checkpoint(default_weights_path())
    assert default_weights_path().read_bytes()[-76:].startswith(b"puba-sha256:")


def test_every_flipped_byte_is_refused(tmp_path):
    data = bytearray(default_weights_path().read_bytes())
    n = len(data)
    rng = np.random.default_rng(0)
    # Random positions all over the file plus every byte of the head and of the zip's end
    # record and checksum, where a flip could otherwise change how the file is parsed.
    positions = sorted(set(rng.integers(0, n, 300).tolist()) | set(range(64))
                       | set(range(n - 120, n)))
    f = tmp_path / "flipped.pt"
    for pos in positions:
        bad = bytearray(data)
        bad[pos] ^= 1 << int(rng.integers(8))
        f.write_bytes(bad)
        with pytest.raises(CheckpointError, match="flipped.pt"):
            load_checkpoint(f)


def test_truncated_and_extended_files_are_refused(tmp_path):
    data = default_weights_path().read_bytes()
    f = tmp_path / "cut.pt"
    for bad in (data[:-1], data[:len(data) // 2], data + b"\0"):
        f.write_bytes(bad)
        with pytest.raises(CheckpointError, match="corrupt"):
            load_checkpoint(f)


def test_resaved_checkpoint_round_trips(tmp_path, tiny_model):
    from puba_env.dynamics.cli import main
    out = tmp_path / "exported.pt"
    assert main(["export", "--model-path", str(tiny_model), "--out", str(out)]) == 0
    a, b = load_checkpoint(tiny_model), load_checkpoint(out)
    for k, v in a.model.state_dict().items():
        assert (b.model.state_dict()[k] == v).all()


def test_legacy_file_without_checksum_loads_with_warning(tmp_path):
    data = default_weights_path().read_bytes()
    body = data[:-76]
    legacy = body[:-2] + b"\0\0"  # the zip as torch.save wrote it, without the comment
    f = tmp_path / "legacy.pt"
    f.write_bytes(legacy)
    with pytest.warns(UserWarning, match="no checksum"):
        ck = load_checkpoint(f)
    assert ck.config.hidden_size > 0
