"""Novel ground priced as uncertain (riskflow.planning.novel_ground): the cost term and the prior-drawn samples."""

from __future__ import annotations

import numpy as np
import pytest

from riskflow.planning import novel_samples, novelty_cost, risk_cost, search_demand

LUT = np.full(256, np.inf)
LUT[:2] = [1.0, 2.0]  # road, grass; 2 = water (impassable)


def test_the_cost_term_charges_only_novelty_above_the_threshold_and_keeps_walls():
    cost = np.array([[1.0, 2.0, np.inf]], np.float32)
    nov = np.array([[0.5, 3.0, 9.0]], np.float32)
    assert novelty_cost(cost, nov, 2.0).tolist() == [[1.0, 6.0, np.inf]]
    assert novelty_cost(cost, np.full_like(nov, np.nan), 2.0).tolist() == cost.tolist()  # no novelty data: unchanged


def test_routes_go_around_novel_ground_when_it_is_priced():
    """A road grid with a short way through a novel patch and a longer way round it."""
    label = np.zeros((30, 30), np.uint8)
    nov = np.zeros(label.shape, np.float32)
    nov[5:25, 10:20] = 4.0
    cost = risk_cost(label, np.zeros(label.shape, np.float32), LUT, 0.0)
    through = search_demand(cost, (15, 2), {"v": (15, 27)})["v"]
    around = search_demand(novelty_cost(cost, nov, 1.0), (15, 2), {"v": (15, 27)})["v"]
    assert (nov[through.rows, through.cols] > 1).any() and not (nov[around.rows, around.cols] > 1).any()


def test_novel_cells_take_the_prior_in_blocks_and_the_rest_keep_the_networks_samples():
    samples = np.zeros((200, 16, 16), np.uint8)  # the network: road everywhere
    nov = np.zeros((16, 16), np.float32)
    nov[:, 8:] = 2.0
    out = novel_samples(samples, nov, np.array([0.0, 0.7, 0.3]), np.random.default_rng(0), block_px=4)
    assert (out[:, :, :8] == 0).all()  # familiar ground: untouched
    novel = out[:, :, 8:]
    assert set(np.unique(novel)) == {1, 2}  # never road: the prior gives it no mass
    assert (novel[:, :4, :4] == novel[:, :1, :1]).all()  # one draw per 4 × 4 block and sample
    assert np.mean(novel == 2) == pytest.approx(0.3, abs=0.05)


def test_no_novel_cell_returns_the_samples_unchanged():
    samples = np.ones((3, 4, 4), np.uint8)
    assert novel_samples(samples, np.zeros((4, 4)), np.array([1.0, 1.0]), np.random.default_rng(0)) is samples


@pytest.mark.parametrize("prior", [[0.0, 0.0], [np.nan, 1.0], [-1.0, 2.0]])
def test_a_bad_prior_is_refused(prior):
    with pytest.raises(ValueError, match="prior"):
        novel_samples(np.zeros((1, 2, 2), np.uint8), np.full((2, 2), 5.0), np.array(prior), np.random.default_rng(0))


def test_a_bad_weight_is_refused():
    with pytest.raises(ValueError, match="novelty weight"):
        novelty_cost(np.ones((2, 2)), np.ones((2, 2)), -1.0)
