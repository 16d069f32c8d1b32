"""Jacobians of MixFS's predicted next features, with torch.func, for one run."""

import torch
from torch.func import functional_call, jacrev

from mixfs_torch.features import NGnet
from mixfs_torch.models import MixFS

features = NGnet.grid(1, [4, 4], low=[-1.0, -1.0], high=[1.0, 1.0], noise=0.0)  # K = 16
model = MixFS(features, n_actions=4, alpha=0.1)
with torch.no_grad():  # parameters as if learned
    for p in model.parameters():
        p.copy_(0.1 * torch.randn(p.shape, generator=torch.Generator().manual_seed(0),
                                  dtype=p.dtype))
x = torch.tensor([[0.2, -0.4]], dtype=torch.float64)  # [R = 1, D = 2]
action = torch.tensor([2])


def next_features(params, state):
    """f_a(phi(x), x) with the given parameters: [1, K]."""
    return functional_call(model, params, (features(state), state, action))


params = dict(model.named_parameters())  # dF, W, d
by_parameter = jacrev(next_features)(params, x)  # {name: [1, K, *shape]}
by_state = jacrev(next_features, argnums=1)(params, x)  # [1, K, 1, D]
print({name: tuple(j.shape) for name, j in by_parameter.items()}, tuple(by_state.shape))
