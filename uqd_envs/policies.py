"""Flat genotypes as controllers: the MLP policy layout of the Walker and Ant tasks.

See docs/methodology.md: Tasks.

An :class:`MLPPolicy` with layer sizes ``(n_0, n_1, ..., n_L)`` reads a flat genotype as, layer
by layer, the weights ``W_l`` of shape ``(n_{l-1}, n_l)`` flattened row-major and then the biases
``b_l`` of shape ``(n_l,)``. Hidden layers use ReLU, the output layer tanh (QDax's policies).
The initial population has lecun-uniform weights (``U(+-sqrt(3 / fan_in))``) and zero biases.

| task | layers | genes |
|---|---|---|
| Walker | 17 -> 8 -> 6 | 198 |
| Ant | 27 -> 8 -> 8 | 296 |
| closed-loop Hexapod | 48 -> 8 -> 18 (outputs scaled to the joint ranges) | 554 |
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from uqd_envs import validation

__all__ = ["MLPPolicy"]


@dataclasses.dataclass(frozen=True)
class MLPPolicy:
    """A fully connected policy read from a flat genotype.

    Attributes:
        layer_sizes: ``(observation size, hidden sizes..., action size)``.
    """

    layer_sizes: tuple[int, ...]

    def __post_init__(self) -> None:
        sizes = tuple(self.layer_sizes)
        if len(sizes) < 2:
            raise ValueError(f"layer_sizes needs at least an input and an output, got {sizes!r}")
        for size in sizes:
            validation.check_int("layer_sizes", size)
        object.__setattr__(self, "layer_sizes", sizes)

    @property
    def shapes(self) -> tuple[tuple[tuple[int, int], tuple[int]], ...]:
        """``((W_1 shape, b_1 shape), ...)``."""
        pairs = zip(self.layer_sizes[:-1], self.layer_sizes[1:], strict=True)
        return tuple(((fan_in, fan_out), (fan_out,)) for fan_in, fan_out in pairs)

    @property
    def num_params(self) -> int:
        """Genes of the flat genotype."""
        return sum(a * b + b for (a, b), _ in self.shapes)

    def unflatten(self, params: jax.Array) -> list[tuple[jax.Array, jax.Array]]:
        """``(G,)`` genotype -> ``[(W_1, b_1), ...]`` (traceable; no checks)."""
        layers, offset = [], 0
        for (fan_in, fan_out), _ in self.shapes:
            weights = params[offset : offset + fan_in * fan_out].reshape(fan_in, fan_out)
            offset += fan_in * fan_out
            biases = params[offset : offset + fan_out]
            offset += fan_out
            layers.append((weights, biases))
        return layers

    def flatten(self, layers: list[tuple[jax.Array, jax.Array]]) -> jax.Array:
        """The inverse of :meth:`unflatten`."""
        parts = [jnp.concatenate([w.reshape(-1), b.reshape(-1)]) for w, b in layers]
        return jnp.concatenate(parts).astype(jnp.float32)

    def apply(self, params: jax.Array, observation: jax.Array) -> jax.Array:
        """The action of one genotype ``(G,)`` for one observation ``(n_0,)`` (traceable)."""
        return self.apply_layers(self.unflatten(params), observation)

    @staticmethod
    def apply_layers(
        layers: list[tuple[jax.Array, jax.Array]], observation: jax.Array
    ) -> jax.Array:
        """:meth:`apply` on already unflattened layers (unflatten once, outside a rollout loop)."""
        x = observation
        for index, (weights, biases) in enumerate(layers):
            x = x @ weights + biases
            x = jnp.tanh(x) if index == len(layers) - 1 else jax.nn.relu(x)
        return x

    def batch_on_host(
        self, params: np.ndarray, action_scale: np.ndarray | None = None
    ) -> Callable[[np.ndarray], np.ndarray]:
        """The batched policy of ``(B, G)`` genotypes as a numpy function (host backends).

        Args:
            params: ``(B, G)`` genotypes.
            action_scale: ``(n_last,)`` factors of the tanh outputs, in float32 (as on Brax),
                or ``None``.

        Returns:
            ``act(observations, rows=None) -> actions``: the actions ``(n, n_last)`` of the
            genotypes ``rows`` (all ``B`` by default) for observations ``(n, n_0)``, computed
            in float32 as on Brax.
        """
        params = np.asarray(params, np.float32)
        layers, offset = [], 0
        for (fan_in, fan_out), _ in self.shapes:
            weights = params[:, offset : offset + fan_in * fan_out].reshape(-1, fan_in, fan_out)
            offset += fan_in * fan_out
            layers.append((weights, params[:, offset : offset + fan_out]))
            offset += fan_out

        gathered: dict[str, Any] = {"rows": None, "layers": layers}
        scale = None if action_scale is None else np.asarray(action_scale, np.float32)

        def act(observations: np.ndarray, rows: np.ndarray | None = None) -> np.ndarray:
            x = np.asarray(observations, np.float32)
            chosen = layers
            if rows is not None:  # the rows' weights, gathered again only for a new rows array
                if gathered["rows"] is not rows:
                    gathered["rows"] = rows
                    gathered["layers"] = [(w[rows], b[rows]) for w, b in layers]
                chosen = gathered["layers"]
            *hidden, (last_weights, last_biases) = chosen
            for weights, biases in hidden:
                x = np.matmul(x[:, None, :], weights)[:, 0]
                x += biases
                np.maximum(x, 0.0, out=x)
            x = np.matmul(x[:, None, :], last_weights)[:, 0]
            x += last_biases
            np.tanh(x, out=x)
            if scale is not None:
                x *= scale
            return x

        return act

    def init(self, key: jax.Array, n: int) -> jax.Array:
        """``n`` genotypes with lecun-uniform weights and zero biases, float32 ``(n, G)``."""
        key = validation.as_key("key", key)
        n = validation.check_int("n", n)
        parts = []
        for layer_key, ((fan_in, fan_out), _) in zip(
            jax.random.split(key, len(self.shapes)), self.shapes, strict=True
        ):
            limit = math.sqrt(3.0 / fan_in)
            weights = jax.random.uniform(
                layer_key, (n, fan_in * fan_out), jnp.float32, minval=-limit, maxval=limit
            )
            parts += [weights, jnp.zeros((n, fan_out), jnp.float32)]
        return jnp.concatenate(parts, axis=1)
