"""Fine-tuning on sparse labels: the loss counts labelled pixels only, features are held out whole, and labels
that contradict a model change its predictions there."""

from __future__ import annotations

import numpy as np
import rasterio
import torch
from helpers import make_model, make_scene

from riskflow.perception import adaptation_loss, fine_tune, held_out_features, load_checkpoint


def test_the_loss_ignores_unlabelled_pixels():
    torch.manual_seed(0)
    logits = torch.randn(2, 4, 8, 8, requires_grad=True)
    labels = torch.full((2, 8, 8), 255, dtype=torch.long)
    labels[0, 2:4, 2:4] = 1
    labels[1, 5:7, 1:3] = 3
    loss, _ = adaptation_loss(logits, labels)
    loss.backward()
    grad = logits.grad.abs().sum(1)
    assert (grad[labels == 255] == 0).all() and (grad[labels != 255] > 0).all()
    # distillation pulls the unlabelled pixels only: the teacher at labelled pixels does not matter
    teacher = torch.randn(2, 4, 8, 8)
    other = teacher.clone()
    other[:, :, 2:4, 2:4] = torch.randn(2, 4, 2, 2) * 10
    a, terms = adaptation_loss(logits, labels, teacher, distill=1.0)
    b, _ = adaptation_loss(logits, labels, torch.where(labels[:, None] != 255, other, teacher), distill=1.0)
    assert terms["distill"] > 0 and torch.equal(a, b)


def test_features_are_held_out_whole_and_per_class():
    classes = np.array([0, 0, 0, 0, 1, 1, 2])
    held = held_out_features(classes, 0.25, seed=3)
    assert held[:4].sum() == 1 and held[4:6].sum() == 1 and not held[6]  # a class's only feature stays in training
    assert np.array_equal(held, held_out_features(classes, 0.25, seed=3))
    assert not held_out_features(classes, 0.0, seed=3).any()


def test_labels_that_contradict_the_model_change_its_predictions_there(tmp_path):
    make_scene(tmp_path / "scene", size=96)
    model, _ = load_checkpoint(make_model(tmp_path / "model.pt"))
    with rasterio.open(tmp_path / "scene/image.tif") as ds:
        image = ds.read()

    def predicted(m):
        with torch.no_grad():
            return m.eval()(torch.from_numpy(image[None].astype(np.float32)))[0].argmax(0).numpy()

    before = predicted(model)
    region = (slice(20, 52), slice(20, 60))
    target = int(np.argmin(np.bincount(before[region].ravel(), minlength=12)))  # a class the model hardly gives there
    labels = np.full(image.shape[1:], 255, np.uint8)
    features = np.full(image.shape[1:], -1, np.int32)
    labels[20:36, 20:60], features[20:36, 20:60] = target, 0  # two features of the contradicting class
    labels[36:52, 20:60], features[36:52, 20:60] = target, 1
    labels[70:90, 70:90], features[70:90, 70:90] = before[80, 80], 2  # and one that agrees with the model
    adapted, record = fine_tune(model, image, labels, features, np.array([target, target, before[80, 80]]), steps=40,
                                batch_size=2, window=32, lr=1e-2, seed=0, holdout=0.0, distill=0.1, precision="fp32")  # fmt: skip
    after = predicted(adapted)
    assert (before[region] == target).mean() < 0.1
    assert (after[region] == target).mean() > 0.5, (after[region] == target).mean()
    assert record["pixels_per_class"][target] == 32 * 40
    assert record["curve"][-1]["labelled"] < record["curve"][0]["labelled"]
