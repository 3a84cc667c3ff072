"""Temperature scaling: the fitted temperature is the one the labels were drawn with, and it travels in the checkpoint."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from riskflow.perception import fit_temperature, stored_temperature


@pytest.mark.parametrize("true_t", [0.5, 2.0])
def test_fit_recovers_the_temperature_labels_were_drawn_at(true_t):
    g = torch.Generator().manual_seed(0)
    logits = torch.randn(1, 5, 40_000, generator=g) * 3
    labels = torch.multinomial(torch.softmax(logits[0].T / true_t, 1), 1, generator=g)[:, 0]
    labels[:100] = 255  # ignored
    assert fit_temperature(logits, labels) == pytest.approx(true_t, rel=0.05)


def test_fit_averages_probabilities_over_passes():
    """Passes that disagree already soften the mean: the fitted temperature is lower than for one pass."""
    g = torch.Generator().manual_seed(1)
    base = torch.randn(1, 4, 20_000, generator=g) * 2
    labels = torch.multinomial(torch.softmax(base[0].T, 1), 1, generator=g)[:, 0]
    passes = base + torch.randn(8, 4, 20_000, generator=g) * 2
    single = fit_temperature(passes[:1], labels)
    averaged = fit_temperature(passes, labels)
    assert averaged < single
    with pytest.raises(ValueError, match="no labelled validation pixels"):
        fit_temperature(base, torch.full((20_000,), 255))


def test_stored_temperature_defaults_to_one():
    assert stored_temperature({"temperature": {"tta": 1.7}}, "tta") == 1.7
    assert stored_temperature({"temperature": {"tta": 1.7}}, "mc_dropout") == 1.0
    assert stored_temperature({}, "tta") == 1.0 and np.isfinite(stored_temperature({"temperature": None}, "x"))
