"""The prepared inference path against a plain PyTorch loop, and precision auto chosen by a measured probe."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest
import torch

from riskflow.perception import (
    BayesianSegNet,
    ConvAct,
    EfficientUNet,
    inference_model,
    mc_dropout,
    native_bf16,
    probe,
    probe_key,
    probe_timings,
    unview,
    view,
)

torch.set_num_threads(1)


def tiny_unet() -> EfficientUNet:
    torch.manual_seed(0)
    m = EfficientUNet(4, decoder=(16, 12, 8, 8))
    for mod in m.modules():  # non-trivial batch-norm statistics, as after training
        if isinstance(mod, torch.nn.BatchNorm2d):
            mod.running_mean.uniform_(-0.2, 0.2)
            mod.running_var.uniform_(0.5, 1.5)
    return m.eval()


def centred(m: EfficientUNet, image: np.ndarray) -> EfficientUNet:
    """`m` with its classifier centred on `image` and scaled: every class wins somewhere, most pixels clearly."""
    with torch.no_grad():
        logits = m(torch.from_numpy(image.astype(np.float32))[None])
        m.classifier.bias.sub_(logits.mean((0, 2, 3))).div_(logits.std((0, 2, 3)))
        m.classifier.weight.div_(logits.std((0, 2, 3)).view(-1, 1, 1, 1)).mul_(3)
        m.classifier.bias.mul_(3)
    return m


@torch.inference_mode()
def naive_tta(model, image: np.ndarray) -> torch.Tensor:
    """The reference: unprepared fp32 network, NCHW, batch 1, the 8 views one after another; (8, C, H, W) softmax."""
    x = torch.from_numpy(image.astype(np.float32))[None]
    return torch.stack([torch.softmax(unview(model(view(x, d)), d), 1)[0] for d in range(8)])


def test_prepared_tta_matches_the_naive_fp32_loop():
    rng = np.random.default_rng(1)
    image = np.kron(rng.integers(0, 256, (3, 6, 8)), np.ones((16, 16))).astype(np.uint8)  # 16² patches of colour
    m = centred(tiny_unet(), image)
    probs = naive_tta(m, image)
    ref = probs.mean(0)
    prepared = inference_model(m, "cpu", "fp32")
    assert any(isinstance(mod, ConvAct) for mod in prepared.modules())
    assert not any(isinstance(mod, torch.nn.BatchNorm2d) for mod in prepared.modules())
    stats = mc_dropout(prepared, image, 8, seed=0, method="tta", impassable=[0, 1, 2, 3])
    got_conf = torch.from_numpy(stats.confidence)
    assert float((got_conf - ref.amax(0)).abs().max()) < 1e-3
    np.testing.assert_allclose(stats.p_impassable, 1.0, atol=1e-5)  # all classes: the mean probabilities sum to 1
    samples = probs.argmax(1).numpy()
    votes = np.stack([(samples == c).sum(0) for c in range(4)])
    labels = votes.argmax(0)  # the mode of the 8 views' labels, ties → the smallest class
    assert (stats.samples == samples).mean() >= 0.999 and (stats.label == labels).mean() >= 0.999
    assert len(np.unique(labels)) == 4  # the comparison is not trivially one class everywhere
    rows, cols = slice(5, 90), slice(17, 120)  # off-centre on a non-square tile: each view's decoder sees it moved
    part = mc_dropout(prepared, image, 8, seed=0, method="tta", window=(rows, cols))
    np.testing.assert_allclose(part.confidence, stats.confidence[rows, cols], atol=1e-5)
    assert (part.samples == stats.samples[:, rows, cols]).mean() >= 0.999


@pytest.mark.parametrize("net", [tiny_unet, lambda: BayesianSegNet(3, width=8, depth=3).eval()])
def test_auto_never_picks_a_precision_slower_than_fp32(net):
    m = net()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # forced bf16's warning on a CPU without native bf16
        t = probe(m, "cpu", inference_model)  # what auto measures where the CPU has native bf16
    assert set(t) == {"fp32", "bf16"} and all(0 < v < float("inf") for v in t.values())
    if not native_bf16():
        assert t["bf16"] > t["fp32"]  # emulated bf16 loses by far: what lets auto skip the probe there
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # auto never warns as forced bf16 does
        prepared = inference_model(m, "cpu", "auto")
    chosen = prepared.inference[1]
    assert chosen == "fp32" or t["bf16"] < t["fp32"]  # never the slower of the two as measured
    if not native_bf16():
        assert chosen == "fp32"
    before = dict(probe_timings())
    assert probe(m, "cpu", inference_model) == t and inference_model(m, "cpu", "auto").inference[1] == chosen
    assert probe_timings() == before  # cached: measured once per process and network


def test_auto_runs_no_probe_without_native_bf16():
    if native_bf16():
        pytest.skip("this CPU has native bf16: auto probes")
    m = BayesianSegNet(3, width=8, depth=5).eval()  # an architecture no other test probes
    assert inference_model(m, "cpu", "auto").inference[1] == "fp32"
    assert probe_key(m, "cpu") not in probe_timings()


def test_forced_bf16_without_native_bf16_warns_in_one_line():
    if native_bf16():
        pytest.skip("this CPU has native bf16")
    with pytest.warns(RuntimeWarning, match="no native bf16") as record:
        inference_model(BayesianSegNet(3, width=8, depth=3), "cpu", "bf16")
    assert "\n" not in str(record[0].message)


def test_the_dubai_job_matches_the_naive_fp32_loop_on_real_imagery():
    """configs/dubai.yaml's network, precision (auto) and TTA, with the decoder windowed to the core, on a real window."""
    import cv2
    import yaml

    from riskflow.perception import load_checkpoint, stored_temperature

    root = Path(__file__).resolve().parents[2]
    job = yaml.safe_load((root / "configs/dubai.yaml").read_text())
    model, meta = load_checkpoint(root / "data/dubai/model.pt")
    rgb = cv2.cvtColor(cv2.imread(str(root / "data/dubai/images/image_part_001.jpg")), cv2.COLOR_BGR2RGB)
    halo = job["inference"]["halo"]
    image = np.ascontiguousarray(rgb[300:556, 200:456].transpose(2, 0, 1))  # 192² core + the job's 32 halo
    core = (slice(halo, 256 - halo), slice(halo, 256 - halo))
    temperature = stored_temperature(meta, "tta")
    x = torch.from_numpy(image.astype(np.float32))[None]
    with torch.inference_mode():
        probs = torch.stack([torch.softmax(unview(model(view(x, d)), d) / temperature, 1)[0] for d in range(8)])
    probs = probs[:, :, core[0], core[1]]
    prepared = inference_model(model, "cpu", job["model"].get("precision", "auto"))
    stats = mc_dropout(prepared, image, 8, seed=0, method="tta", window=core, temperature=temperature)
    assert float((torch.from_numpy(stats.confidence) - probs.mean(0).amax(0)).abs().max()) < 1e-3  # 4e-7 on AMD EPYC
    samples = probs.argmax(1).numpy()
    labels = np.stack([(samples == c).sum(0) for c in range(probs.shape[1])]).argmax(0)
    assert (stats.label == labels).mean() >= 0.999 and (stats.samples == samples).mean() >= 0.999
    assert len(np.unique(labels)) >= 3  # a real scene, not one class everywhere (3 of the 5 classes here)
