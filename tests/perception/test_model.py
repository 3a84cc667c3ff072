"""BayesianSegNet structure, the prefix/suffix split, dropout masks, and checkpoints."""

from __future__ import annotations

import pathlib
import pickle

import numpy as np
import pytest
import torch

from riskflow.perception import (
    BayesianSegNet,
    CheckpointError,
    Features,
    load_checkpoint,
    sample_generators,
    save_checkpoint,
)

torch.set_num_threads(1)
CLASSES = [
    {"name": "road", "color": [128, 64, 128]},
    {"name": "tree", "color": [0, 160, 0]},
    {"name": "car", "color": [64, 64, 192]},
]


def small_model(seed: int = 0, **kw) -> BayesianSegNet:
    torch.manual_seed(seed)
    m = BayesianSegNet(3, **{"width": 8, "depth": 3, **kw})
    with torch.no_grad():  # non-trivial batch-norm statistics, so folding them is really tested
        for mod in m.modules():
            if isinstance(mod, torch.nn.BatchNorm2d):
                mod.running_mean.uniform_(-0.5, 0.5)
                mod.running_var.uniform_(0.5, 2.0)
                mod.weight.uniform_(0.5, 1.5)
                mod.bias.uniform_(-0.2, 0.2)
    return m.eval()


def pixels(h: int, w: int, seed: int = 0) -> torch.Tensor:
    return torch.from_numpy(np.random.default_rng(seed).integers(0, 256, (1, 3, h, w)).astype(np.float32))


def test_arch_round_trip_and_default_dropout_blocks():
    m = BayesianSegNet(5, width=16, depth=4)
    assert m.arch["dropout_blocks"] == ["enc3", "enc4", "dec4", "dec3"]  # Kendall's Bayesian SegNet-Basic
    again = BayesianSegNet(**m.arch)
    assert again.arch == m.arch
    assert [k for k in again.state_dict()] == [k for k in m.state_dict()]
    assert m(pixels(32, 48)).shape == (1, 5, 32, 48)
    with pytest.raises(ValueError, match="enc9"):
        BayesianSegNet(5, dropout_blocks=["enc9"])
    with pytest.raises(ValueError, match="multiple of 16"):
        m(pixels(30, 32))


def test_prefix_suffix_equals_forward_and_fused_model_matches():
    m = small_model()
    x = pixels(32, 40)
    with torch.no_grad():
        full = m(x)
        split = m.suffix(m.prefix(x))
        shared = m.suffix(m.prefix(x).shared())  # unpooling by bit masks instead of indices
        fused = m.fused()(x)
    assert torch.equal(full, split)
    assert torch.equal(full, shared)
    torch.testing.assert_close(fused, full, rtol=1e-4, atol=1e-4)


def test_dropout_only_in_mc_mode_and_batch_norm_stays_eval():
    m = small_model()
    x = pixels(16, 16)
    with torch.no_grad():
        a, b = m(x), m(x)
        assert torch.equal(a, b)  # eval: dropout off
        s1 = m(x, sample_generators(1, 3))
        s2 = m(x, sample_generators(1, 3))
        s3 = m(x, sample_generators(2, 3))
    assert torch.equal(s1, s2)
    assert not torch.equal(s1[0], s1[1])
    assert not torch.equal(s1, s3)
    assert not m.training and all(not mod.training for mod in m.modules())
    # batched samples equal one pass per sample with the same generators: masks do not depend on the batch
    with torch.no_grad():
        single = torch.cat([m(x, [g]) for g in sample_generators(1, 3)])
    torch.testing.assert_close(single, s1, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("window", [((5, 27), (7, 39)), ((0, 32), (0, 40)), ((31, 32), (0, 1))])
def test_suffix_over_a_window_equals_the_full_suffix_cropped(window):
    m = small_model()
    x = pixels(32, 40)
    (r0, r1), (c0, c1) = window
    with torch.no_grad():
        for net in (m, m.fused()):
            full = net.suffix(net.prefix(x), sample_generators(7, 3))[..., r0:r1, c0:c1]
            part = net.suffix(net.prefix(x), sample_generators(7, 3), window=window)
            assert torch.equal(part, full)  # same masks, same values, only less of the decoder computed
        torch.testing.assert_close(m.suffix(m.prefix(x), window=window), m(x)[..., r0:r1, c0:c1])


def test_mask_keep_rate_and_scale():
    m = BayesianSegNet(3, width=8, depth=2, dropout=0.25, dropout_blocks=["enc1"])
    h = torch.ones(1, 8, 64, 64)
    out = m._dropout(0, Features(h, []), sample_generators(0, 2)).h
    kept = out > 0
    assert abs(kept.float().mean().item() - 0.75) < 0.01
    torch.testing.assert_close(out[kept], torch.full_like(out[kept], 1 / 0.75))


def test_checkpoint_round_trip(tmp_path):
    m = small_model()
    meta = {"classes": CLASSES, "metrics": {"miou": 0.5, "history": [1.0, float("nan")]}, "training": {"lr": 1e-3}}
    path = tmp_path / "sub" / "model.pt"
    save_checkpoint(path, m, meta)
    assert [p.name for p in path.parent.iterdir()] == ["model.pt"]  # no temporary left behind
    loaded, got = load_checkpoint(path, classes=["road", "tree", "car"])
    assert got["classes"] == CLASSES and got["arch"] == {"name": "bayesian_segnet", **m.arch} and got["training"] == {"lr": 1e-3}
    assert got["metrics"]["miou"] == 0.5 and np.isnan(got["metrics"]["history"][1])
    assert not loaded.training
    x = pixels(16, 24)
    with torch.no_grad():
        assert torch.equal(loaded(x), m(x))


def test_checkpoint_class_mismatch_names_both_lists(tmp_path):
    path = tmp_path / "model.pt"
    save_checkpoint(path, small_model(), {"classes": CLASSES})
    with pytest.raises(CheckpointError) as e:
        load_checkpoint(path, classes=["road", "water", "car"])
    msg = str(e.value)
    assert str(path) in msg and "['road', 'tree', 'car']" in msg and "['road', 'water', 'car']" in msg
    assert "\n" not in msg


def test_checkpoint_errors_name_the_file(tmp_path):
    good = tmp_path / "model.pt"
    save_checkpoint(good, small_model(), {"classes": CLASSES})
    data = good.read_bytes()
    cases = {}
    cases["truncated"] = tmp_path / "truncated.pt"
    cases["truncated"].write_bytes(data[: len(data) // 2])
    cases["not a riskflow"] = tmp_path / "other.pt"
    torch.save({"weights": torch.zeros(3)}, cases["not a riskflow"])
    cases["architecture"] = tmp_path / "arch.pt"
    payload = torch.load(good, weights_only=True)
    payload["arch"] = payload["arch"].replace('"width": 8', '"width": 16')
    torch.save(payload, cases["architecture"])
    expected = {
        "truncated": "corrupt or truncated",
        "not a riskflow": "not a riskflow checkpoint",
        "architecture": "do not fit",
    }
    for kind, path in cases.items():
        with pytest.raises(CheckpointError, match=expected[kind]) as e:
            load_checkpoint(path)
        assert str(path) in str(e.value) and "\n" not in str(e.value)
    with pytest.raises(CheckpointError, match="no such checkpoint"):
        load_checkpoint(tmp_path / "missing.pt")


class _RunsCode:
    """A pickle payload that touches a marker file when unpickled."""

    def __init__(self, marker: pathlib.Path):
        self.marker = marker

    def __reduce__(self):
        return (pathlib.Path.touch, (self.marker,))


def test_checkpoint_that_runs_code_is_refused(tmp_path):
    marker = tmp_path / "pwned"
    plain = tmp_path / "plain.pt"
    plain.write_bytes(pickle.dumps({"state_dict": _RunsCode(marker)}))
    zipped = tmp_path / "zipped.pt"
    torch.save({"format": "riskflow-checkpoint", "state_dict": _RunsCode(marker)}, zipped)
    for path in (plain, zipped):
        with pytest.raises(CheckpointError, match="refused") as e:
            load_checkpoint(path)
        assert str(path) in str(e.value)
    assert not marker.exists()
