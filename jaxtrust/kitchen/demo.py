"""A scripted demo episode: two rule-based cooks, printed and written as a GIF."""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxtrust.kitchen import env, render
from jaxtrust.kitchen.constants import Event
from jaxtrust.kitchen.layout import load
from jaxtrust.kitchen.partners import REGISTRY


def rollout(params, policies: tuple[str, str], steps: int, key=None):
    """Roll out two registered policies in one jitted scan: (states [T], rewards [T],
    events)."""
    fns = [REGISTRY[name].policy for name in policies]
    key = jax.random.key(0) if key is None else key

    def body(carry, k):
        state = carry
        k0, k1, ke = jax.random.split(k, 3)
        actions = jnp.stack(
            [fns[0](k0, state, params, 0), fns[1](k1, state, params, 1)]
        )
        _, nxt, reward, _, info = env.step(ke, state, actions, params)
        return nxt, (nxt, reward[0], info["events"])

    _, state = env.reset(key, params)
    _, (states, rewards, events) = jax.jit(lambda s, ks: jax.lax.scan(body, s, ks))(
        state, jax.random.split(key, steps)
    )
    return states, rewards, events


def run_demo(
    layout: str,
    out: Path,
    steps: int | None = None,
    policies=("make_clean_salad_alone", "make_clean_salad_alone"),
) -> dict:
    """Play one episode, print a few frames and totals, write out/episode.gif."""
    lay = load(layout)
    params = env.make_params(lay)
    steps = steps or lay.max_steps
    states, rewards, events = rollout(params, policies, steps)
    frames = render.unstack(states, steps)
    counts = np.asarray(env.event_counts(events)).sum(0)  # [2, E]
    for t in (0, steps // 4, steps // 2, steps - 1):
        print(render.render_text(frames[t], lay), "\n")
    summary = {
        "layout": lay.name,
        "steps": steps,
        "policies": list(policies),
        "team_return": float(np.asarray(rewards).sum()),
        "salads_delivered": [int(c) for c in counts[:, Event.DELIVER_OK]],
        "wrong_deliveries": [int(c) for c in counts[:, Event.DELIVER_WRONG]],
    }
    gif = render.write_episode(frames[: min(steps, 120)], lay, out / "episode.gif")
    summary["gif"] = str(gif)
    return summary
