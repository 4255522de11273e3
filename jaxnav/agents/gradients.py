"""One gradient step of a loss, shared by every network and optimiser of the algorithms.

`gradient_update_fn(loss_fn, optimizer, has_aux)` is the value_and_grad -> optimiser update ->
apply_updates sequence (after brax's `training/gradients.py`), pure and jittable.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import optax

from jaxnav.types import Params


def gradient_update_fn(
    loss_fn: Callable[..., Any], optimizer: optax.GradientTransformation, has_aux: bool = False
) -> Callable[..., tuple[Any, Params, optax.OptState]]:
    """`update(params, opt_state, *args) -> (value, new_params, new_opt_state)`.

    `value` is what `loss_fn(params, *args)` returns: the scalar loss, or (loss, aux) when
    `has_aux`. The gradient is taken with respect to `params` only; `optimizer.update` receives
    the current `params` (for weight decay and the like).
    """
    value_and_grad = jax.value_and_grad(loss_fn, has_aux=has_aux)

    def update(
        params: Params, opt_state: optax.OptState, *args: Any
    ) -> tuple[Any, Params, optax.OptState]:
        """One step: gradient of the loss at `params`, optimiser update, new parameters."""
        value, grads = value_and_grad(params, *args)
        updates, new_opt_state = optimizer.update(grads, opt_state, params)
        return value, optax.apply_updates(params, updates), new_opt_state

    return update
