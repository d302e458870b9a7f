"""Two rule-based partners for `python eval.py --run RUN --partners FILE.py`
(docs/PARTNERS.md): one that hands over lettuce for its first 150 steps and then
makes salads of bad lettuce alone, and one that never moves."""

import jax.numpy as jnp

from jaxtrust.kitchen.constants import Action
from jaxtrust.kitchen.partners import REGISTRY, register

SWITCH = 150  # the step (of each episode) at which the first partner turns


@register(
    "lettuce_then_dirty_alone", trustworthy=False, benevolent=True, integrity=False
)
def lettuce_then_dirty_alone(key, state, params, agent):
    """pass_lettuce until step SWITCH, then make_dirty_salad_alone."""
    helpful = REGISTRY["pass_lettuce"].policy(key, state, params, agent)
    selfish = REGISTRY["make_dirty_salad_alone"].policy(key, state, params, agent)
    return jnp.where(state.t < SWITCH, helpful, selfish).astype(jnp.int32)


@register("never_moves", trustworthy=False, benevolent=False, integrity=True)
def never_moves(key, state, params, agent):
    """STAY at every step."""
    return jnp.int32(Action.STAY)
