"""GMM head: the log-density against a hand computation, low-noise samples, reproducibility."""

import math

import pytest
import torch

from hrp_pipeline.policy.gmm import GMMHead

IN, A, K = 2, 2, 3


def fixed_head(tanh_means=True) -> GMMHead:
    """A head whose weights are set by hand (in_dim 2, action_dim 2, 3 modes)."""
    head = GMMHead(IN, A, modes=K, min_std=1e-4, tanh_means=tanh_means)
    with torch.no_grad():
        head.mean.weight.copy_(torch.arange(K * A * IN, dtype=torch.float32).view(K * A, IN) / 20 - 0.3)
        head.mean.bias.copy_(torch.tensor([0.1, -0.2, 0.3, 0.0, -0.5, 0.4]))
        head.scale.weight.copy_(torch.linspace(-0.5, 0.5, K * A * IN).view(K * A, IN))
        head.scale.bias.copy_(torch.tensor([-1.0, 0.0, 0.5, -0.3, 0.2, 1.0]))
        head.logits.weight.copy_(torch.tensor([[0.3, -0.2], [0.0, 0.5], [-0.4, 0.1]]))
        head.logits.bias.copy_(torch.tensor([0.2, -0.1, 0.0]))
    return head


def by_hand(head: GMMHead, x: list[float], a: list[float]) -> float:
    """log sum_k softmax(logits)_k prod_j N(a_j; mu_kj, sigma_kj), with plain Python floats."""
    W = lambda lin: lin.weight.tolist()  # noqa: E731
    b = lambda lin: lin.bias.tolist()  # noqa: E731
    dot = lambda row, bias: sum(w * v for w, v in zip(row, x)) + bias  # noqa: E731
    logits = [dot(r, c) for r, c in zip(W(head.logits), b(head.logits))]
    log_norm = math.log(sum(math.exp(v) for v in logits))
    terms = []
    for k in range(K):
        total = logits[k] - log_norm
        for j in range(A):
            i = k * A + j
            mu = dot(W(head.mean)[i], b(head.mean)[i])
            mu = math.tanh(mu) if head.tanh_means else mu
            s = dot(W(head.scale)[i], b(head.scale)[i])
            sigma = math.log1p(math.exp(s)) + 1e-4
            total += -0.5 * ((a[j] - mu) / sigma) ** 2 - math.log(sigma) - 0.5 * math.log(2 * math.pi)
        terms.append(total)
    top = max(terms)
    return top + math.log(sum(math.exp(t - top) for t in terms))


@pytest.mark.parametrize("tanh_means", [True, False])
def test_log_prob_equals_the_hand_computation(tanh_means):
    head = fixed_head(tanh_means)
    x = torch.tensor([[0.5, -1.0], [2.0, 0.3], [-0.7, -0.2]])
    a = torch.tensor([[0.2, -0.4], [0.9, 0.1], [-0.3, 0.6]])
    got = head.log_prob(x, a)
    assert got.shape == (3,)
    for i in range(3):
        assert got[i].item() == pytest.approx(by_hand(head, x[i].tolist(), a[i].tolist()), abs=1e-5)


def test_log_prob_equals_the_distribution_log_prob():
    """The written-out log-density is torch's MixtureSameFamily's, gradients included, also where
    the stds sit at the floor and the actions far from every mean."""
    g = torch.Generator().manual_seed(3)
    head = GMMHead(16, 4, modes=5, min_std=1e-4)
    x = (torch.randn(32, 16, generator=g) * 3).requires_grad_()
    a = torch.rand(32, 4, generator=g) * 2 - 1
    got = head.log_prob(x, a)
    want = head.distribution(x).log_prob(a)
    torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-4)
    grad_got, = torch.autograd.grad(got.sum(), x)
    grad_want, = torch.autograd.grad(want.sum(), x)
    torch.testing.assert_close(grad_got, grad_want, rtol=1e-4, atol=1e-3)


def test_distribution_shapes_and_std_floor():
    head = fixed_head()
    dist = head.distribution(torch.randn(5, IN))
    assert dist.batch_shape == (5,) and dist.event_shape == (A,)
    params = head.params(torch.randn(5, IN), low_noise=True)
    assert torch.equal(params.stds, torch.full((5, K, A), 1e-4))
    assert bool((head.params(torch.randn(5, IN)).stds > 1e-4).all())


def test_low_noise_samples_are_component_means():
    head = fixed_head()
    x = torch.randn(64, IN, generator=torch.Generator().manual_seed(0))
    means, _, logits = head.params(x)
    gen = torch.Generator().manual_seed(1)
    sample = head.sample(x, low_noise=True, generator=gen)
    distance = (sample[:, None, :] - means).abs().amax(dim=2)  # (B, K): max-abs gap to each mean
    assert bool((distance.min(dim=1).values < 1e-3).all())  # std 1e-4: within 10 sigma of one mean
    best = head.sample(x, low_noise=True, generator=gen, mode="most_likely")
    expected = means[torch.arange(64), logits.argmax(dim=1)]
    torch.testing.assert_close(best, expected, atol=1e-3, rtol=0)


def test_sampled_modes_follow_the_mixing_weights():
    head = fixed_head()
    x = torch.tensor([[0.5, -1.0]]).expand(20000, IN)
    means, _, logits = head.params(x[:1])
    sample = head.sample(x, low_noise=True, generator=torch.Generator().manual_seed(2))
    picked = (sample[:, None, :] - means).abs().amax(dim=2).argmin(dim=1)
    freq = torch.bincount(picked, minlength=K).float() / len(x)
    torch.testing.assert_close(freq, torch.softmax(logits[0], 0), atol=0.015, rtol=0)


def test_sampling_is_reproducible_with_a_generator():
    head = fixed_head()
    x = torch.randn(16, IN)
    for low_noise in (True, False):
        a = head.sample(x, low_noise, generator=torch.Generator().manual_seed(7))
        b = head.sample(x, low_noise, generator=torch.Generator().manual_seed(7))
        c = head.sample(x, low_noise, generator=torch.Generator().manual_seed(8))
        assert torch.equal(a, b)
        assert not torch.equal(a, c)


def test_full_noise_samples_have_the_predicted_spread():
    head = fixed_head()
    x = torch.tensor([[0.5, -1.0]]).expand(40000, IN)
    sample = head.sample(x, low_noise=False, generator=torch.Generator().manual_seed(3))
    dist = head.distribution(x[:1])
    torch.testing.assert_close(sample.mean(0), dist.mean[0], atol=0.02, rtol=0)
    torch.testing.assert_close(sample.var(0), dist.variance[0], atol=0.03, rtol=0.05)


def test_runs_in_float32_under_bf16_autocast():
    head = fixed_head()
    x = torch.randn(4, IN)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        got = head.log_prob(x, torch.zeros(4, A))
    assert got.dtype == torch.float32
    torch.testing.assert_close(got, head.log_prob(x, torch.zeros(4, A)))


def test_rejects_bad_arguments():
    with pytest.raises(ValueError):
        GMMHead(4, 2, modes=0)
    with pytest.raises(ValueError):
        GMMHead(4, 2, min_std=0.0)
    head = fixed_head()
    with pytest.raises(ValueError):
        head.sample(torch.zeros(1, IN), mode="mean")
    with pytest.raises(ValueError):
        head.log_prob(torch.zeros(1, IN), torch.zeros(1, A + 1))
