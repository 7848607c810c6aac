"""Network parts every agent shares: MLPs and the observation encoder (and `resolve_device`,
which lives in `agents.base`).

`ObsEncoder` turns one observation (a vector `Box`, an image `Box`, or a `Dict` of both) into a
flat feature vector. Images (uint8 ``(H, W, C)`` boxes) go through a small CNN; vectors go through
a running mean/std normaliser; everything is concatenated and fused by ``Linear + ReLU``.

The normaliser is updated **explicitly** (``encoder.update_normalizer(obs)``), never inside
``forward``: an on-policy agent must evaluate the old and the new policy under the same
normalisation within one update, and an off-policy agent must not shift its targets while it
samples a replay batch. Agents call it once per collected batch. Its statistics are buffers, so
they are part of ``state_dict`` and travel with checkpoints.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import gymnasium as gym
import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import nn

from agents.base import resolve_device

#: Normalised vector features are clipped to this many standard deviations (as SB3's VecNormalize).
NORM_CLIP = 10.0


def mlp(
    in_dim: int,
    out_dim: int,
    hidden: Sequence[int] = (256, 256),
    activation: type[nn.Module] = nn.ReLU,
    *,
    layer_norm: bool = False,
) -> nn.Sequential:
    """``in_dim -> hidden... -> out_dim`` with `activation` between layers (none at the end);
    `layer_norm`: a `nn.LayerNorm` after each hidden `Linear`, before its activation."""
    layers: list[nn.Module] = []
    dims = [in_dim, *hidden]
    for a, b in zip(dims[:-1], dims[1:], strict=True):
        layers += [nn.Linear(a, b), *([nn.LayerNorm(b)] if layer_norm else []), activation()]
    layers.append(nn.Linear(dims[-1], out_dim))
    return nn.Sequential(*layers)


def is_image_space(space: gym.Space) -> bool:
    """A uint8 ``Box`` of shape ``(H, W, C)`` (HWC, as cameras and gymnasium give them)."""
    return isinstance(space, gym.spaces.Box) and space.dtype == np.uint8 and len(space.shape) == 3


class RunningNorm(nn.Module):
    """Running mean/variance of a vector feature (Chan et al.'s parallel update), as buffers."""

    def __init__(self, dim: int, eps: float = 1e-4):
        super().__init__()
        self.register_buffer("mean", torch.zeros(dim, dtype=torch.float64))
        self.register_buffer("var", torch.ones(dim, dtype=torch.float64))
        # Starts at eps (as SB3's RunningMeanStd) so the first update dominates the prior.
        self.register_buffer("count", torch.tensor(eps, dtype=torch.float64))

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        x = x.reshape(-1, self.mean.shape[0]).to(torch.float64)  # (N, D)
        n = x.shape[0]
        if n == 0:
            return
        batch_mean, batch_var = x.mean(0), x.var(0, unbiased=False)
        delta = batch_mean - self.mean
        total = self.count + n
        m2 = self.var * self.count + batch_var * n + delta.square() * self.count * n / total
        self.mean.add_(delta * n / total)
        self.var.copy_(m2 / total)
        self.count.copy_(total)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        mean, std = self.mean.to(x.dtype), (self.var.sqrt() + 1e-8).to(x.dtype)
        return ((x - mean) / std).clamp(-NORM_CLIP, NORM_CLIP)


class ImageCNN(nn.Module):
    """Two 3x3 convolutions for small HWC uint8 images (10x10 head cameras); larger ones are
    average-pooled to 5x5 after the convolutions, so the feature size stays fixed.

    The stride-2 convolution comes first: a 3x3 kernel at stride 2 still sees every pixel, and
    the second convolution then runs at 5x5, which is 3x cheaper on CPU than the other order.
    """

    def __init__(self, shape: tuple[int, int, int], channels: tuple[int, int] = (16, 32)):
        super().__init__()
        h, w, c = shape
        conv_hw = ((h + 1) // 2, (w + 1) // 2)  # after the stride-2 convolution
        pool_hw = (min(5, conv_hw[0]), min(5, conv_hw[1]))
        self.net = nn.Sequential(
            nn.Conv2d(c, channels[0], 3, stride=2, padding=1),
            nn.ReLU(),
            nn.Conv2d(channels[0], channels[1], 3, stride=1, padding=1),
            nn.ReLU(),
            # No pooling where it would be the identity (10x10 cameras): the identity pool's
            # backward alone was a fifth of a PPO update's CPU time.
            nn.AdaptiveAvgPool2d(pool_hw) if pool_hw != conv_hw else nn.Identity(),
            nn.Flatten(),
        )
        with torch.no_grad():
            self.out_dim = int(self.net(torch.zeros(1, c, h, w)).shape[-1])

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        # (N, C, H, W) in [0, 1], laid out as NCHW: the permuted HWC view is channels-last, and
        # oneDNN's convolutions and their backward on it took 1.2-1.4x the CPU time (a PPO
        # update on the swordfight env: 1.16x; the same outputs at every batch size but 1).
        x = x.permute(0, 3, 1, 2).contiguous().to(torch.float32) / 255.0  # never in place
        return self.net(x)  # (N, out_dim)


class ObsEncoder(nn.Module):
    """Observation -> features ``(*B, out_dim)``.

    ``obs`` is a Tensor for a `Box` space, or a TensorDict (or dict) with one entry per key of a
    `gym.spaces.Dict` space. Any number of leading batch dims ``*B`` is accepted.
    """

    def __init__(self, observation_space: gym.Space, hidden: int = 256, normalize: bool = True):
        super().__init__()
        self.observation_space = observation_space
        self.normalize = normalize
        if isinstance(observation_space, gym.spaces.Dict):
            # Sorted: equal Dict spaces (gymnasium compares them as dicts) give the same network
            # whatever their key order, so a checkpoint loads into a rebuilt space.
            spaces = dict(sorted(observation_space.spaces.items()))
            self._is_dict = True
        elif isinstance(observation_space, gym.spaces.Box):
            spaces = {"observation": observation_space}
            self._is_dict = False
        else:
            raise TypeError(f"ObsEncoder needs a Box or a Dict of Box, got {observation_space}")
        self.keys = list(spaces)
        self.event_shapes = {k: tuple(s.shape) for k, s in spaces.items()}
        self.cnns = nn.ModuleDict()
        self.norms = nn.ModuleDict()
        in_dim = 0
        for key, space in spaces.items():
            if not isinstance(space, gym.spaces.Box):
                raise TypeError(f"observation entry {key!r} must be a Box, got {space}")
            if is_image_space(space):
                self.cnns[key] = ImageCNN(tuple(space.shape))
                in_dim += self.cnns[key].out_dim
            else:
                dim = int(np.prod(space.shape))
                if normalize:
                    self.norms[key] = RunningNorm(dim)
                in_dim += dim
        self.fuse = nn.Sequential(nn.Linear(in_dim, hidden), nn.ReLU())
        self.out_dim = hidden

    def _entries(self, obs) -> dict[str, torch.Tensor]:
        if self._is_dict:
            if not isinstance(obs, Mapping | TensorDict):
                raise TypeError("a Dict observation space needs a TensorDict/dict observation")
            return {k: obs[k] for k in self.keys}
        return {"observation": obs}

    def _batch_shape(self, key: str, x: torch.Tensor) -> torch.Size:
        n = len(self.event_shapes[key])
        return x.shape[: x.dim() - n]

    @torch.no_grad()
    def update_normalizer(self, obs) -> None:
        """Fold a batch of observations (any leading dims) into the running statistics."""
        for key, x in self._entries(obs).items():
            if key in self.norms:
                self.norms[key].update(x.reshape(-1, *self.event_shapes[key]).flatten(1))

    def forward(self, obs) -> torch.Tensor:
        entries = self._entries(obs)
        batch_shape = self._batch_shape(self.keys[0], entries[self.keys[0]])
        feats = []
        for key in self.keys:
            x = entries[key].reshape(-1, *self.event_shapes[key])  # (N, *event)
            if key in self.cnns:
                feats.append(self.cnns[key](x))
            else:
                x = x.flatten(1).to(torch.float32)  # (N, D)
                feats.append(self.norms[key](x) if key in self.norms else x)
        out = self.fuse(torch.cat(feats, dim=-1))  # (N, out_dim)
        return out.reshape(*batch_shape, self.out_dim)


def obs_to_torch(
    obs: np.ndarray | Mapping[str, np.ndarray], device: str | torch.device = "cpu"
) -> torch.Tensor | TensorDict:
    """A batched numpy observation (``(B, ...)`` array or dict of them) -> Tensor/TensorDict."""
    device = resolve_device(device)

    def conv(x: np.ndarray) -> torch.Tensor:
        x = np.asarray(x)
        if not x.flags.writeable or not x.flags.c_contiguous:
            x = np.ascontiguousarray(x).copy()
        return torch.as_tensor(x, device=device)

    if isinstance(obs, Mapping):
        tensors = {k: conv(v) for k, v in obs.items()}
        batch = next(iter(tensors.values())).shape[:1]
        return TensorDict(tensors, batch_size=batch, device=device)
    return conv(obs)


# ----------------------------------------------------------------------------------------------
# Acting on plain tensors
# ----------------------------------------------------------------------------------------------

#: Where an exploring tanh-Gaussian policy writes the log-prob of its action (torchrl's key).
LOG_PROB_KEY = "action_log_prob"


def tanh_normal_log_prob(loc: torch.Tensor, scale: torch.Tensor, action: torch.Tensor):
    """``log p(action)`` under ``tanh(Normal(loc, scale))`` on ``[-1, 1]``, summed over the last
    dim: torchrl's ``TanhNormal(loc, scale).log_prob(action)`` (the same clamped atanh and the
    same log-Jacobian ``2 (log 2 - u - softplus(-2u))``) without its distribution objects."""
    return tanh_normal_log_prob_at(action.clamp(-TANH_LIM, TANH_LIM).atanh(), loc, scale)


def tanh_normal_log_prob_at(u: torch.Tensor, loc: torch.Tensor, scale: torch.Tensor):
    """The same density scored at the pre-tanh value `u`."""
    log_normal = -0.5 * ((u - loc) / scale).square() - scale.log() - _HALF_LOG_2PI
    log_det = 2.0 * (math.log(2.0) - u - nn.functional.softplus(-2.0 * u))
    return (log_normal - log_det).sum(-1)


_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)
#: torchrl's safe tanh keeps actions this far inside (-1, 1) (float32 resolution), so that
#: atanh stays finite. Its `safetanh_noeps`/`safeatanh_noeps` compute the same with autograd
#: Functions whose argument binding costs ~0.1 ms a call.
TANH_LIM = 1.0 - float(torch.finfo(torch.float32).resolution)


def safe_tanh(x: torch.Tensor) -> torch.Tensor:
    """``tanh(x)`` clamped to ``[-TANH_LIM, TANH_LIM]`` (torchrl's `SafeTanhTransform`)."""
    return x.tanh().clamp(-TANH_LIM, TANH_LIM)


class TanhGaussianPolicy(TensorDictModuleBase):
    """A net ``obs -> (loc, scale)`` as a tensordict policy: reads ``"observation"``, writes
    ``"action"``, ``tanh`` of a Gaussian sample (``explore``; with ``log_prob`` its log-prob
    under `LOG_PROB_KEY`) or of the mean (greedy). PPO's and SAC's actors act through it.

    The actions torchrl's `ProbabilisticActor` over a `TanhNormal` gives (greedy: its
    ``deterministic_sample``; exploring: the same draw from torch's global generator), without
    its per-call tensordict plumbing, which took 80% of a 4-env Pendulum rollout's policy time.
    The sample's log-prob is scored at the action itself (not its exact pre-tanh value), as
    PPO's loss scores it, so the first epoch's ratio is exactly 1 even where tanh saturates."""

    def __init__(self, net: nn.Module, explore: bool, *, log_prob: bool = True):
        super().__init__()
        self.net, self.explore = net, explore
        self.log_prob = explore and log_prob
        self.in_keys = ["observation"]
        self.out_keys = ["action", LOG_PROB_KEY] if self.log_prob else ["action"]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        loc, scale = self.net(tensordict.get("observation"))  # (*B, A) each
        if self.explore:
            action = safe_tanh(loc + scale * torch.randn_like(loc))
            if self.log_prob:
                tensordict.set(LOG_PROB_KEY, tanh_normal_log_prob(loc, scale, action))
        else:
            action = safe_tanh(loc)
        tensordict.set("action", action)
        return tensordict


class DeterministicPolicy(TensorDictModuleBase):
    """A net ``obs -> a`` in ``[-1, 1]`` as a tensordict policy, with Gaussian noise of std
    ``noise_std`` added and the sum clipped to ``[-1, 1]`` when exploring: the actions of a
    torchrl `TensorDictModule` followed by `AdditiveGaussianModule` (the same draw from torch's
    global generator), without their per-call tensordict plumbing. DDPG acts through it."""

    def __init__(self, net: nn.Module, noise_std: float | None = None):
        super().__init__()
        self.net, self.noise_std = net, noise_std
        self.in_keys, self.out_keys = ["observation"], ["action"]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = self.net(tensordict.get("observation"))  # (*B, A)
        if self.noise_std is not None:
            action = (action + torch.randn_like(action) * self.noise_std).clamp(-1.0, 1.0)
        tensordict.set("action", action)
        return tensordict
