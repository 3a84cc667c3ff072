"""Novelty statistics: fitted on labelled images, through the checkpoint unchanged, checked when read, and higher
where the image is unlike the training images."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from helpers import make_model, make_scene, novelty_meta

from riskflow.perception import (
    GeoTiffPair,
    NoveltyError,
    NoveltyStatistics,
    feature_count,
    feature_stride,
    fit_novelty,
    fit_novelty_checkpoint,
    inference_model,
    load_checkpoint,
    novelty_map,
    stored_novelty,
)
from riskflow.reporting import auroc
from riskflow.synth import SYNTH_CLASSES


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A small SegNet checkpoint and the synthetic scene it is fitted on."""
    root = tmp_path_factory.mktemp("novelty")
    scene = make_scene(root / "scene", size=128, seed=3)
    return make_model(root / "model.pt", width=8, depth=2), GeoTiffPair(scene / "image.tif", scene / "labels.tif")


def test_round_trip_through_the_checkpoint(trained, tmp_path):
    path, source = trained
    copy = tmp_path / "model.pt"
    copy.write_bytes(path.read_bytes())
    before = load_checkpoint(copy)[0].state_dict()
    fitted = fit_novelty_checkpoint(copy, [source], precision="fp32", shrinkage=0.5, smoothing=1.0, quantile=0.95)
    model, meta = load_checkpoint(copy)
    stats = stored_novelty(meta, model)
    for name in ("means", "whiten", "background_mean", "background_whiten", "counts"):
        a, b = getattr(stats, name), getattr(fitted, name)
        assert np.array_equal(a, b, equal_nan=True), name
    assert (stats.shrinkage, stats.smoothing, stats.quantile, stats.threshold) == (0.5, 1.0, 0.95, fitted.threshold)
    assert stats.threshold > 0 and stats.fitted_on == [source.name]
    assert all(torch.equal(v, model.state_dict()[k]) for k, v in before.items())  # the weights are untouched
    # novelty 1 is the fitted quantile: about 5% of the training pixels lie above it
    novelty = novelty_map(inference_model(model, "cpu", "fp32"), source.read(0, 0, *source.shape)[0], stats)
    assert novelty.shape == source.shape and np.isfinite(novelty).all()
    assert 0.01 < (novelty > 1).mean() < 0.12


def test_a_colour_never_seen_is_novel(trained):
    """A patch of saturated colour noise in the training scene scores above the rest of it."""
    path, source = trained
    model = inference_model(load_checkpoint(path)[0], "cpu", "fp32")
    stats = fit_novelty(model, [source], len(SYNTH_CLASSES), shrinkage=1.0)
    image = source.read(0, 0, *source.shape)[0].copy()
    patch = np.zeros(source.shape, bool)
    patch[40:80, 40:80] = True
    image[:, patch] = np.random.default_rng(0).choice([0, 255], size=(3, patch.sum()))
    novelty = novelty_map(model, image, stats)
    assert auroc(novelty, patch) > 0.8  # 0.85 with this untrained network
    assert (novelty[patch] > 1).mean() > 0.3  # 0.42, against 1% of the training pixels


def test_no_statistics_is_none():
    assert stored_novelty({"classes": []}) is None


@pytest.mark.parametrize(
    "change, message",
    [
        ({"means": [[np.nan] * 4] * 3}, "novelty statistic 'means' holds a non-finite value"),
        ({"threshold": 0.0}, "novelty threshold must be a finite number > 0, got 0.0"),
        ({"threshold": float("inf")}, "novelty threshold must be a finite number > 0, got inf"),
        ({"whiten": [np.eye(3).tolist()] * 3}, "novelty statistics have inconsistent shapes (means (3, 4), whiten (3, 3, 3))"),
        ({"counts": [0, 0, 0]}, "novelty statistics have no fitted class"),
    ],
)
def test_bad_statistics_are_refused_in_one_line(change, message):
    with pytest.raises(NoveltyError) as e:
        NoveltyStatistics.from_meta({**novelty_meta(3, 4), **change})
    assert str(e.value) == message


def test_statistics_for_another_network_are_refused(trained):
    model = load_checkpoint(trained[0])[0]  # width 8
    with pytest.raises(NoveltyError, match="are for 4 features, the network's classifier has 8"):
        NoveltyStatistics.from_meta(novelty_meta(3, 4), model)


def test_a_block_layer_round_trips_and_the_last_block_is_the_classifier_input(trained, tmp_path):
    path, source = trained
    copy = tmp_path / "model.pt"
    copy.write_bytes(path.read_bytes())
    fitted = fit_novelty_checkpoint(copy, [source], precision="fp32", shrinkage=0.5, layer="enc2")
    model, meta = load_checkpoint(copy)
    stats = stored_novelty(meta, model)
    assert stats.layer == "enc2" and "block enc2" in stats.method and stats.threshold == fitted.threshold
    net = inference_model(model, "cpu", "fp32")
    assert feature_stride(net, "enc2") == 2 and feature_count(net, "enc2") == 8
    novelty = novelty_map(net, source.read(0, 0, *source.shape)[0], stats)
    assert novelty.shape == source.shape and 0.0 < (novelty > 1).mean() < 0.12
    x = torch.rand(1, 3, 64, 64) * 255
    assert torch.allclose(net.block_features(x, "dec1"), net.classifier_input(x))


def test_a_layer_the_network_lacks_is_refused_in_one_line(trained):
    model, meta = load_checkpoint(trained[0])
    with pytest.raises(NoveltyError, match="novelty layer 'dec9': this network has no such block"):
        stored_novelty({**meta, "novelty": {**novelty_meta(len(SYNTH_CLASSES), 8), "layer": "dec9"}}, model)


@pytest.mark.parametrize("kind", ["segnet", "unet"])
def test_a_pass_shares_its_prefix_with_novelty(trained, kind):
    """The novelty read from mc_dropout's identity-view pass (on_features) is the novelty of a pass of its own, and
    the pass's statistics are those of mc_dropout without it."""
    from riskflow.perception import EfficientUNet, mc_dropout, novelty_from_features

    path, source = trained
    if kind == "segnet":
        net, method, samples = load_checkpoint(path)[0], "mc_dropout", 3
    else:
        torch.manual_seed(0)
        net, method, samples = EfficientUNet(len(SYNTH_CLASSES), decoder=(16, 12, 8, 8), dropout=0.2).eval(), "tta", 4
    model = inference_model(net, "cpu", "fp32")
    image = source.read(0, 0, *source.shape)[0]
    stats = NoveltyStatistics.from_meta(novelty_meta(len(SYNTH_CLASSES), feature_count(net)), net)
    got = []
    window = (slice(16, 112), slice(20, 100))
    shared = mc_dropout(model, image, samples, 7, method=method, window=window,
                        on_features=lambda net, z: got.append(novelty_from_features(net, z, image.shape[1:], stats)))  # fmt: skip
    assert len(got) == 1
    assert np.allclose(got[0], novelty_map(model, image, stats), rtol=1e-5, atol=1e-6)
    alone = mc_dropout(model, image, samples, 7, method=method, window=window)
    np.testing.assert_allclose(shared.confidence, alone.confidence, atol=1e-5)
    np.testing.assert_array_equal(shared.samples, alone.samples)


def test_statistics_fit_on_a_prepared_u_net(trained, tmp_path):
    """fit_novelty_checkpoint prepares the network (its classifier fused with the activation) before it counts the
    features: a U-Net checkpoint, as `riskflow train` fits it after training, gets its statistics."""
    from riskflow.perception import EfficientUNet, save_checkpoint

    _, source = trained
    torch.manual_seed(0)
    net = EfficientUNet(len(SYNTH_CLASSES), decoder=(16, 12, 8, 8)).eval()
    path = tmp_path / "unet.pt"
    save_checkpoint(path, net, {"classes": [{"name": c.name, "color": list(c.color)} for c in SYNTH_CLASSES]})
    stats = fit_novelty_checkpoint(path, [source], precision="fp32", shrinkage=1.0)
    assert stats.means.shape == (len(SYNTH_CLASSES), 8) and stats.threshold > 0
    assert stored_novelty(load_checkpoint(path)[1]) is not None
