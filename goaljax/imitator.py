"""The imitator f(s, g) and its confidence c(s, g) (paper Sec. 4.2).

* Bayesian (Sec. 4.2.2, Eq. 6): MC dropout, dropout before every weight layer; c is the
  variance of D dropout networks' actions, averaged over action dimensions.
* Quantile (Sec. 4.2.1, Eqs. 4–5): three heads fitted at the 0.3, 0.5 and 0.8 quantiles
  with the pinball loss; c = |f_0.8 − f_0.3|; the median head is the imitator's action.
* none: no confidence (GoAL's random-query ablation, Table 7); f is a plain regressor.

Functions act on a batch of examples; ``Imitator`` holds the network and the choice.
"""

from __future__ import annotations

import dataclasses

import flax.linen as nn
import jax
import jax.numpy as jnp
import optax

QUANTILES = (0.3, 0.5, 0.8)


class Net(nn.Module):
    """4 weight layers (3 hidden × 256 ReLU), tanh output; ``n_out`` heads per action
    dimension (3 quantiles, else 1). ``masks``: one multiplier per weight layer's input
    (dropout before every weight layer, Sec. 4.2.2); None = deterministic pass."""

    hidden: int
    layers: int
    action_size: int
    n_out: int = 1

    @nn.compact
    def __call__(self, o, g, masks=None):
        x = jnp.concatenate([o, g], -1)
        for i in range(self.layers + 1):
            if masks is not None:
                x = x * masks[i]
            last = i == self.layers
            x = nn.Dense(self.action_size * self.n_out if last else self.hidden)(x)
            if not last:
                x = nn.relu(x)
        return jnp.tanh(x).reshape(x.shape[:-1] + (self.n_out, self.action_size))


def layer_widths(net: Net, in_size: int) -> list[int]:
    return [in_size] + [net.hidden] * net.layers


def dropout_masks(key, widths, batch_shape, p: float):
    """Inverted-dropout multipliers (keep prob 1−p, scaled by 1/(1−p)), one per layer."""
    keys = jax.random.split(key, len(widths))
    return [jax.random.bernoulli(k, 1.0 - p, batch_shape + (w,)).astype(jnp.float32) / (1.0 - p)
            for k, w in zip(keys, widths)]


def bayesian_confidence(net: Net, params, o, g, masks):
    """Eq. 6: c = E_j[(f^{d_j}(s,g) − p)²], p = E_j f^{d_j}; averaged over action dims.
    ``masks[l]``: (D, n, width_l), or (D, 1, width_l) for D networks shared by all n
    inputs (what the trainer uses: each mask d_j is one network). Returns (n,)."""
    out = jax.vmap(lambda m: net.apply(params, o, g, m)[..., 0, :])(masks)  # (D, n, A)
    return jnp.mean((out - out.mean(0)) ** 2, axis=(0, -1))


def quantile_confidence(q_out):
    """Sec. 4.2.1: c = |f_{0.8} − f_{0.3}|, averaged over action dims. q_out: (n, 3, A)."""
    return jnp.mean(jnp.abs(q_out[..., 2, :] - q_out[..., 0, :]), -1)


def pinball(err, q):
    """Eq. 5: ρ(ε, q) = q·ε if ε ≥ 0 else (q − 1)·ε, with ε = f − a as printed.
    (With ε = f − a the head fitted at q sits at the (1−q) quantile of a; we use ε = a − f
    in ``Imitator.loss`` so that head q is the q-quantile, which is what Sec. 4.2.1 means.)"""
    return jnp.where(err >= 0, q * err, (q - 1.0) * err)


def crossing_rate(q_out):
    """Fraction of (example, action dim) where the quantile heads are not ordered."""
    q3, q5, q8 = q_out[..., 0, :], q_out[..., 1, :], q_out[..., 2, :]
    return jnp.mean(((q3 > q5) | (q5 > q8)).astype(jnp.float32))


@dataclasses.dataclass(frozen=True)
class Imitator:
    """The network, its optimizer and confidence kind; inputs are normalized (o, g)."""

    net: Net
    tx: optax.GradientTransformation
    confidence: str  # "bayesian" | "quantile" | "none"
    dropout: float  # of the D networks that score the Bayesian confidence
    num_masks: int
    train_dropout: float  # while the imitator is fitted (MC dropout needs it; the others default to 0)

    @staticmethod
    def make(confidence: str, hidden: int, layers: int, action_size: int, lr: float, dropout: float,
             num_masks: int, train_dropout: float) -> "Imitator":
        n_out = len(QUANTILES) if confidence == "quantile" else 1
        return Imitator(Net(hidden, layers, action_size, n_out), optax.adam(lr), confidence, dropout, num_masks,
                        train_dropout)

    def init(self, key, obs_size: int, goal_size: int):
        return self.net.init(key, jnp.zeros((1, obs_size)), jnp.zeros((1, goal_size)))

    def act(self, params, no, ng):
        """f(s, g): the deterministic pass (the median head for quantiles)."""
        out = self.net.apply(params, no, ng)
        return out[..., 1, :] if self.confidence == "quantile" else out[..., 0, :]

    def loss(self, params, no, ng, a, key):
        masks = None
        if self.train_dropout > 0:  # MC dropout: fitted with its dropout on
            masks = dropout_masks(key, layer_widths(self.net, no.shape[-1] + ng.shape[-1]), no.shape[:-1],
                                  self.train_dropout)
        out = self.net.apply(params, no, ng, masks)
        if self.confidence == "quantile":  # Eq. 4, the three heads fitted jointly
            qs = jnp.asarray(QUANTILES)[:, None]
            return jnp.mean(pinball(a[..., None, :] - out, qs))
        return jnp.mean((out[..., 0, :] - a) ** 2)

    def confidence_of(self, params, no, ng, key):
        """c(s, g) for a flat batch: (n,), and the quantile crossing rate (0 otherwise)."""
        if self.confidence == "bayesian":
            widths = layer_widths(self.net, no.shape[-1] + ng.shape[-1])
            # D dropout networks, the same D for every (s, g): Eq. 6's set of masks
            masks = dropout_masks(key, widths, (self.num_masks, 1), self.dropout)
            return bayesian_confidence(self.net, params, no, ng, masks), jnp.zeros(())
        if self.confidence == "quantile":
            out = self.net.apply(params, no, ng)
            return quantile_confidence(out), crossing_rate(out)
        return jax.random.uniform(key, (no.shape[0],)), jnp.zeros(())  # none: random order
