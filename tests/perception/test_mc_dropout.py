"""MC-dropout statistics on a tile against a direct computation over stored per-sample probabilities."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from riskflow.perception import (
    VIEWS,
    BayesianSegNet,
    deterministic_predict,
    first_argmax,
    inference_model,
    mc_dropout,
    resolve_precision,
    sample_generators,
    unview,
    view,
)

torch.set_num_threads(1)
C = 4


@pytest.fixture(scope="module")
def model() -> BayesianSegNet:
    torch.manual_seed(0)
    m = BayesianSegNet(C, width=8, depth=3)
    with torch.no_grad():
        m.classifier.weight.mul_(200)  # confident, disagreeing samples: statistics far from uniform
        for mod in m.modules():
            if isinstance(mod, torch.nn.BatchNorm2d):
                mod.running_var.uniform_(0.5, 2.0)
    return m.eval()


def tile(h: int, w: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (3, h, w), dtype=np.uint8)


def reference(model: BayesianSegNet, image: np.ndarray, samples: int, seed: int, target=None) -> dict:
    """T separate full passes of the unfused fp32 model, every probability kept, statistics in numpy."""
    x = torch.from_numpy(image.astype(np.float32))[None]
    with torch.no_grad():
        p = np.stack([torch.softmax(model(x, [g]), 1)[0].double().numpy() for g in sample_generators(seed, samples)])
    mean = p.mean(0)
    per_sample = p.argmax(1)
    votes = np.stack([(per_sample == c).sum(0) for c in range(C)])
    ent = lambda q: -(q * np.log(np.where(q > 0, q, 1))).sum(-3)  # noqa: E731
    out = {
        "label": votes.argmax(0),
        "variance": p.var(0).mean(0),
        "samples": per_sample,
        "entropy": ent(mean),
        "mutual_info": ent(mean) - ent(p).mean(0),
        "confidence": mean.max(0),
    }
    if target is not None:
        t = np.where(target == 255, 0, target).astype(int)
        nll = -np.log(np.take_along_axis(p, t[None, None], 1)[:, 0]).mean(0)
        out["nll"] = np.where(target == 255, np.nan, nll)
    return out


def test_statistics_equal_direct_computation(model):
    image = tile(32, 48)
    target = np.random.default_rng(1).integers(0, C, (32, 48)).astype(np.uint8)
    target[:5] = 255
    ref = reference(model, image, 7, seed=11, target=target)
    got = mc_dropout(model, image, 7, seed=11, chunk=3, precision="fp32", target=target)
    assert got.samples.shape == (7, 32, 48) and got.samples.dtype == np.uint8 and got.label.dtype == np.uint8
    assert ref["variance"].mean() > 1e-3  # the samples really disagree
    assert (got.samples == ref["samples"]).mean() > 0.999
    assert (got.label == ref["label"]).mean() > 0.999
    for key in ("variance", "entropy", "mutual_info", "confidence"):
        assert getattr(got, key).dtype == np.float32
        np.testing.assert_allclose(getattr(got, key), ref[key], atol=2e-5, err_msg=key)
    assert np.array_equal(np.isnan(got.nll), target == 255)
    ok = target != 255
    np.testing.assert_allclose(got.nll[ok], ref["nll"][ok], rtol=1e-4, atol=1e-4)


def test_window_limits_statistics_to_the_core(model):
    image = tile(48, 48)
    whole = mc_dropout(model, image, 5, seed=3, precision="fp32")
    core = mc_dropout(model, image, 5, seed=3, precision="fp32", window=(slice(8, 40), slice(16, 48)))
    assert core.label.shape == (32, 32) and core.samples.shape == (5, 32, 32)
    np.testing.assert_array_equal(core.samples, whole.samples[:, 8:40, 16:48])
    np.testing.assert_allclose(core.variance, whole.variance[8:40, 16:48], atol=1e-7)
    target = np.random.default_rng(2).integers(0, C, (48, 48)).astype(np.uint8)
    win = (slice(8, 40), slice(16, 48))
    a = mc_dropout(model, image, 5, seed=3, precision="fp32", window=win, target=target)
    b = mc_dropout(model, image, 5, seed=3, precision="fp32", window=win, target=target[win])
    np.testing.assert_array_equal(a.nll, b.nll)


def test_same_seed_identical_different_seed_different(model):
    image = tile(40, 40)
    a = mc_dropout(model, image, 6, seed=5, chunk=4)
    b = mc_dropout(inference_model(model), image, 6, seed=5, chunk=4)  # prepared once or per call: same output
    c = mc_dropout(model, image, 6, seed=6, chunk=4)
    for key in ("label", "variance", "samples", "entropy", "mutual_info", "confidence"):
        assert np.array_equal(getattr(a, key), getattr(b, key)), key
    assert not np.array_equal(a.samples, c.samples)
    assert not np.array_equal(a.variance, c.variance)


def test_masks_do_not_depend_on_the_chunk_size(model):
    image = tile(32, 32)
    one = mc_dropout(model, image, 6, seed=9, chunk=1, precision="fp32")
    five = mc_dropout(model, image, 6, seed=9, chunk=5, precision="fp32")
    assert (one.samples == five.samples).mean() > 0.999
    np.testing.assert_allclose(one.variance, five.variance, atol=1e-5)


def test_odd_sizes_are_reflect_padded_and_cropped(model):
    image = tile(37, 50)
    got = mc_dropout(model, image, 4, seed=2, precision="fp32")
    m = model.multiple
    padded = np.pad(image, ((0, 0), (0, -37 % m), (0, -50 % m)), mode="reflect")
    ref = mc_dropout(model, padded, 4, seed=2, precision="fp32", window=(slice(0, 37), slice(0, 50)))
    assert got.label.shape == (37, 50)
    np.testing.assert_array_equal(got.samples, ref.samples)
    np.testing.assert_array_equal(got.variance, ref.variance)


def test_bf16_close_to_fp32(model):
    if resolve_precision("auto", "cpu") != "bf16":
        pytest.skip("no fast bf16 on this CPU")
    image = tile(48, 48)
    fp32 = mc_dropout(model, image, 8, seed=4, precision="fp32")
    bf16 = mc_dropout(model, image, 8, seed=4, precision="bf16")
    assert (fp32.samples == bf16.samples).mean() > 0.9
    assert np.sqrt(np.mean((fp32.variance - bf16.variance) ** 2)) < 0.1 * fp32.variance.mean() + 1e-3


def test_deterministic_predict_is_dropout_off(model):
    image = tile(32, 32)
    probs, labels = deterministic_predict(model, image)
    with torch.no_grad():
        ref = torch.softmax(model(torch.from_numpy(image.astype(np.float32))[None]), 1)[0].numpy()
    np.testing.assert_allclose(probs, ref, atol=1e-4)
    assert probs.shape == (C, 32, 32) and np.array_equal(labels, probs.argmax(0))


def test_first_argmax_breaks_ties_to_the_smallest_index():
    x = torch.tensor([[[1.0]], [[3.0]], [[3.0]], [[2.0]]])[None]  # (1, 4, 1, 1): classes 1 and 2 tie
    assert first_argmax(x).item() == 1
    votes = torch.tensor([2, 5, 5, 0], dtype=torch.int32).view(4, 1, 1)
    assert first_argmax(votes, 0).item() == 1
    r = torch.randn(3, 7, 5, 6)
    assert torch.equal(first_argmax(r).long(), r.argmax(1))


def test_views_are_the_dihedral_group_and_unview_inverts_them():
    x = torch.arange(2 * 3 * 4, dtype=torch.float32).view(1, 2, 3, 4)
    seen = {tuple(view(x, d).flatten().tolist()) for d in range(VIEWS)}
    assert len(seen) == VIEWS  # eight distinct arrangements
    for d in range(VIEWS):
        assert torch.equal(unview(view(x, d), d), x)


def test_tta_over_all_eight_views_is_equivariant(model):
    """Averaging over the whole dihedral group: the statistics of a rotated or flipped tile are the rotated
    or flipped statistics of the tile (no single pass of the network has that property)."""
    image = tile(32, 32, seed=4)
    st = mc_dropout(model, image, 8, seed=0, precision="fp32", method="tta")
    turned = mc_dropout(model, np.ascontiguousarray(np.rot90(image, 1, (1, 2))), 8, seed=0, precision="fp32", method="tta")
    flipped = mc_dropout(model, np.ascontiguousarray(image[:, :, ::-1]), 8, seed=0, precision="fp32", method="tta")
    for name in ("variance", "entropy", "confidence"):
        np.testing.assert_allclose(getattr(turned, name), np.rot90(getattr(st, name), 1), atol=1e-5, err_msg=name)
        np.testing.assert_allclose(getattr(flipped, name), getattr(st, name)[:, ::-1], atol=1e-5, err_msg=name)
    single = mc_dropout(model, image, 2, seed=0, precision="fp32")
    single_turned = mc_dropout(model, np.ascontiguousarray(np.rot90(image, 1, (1, 2))), 2, seed=0, precision="fp32")
    assert np.abs(single_turned.confidence - np.rot90(single.confidence, 1)).max() > 1e-3


def test_tta_with_dropout_uses_view_t_mod_8_and_generator_t(model):
    image = tile(32, 64, seed=5)
    a = mc_dropout(model, image, 16, seed=3, chunk=3, precision="fp32", method="tta_mc_dropout")
    b = mc_dropout(model, image, 16, seed=3, chunk=16, precision="fp32", method="tta_mc_dropout")
    np.testing.assert_array_equal(a.samples, b.samples)
    np.testing.assert_allclose(a.variance, b.variance, atol=1e-6)
    x = torch.from_numpy(image.astype(np.float32))[None]
    gens = sample_generators(3, 16)
    with torch.no_grad():
        expected = unview(model(view(x, 5), [gens[13]]), 5).argmax(1)[0].numpy()  # pass 13: view 5, mask 13
    assert (a.samples[13] == expected).mean() > 0.999
    with pytest.raises(ValueError, match="tta has 8 distinct passes"):
        mc_dropout(model, image, 9, seed=0, method="tta")


def test_p_impassable_is_the_mean_mass_on_those_classes_and_temperature_flattens(model):
    image = tile(32, 32, seed=6)
    x = torch.from_numpy(image.astype(np.float32))[None]
    with torch.no_grad():
        mean_p = np.mean([torch.softmax(model(x, [g]), 1)[0].numpy() for g in sample_generators(2, 5)], 0)
    st = mc_dropout(model, image, 5, seed=2, precision="fp32", impassable=[1, 3])
    np.testing.assert_allclose(st.p_impassable, mean_p[[1, 3]].sum(0), atol=1e-5)
    assert mc_dropout(model, image, 5, seed=2, precision="fp32").p_impassable is None
    hot = mc_dropout(model, image, 5, seed=2, precision="fp32", temperature=1e4)
    np.testing.assert_allclose(hot.confidence, 1 / C, atol=1e-3)
    np.testing.assert_array_equal(hot.samples, st.samples)  # one temperature keeps every pass's argmax
