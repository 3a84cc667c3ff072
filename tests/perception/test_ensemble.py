"""Deep ensembles: pass t runs member t mod M, checkpoints hold the members side by side, `riskflow train` builds one."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from riskflow.perception import (
    BayesianSegNet,
    DeepEnsemble,
    default_passes,
    ensemble_of,
    load_checkpoint,
    mc_dropout,
    save_checkpoint,
    unview,
    view,
)

torch.set_num_threads(1)
CLASSES = [{"name": n, "color": [0, 0, 0]} for n in ("a", "b", "c")]


def members() -> list[BayesianSegNet]:
    nets = []
    for seed in (0, 1):
        torch.manual_seed(seed)
        m = BayesianSegNet(3, width=8, depth=2, dropout=0.3)
        with torch.no_grad():
            m.classifier.weight.mul_(50)
        nets.append(m.eval())
    return nets


def test_pass_t_runs_member_t_mod_m_and_view_t_div_m_mod_8():
    nets = members()
    ens = ensemble_of(nets)
    image = np.random.default_rng(0).integers(0, 256, (3, 32, 32), dtype=np.uint8)
    x = torch.from_numpy(image.astype(np.float32))[None]
    st = mc_dropout(ens, image, 2, seed=0, precision="fp32", method="none")
    with torch.no_grad():
        for t, net in enumerate(nets):
            np.testing.assert_array_equal(st.samples[t], net(x).argmax(1)[0].numpy())
        tta = mc_dropout(ens, image, 16, seed=0, precision="fp32", method="tta")
        expected = unview(nets[1](view(x, 6)), 6).argmax(1)[0].numpy()  # pass 13: member 1, view 6
    assert (tta.samples[13] == expected).mean() > 0.999
    assert st.variance.mean() > 0  # the members disagree
    assert default_passes("none", ens, 20) == 2 and default_passes("tta", ens, 20) == 16
    with pytest.raises(ValueError, match="method none has 2 distinct pass"):
        mc_dropout(ens, image, 3, seed=0, method="none")


def test_ensemble_checkpoint_round_trips(tmp_path):
    ens = ensemble_of(members())
    save_checkpoint(tmp_path / "e.pt", ens, {"classes": CLASSES}, half=True)
    loaded, meta = load_checkpoint(tmp_path / "e.pt", classes=["a", "b", "c"])
    assert isinstance(loaded, DeepEnsemble) and meta["arch"]["name"] == "deep_ensemble"
    assert [m["name"] for m in meta["arch"]["members"]] == ["bayesian_segnet"] * 2
    image = np.random.default_rng(1).integers(0, 256, (3, 32, 32), dtype=np.uint8)
    a = mc_dropout(ens, image, 6, seed=4, precision="fp32")
    b = mc_dropout(loaded, image, 6, seed=4, precision="fp32")
    assert (a.label == b.label).mean() > 0.98  # fp16 storage
    with pytest.raises(ValueError, match="share the class table"):
        ensemble_of([members()[0], BayesianSegNet(4, width=8, depth=2)])


def test_train_job_builds_a_calibrated_ensemble(tmp_path):
    import yaml
    from helpers import TEST_CLASSES, make_scene

    from workflow.cli import main

    make_scene(tmp_path / "scene", size=64)
    pair = {"image": str(tmp_path / "scene/image.tif"), "labels": str(tmp_path / "scene/labels.tif")}
    job = {
        "name": "t", "seed": 0, "classes": TEST_CLASSES, "model": {"checkpoint": str(tmp_path / "scene/image.tif"), "precision": "fp32"},
        "inference": {"samples": 3},
        "train": {"data": [dict(pair)], "validation": [dict(pair)], "arch": {"width": 4, "depth": 2},
                  "epochs": 1, "batch_size": 2, "window": 32, "windows_per_epoch": 2, "members": 2,
                  "calibrate": ["mc_dropout", "none"]},
    }  # fmt: skip
    (tmp_path / "job.yaml").write_text(yaml.safe_dump(job))
    assert main(["train", str(tmp_path / "job.yaml"), "--out", str(tmp_path / "out"), "--quiet"]) == 0
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["metrics.json", "model.pt"]
    model, meta = load_checkpoint(tmp_path / "out/model.pt")
    assert isinstance(model, DeepEnsemble) and len(model.members) == 2
    assert set(meta["temperature"]) == {"mc_dropout", "none"} and all(v > 0 for v in meta["temperature"].values())
    assert [m["training"]["seed"] for m in meta["members"]] == [0, 1]
