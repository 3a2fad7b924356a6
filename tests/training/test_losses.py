"""Loss functions, reward and k-means against hand-computed values."""

import math

import numpy as np
import pytest
import torch

from training.metrics import regression_metrics
from training.policy.iql import (
    advantage_weights,
    awr_loss,
    diversity_loss,
    expectile_loss,
    ordered_diversity_loss,
)
from training.policy.kmeans import kmeans
from training.policy.reward import contact_angle, mrr, reward, safety_penalty


def test_expectile_loss_hand_values():
    diff = torch.tensor([2.0, -1.0, 0.5])
    # tau = 0.7: 0.7*4 + 0.3*1 + 0.7*0.25 = 3.275, mean 1.091666...
    assert float(expectile_loss(diff, 0.7)) == pytest.approx(3.275 / 3)
    # tau = 0.5 is half the mean squared error
    assert float(expectile_loss(diff, 0.5)) == pytest.approx(0.5 * (4 + 1 + 0.25) / 3)
    with pytest.raises(ValueError, match="tau"):
        expectile_loss(diff, 1.0)


def test_advantage_weights_clip():
    w = advantage_weights(torch.tensor([-2.0, 0.0, 1.0, 100.0]), beta=2.0, w_max=10.0)
    assert w.tolist() == pytest.approx([math.exp(-1.0), 1.0, math.exp(0.5), 10.0])
    assert torch.isfinite(advantage_weights(torch.tensor([1e6]), 0.1, 100.0)).all()


def test_awr_loss_hand_value():
    pi = torch.tensor([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]])
    a = torch.tensor([[1.0, 0.0, 0.0], [1.0, 0.0, 1.0]])
    w = torch.tensor([2.0, 3.0])
    assert float(awr_loss(pi, a, w)) == pytest.approx((2 * 1 + 3 * 1) / 2)


def test_diversity_loss_eq12():
    # pairs: |0.1-0.3| = 0.2 -> 0.3; |0.1-0.9| = 0.8 -> 0; |0.3-0.9| = 0.6 -> 0; sum 0.3 / |C|=3
    assert float(diversity_loss(torch.tensor([0.1, 0.3, 0.9]), margin=0.5)) == pytest.approx(0.1)
    assert float(diversity_loss(torch.tensor([-0.9, 0.0, 0.9]), margin=0.5)) == 0.0
    # collapsed heads pay the full margin for every pair
    assert float(diversity_loss(torch.zeros(4), margin=0.2)) == pytest.approx(6 * 0.2 / 4)


def test_ordered_diversity_fixes_the_sign_of_each_gap():
    order = torch.tensor([0, 1, 2])  # cluster 0 the softest, 2 the hardest: depths must fall along it
    assert float(ordered_diversity_loss(torch.tensor([0.9, 0.0, -0.9]), 0.5, order)) == 0.0
    # the mirror image is as far apart, so eq. 12 is content, but every gap has the wrong sign:
    # pairs pay 0.5 + 0.9, 0.5 + 1.8, 0.5 + 0.9 -> 5.1 / 3
    assert float(diversity_loss(torch.tensor([-0.9, 0.0, 0.9]), 0.5)) == 0.0
    assert float(ordered_diversity_loss(torch.tensor([-0.9, 0.0, 0.9]), 0.5, order)) == pytest.approx(5.1 / 3)
    # the order is by regime, not by index: the same depths with cluster 2 the softest are ordered
    assert float(ordered_diversity_loss(torch.tensor([-0.9, 0.0, 0.9]), 0.5, torch.tensor([2, 1, 0]))) == 0.0


def test_mrr_numbers():
    # a_p = R: theta = pi, area = 0.5 R^2 pi (half disc) -> 2 pi mm^2; times 3 mm/s
    assert mrr(3.0, 2.0, 2.0) == pytest.approx(6 * math.pi)
    theta = 2 * math.acos(0.75)  # a_p = 0.5 mm, R = 2 mm
    assert contact_angle(0.5) == pytest.approx(theta)
    assert mrr(1.0, 0.5) == pytest.approx(2.0 * (theta - math.sin(theta)))
    assert mrr(5.0, 0.0) == 0.0
    with pytest.raises(ValueError, match="a_p_mm"):
        mrr(1.0, 4.5)


def test_reward_penalty():
    assert safety_penalty(30.0, 25.0) == pytest.approx(9.0)
    assert safety_penalty(20.0, 32.0) == pytest.approx(4.0)
    r = reward(2.0, 1.0, 29.0, 31.0, w_eff=0.5, w_safe=2.0)
    assert r == pytest.approx(0.5 * mrr(2.0, 1.0) - 2.0 * (4.0 + 1.0))


def test_kmeans_separable_blobs():
    rng = np.random.default_rng(3)
    centres = np.array([[0.0, 0.0], [5.0, 5.0], [-5.0, 5.0]])
    x = np.concatenate([c + 0.3 * rng.standard_normal((100, 2)) for c in centres])
    truth = np.repeat([0, 1, 2], 100)
    c, labels, _ = kmeans(x, 3, seed=1)
    # relabelled by ascending first coordinate: (-5,5) -> 0, (0,0) -> 1, (5,5) -> 2
    assert np.allclose(c, centres[[2, 0, 1]], atol=0.15)
    assert np.array_equal(labels, np.array([1, 2, 0])[truth])
    c2, labels2, _ = kmeans(x, 3, seed=1)
    assert np.array_equal(labels, labels2) and np.array_equal(c, c2)
    with pytest.raises(ValueError, match="k must"):
        kmeans(x, 0)


def test_regression_metrics():
    m = regression_metrics(np.array([1.0, 2.0, 3.0]), np.array([2.0, 2.0, 4.0]))
    assert m["mae"] == pytest.approx(2 / 3) and m["bias"] == pytest.approx(2 / 3)
    assert m["r2"] == pytest.approx(1 - 2 / 2)
