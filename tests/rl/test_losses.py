"""GAE against a numpy reference loop; ppo_loss against hand-computed values."""

import jax.numpy as jnp
import numpy as np
import pytest

from jaxtrust.rl.losses import Batch, compute_gae, ppo_loss


def gae_reference(
    rewards, values, dones, last_value, gamma, lam, truncated=None, boot=None
):
    """Plain numpy GAE loop over time (SB3 convention, per trailing index)."""
    T = rewards.shape[0]
    adv = np.zeros_like(rewards)
    last = np.zeros_like(last_value)
    for t in reversed(range(T)):
        next_v = last_value if t == T - 1 else values[t + 1]
        nd = 1.0 - dones[t]
        r = rewards[t] + (
            gamma * truncated[t] * boot[t] if truncated is not None else 0.0
        )
        delta = r + gamma * next_v * nd - values[t]
        last = delta + gamma * lam * nd * last
        adv[t] = last
    return adv, adv + values


@pytest.mark.parametrize("bootstrap", [False, True])
def test_gae_matches_numpy(bootstrap):
    rng = np.random.default_rng(0)
    T, E, A = 17, 5, 2
    rewards = rng.normal(size=(T, E, A)).astype(np.float32)
    values = rng.normal(size=(T, E, A)).astype(np.float32)
    dones = rng.random((T, E, A)) < 0.2
    truncated = dones & (rng.random((T, E, A)) < 0.5)
    boot = rng.normal(size=(T, E, A)).astype(np.float32)
    last = rng.normal(size=(E, A)).astype(np.float32)
    kw = dict(truncated=truncated, bootstrap_value=boot) if bootstrap else {}
    adv, tgt = compute_gae(rewards, values, dones, last, 0.95, 0.9, **kw)
    ref_adv, ref_tgt = gae_reference(
        rewards,
        values,
        dones.astype(np.float32),
        last,
        0.95,
        0.9,
        truncated.astype(np.float32) if bootstrap else None,
        boot,
    )
    np.testing.assert_allclose(adv, ref_adv, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(tgt, ref_tgt, rtol=1e-5, atol=1e-5)


def test_gae_hand_case():
    # T=2, gamma=0.5, lam=1: r=[1, 2], V=[0.5, 1], done=[0, 1], last=10 (ignored: done
    # at t=1)
    # delta1 = 2 - 1 = 1 ; A1 = 1
    # delta0 = 1 + 0.5*1 - 0.5 = 1 ; A0 = 1 + 0.5*1*1 = 1.5
    adv, tgt = compute_gae(
        jnp.array([1.0, 2.0]),
        jnp.array([0.5, 1.0]),
        jnp.array([0, 1]),
        jnp.array(10.0),
        0.5,
        1.0,
    )
    np.testing.assert_allclose(adv, [1.5, 1.0])
    np.testing.assert_allclose(tgt, [2.0, 2.0])
    # with truncation at t=1 and V(final)=4: delta1 = 2 + 0.5*4 - 1 = 3 ;
    # A0 = 1 + 0.5*3 = 2.5
    adv, _ = compute_gae(
        jnp.array([1.0, 2.0]),
        jnp.array([0.5, 1.0]),
        jnp.array([0, 1]),
        jnp.array(10.0),
        0.5,
        1.0,
        truncated=jnp.array([False, True]),
        bootstrap_value=jnp.array([0.0, 4.0]),
    )
    np.testing.assert_allclose(adv, [2.5, 3.0])


def _fixed_apply(logits, values):
    """apply_fn ignoring params scaling: logits = params * table."""
    return lambda params, obs: (params * logits, params * values)


def test_ppo_loss_hand_computed():
    # 2 actions, uniform logits -> pi(a) = 0.5, logp = log 0.5, entropy = log 2 each
    # sample.
    logits = jnp.zeros((3, 2))
    new_v = jnp.array([1.0, 0.0, 2.0])
    apply_fn = _fixed_apply(logits, new_v)
    # old log probs chosen so ratio = pi/pi_old = [1.0, 2.0, 0.5]
    old_lp = jnp.log(jnp.array([0.5, 0.25, 1.0]))
    adv = jnp.array([1.0, -1.0, 2.0])
    batch = Batch(
        obs=jnp.zeros((3, 1)),
        actions=jnp.array([0, 1, 0]),
        log_probs=old_lp,
        values=jnp.array([0.0, 0.0, 0.0]),
        advantages=adv,
        targets=jnp.array([1.5, 1.0, 2.0]),
    )
    eps, vf, ent = 0.2, 0.5, 0.01
    total, aux = ppo_loss(
        1.0, apply_fn, batch, eps, vf, ent, False, normalize_advantages=False
    )
    # pg terms min(r A, clip(r) A):
    # [min(1,1)=1, min(-2,-1.2)=-2, min(1.0, 0.8*2=1.6)=1.0]
    # pg_loss = -(1 - 2 + 1)/3 = 0
    np.testing.assert_allclose(aux["pg_loss"], 0.0, atol=1e-6)
    # v_loss = mean((1-1.5)^2, (0-1)^2, (2-2)^2) = (0.25 + 1 + 0)/3
    np.testing.assert_allclose(aux["v_loss"], 1.25 / 3, rtol=1e-6)
    np.testing.assert_allclose(aux["entropy"], np.log(2.0), rtol=1e-6)
    # approx_kl = mean((r-1) - log r) = (0 + (1 - log 2) + (-0.5 + log 2)) / 3 = 0.5/3
    np.testing.assert_allclose(aux["approx_kl"], 0.5 / 3, rtol=1e-5)
    # |r-1| > 0.2 for samples 2 and 3
    np.testing.assert_allclose(aux["clip_frac"], 2 / 3, rtol=1e-6)
    np.testing.assert_allclose(
        total, 0.0 + vf * 1.25 / 3 - ent * np.log(2.0), rtol=1e-6
    )

    # value clipping: V_old = 0, eps 0.2 -> V_clip = [0.2, 0, 0.2];
    # clipped errors [(0.2-1.5)^2=1.69, 1, (0.2-2)^2=3.24]; max with [0.25, 1, 0]
    # -> [1.69, 1, 3.24]
    _, aux_c = ppo_loss(
        1.0, apply_fn, batch, eps, vf, ent, True, normalize_advantages=False
    )
    np.testing.assert_allclose(aux_c["v_loss"], (1.69 + 1.0 + 3.24) / 3, rtol=1e-5)

    # advantage normalisation: adv [1,-1,2] -> mean 2/3, std sqrt(14/9) (ddof 0)
    n = (np.array([1.0, -1.0, 2.0]) - 2 / 3) / np.sqrt(14 / 9)
    r = np.array([1.0, 2.0, 0.5])
    ref = -np.mean(np.minimum(r * n, np.clip(r, 0.8, 1.2) * n))
    _, aux_n = ppo_loss(1.0, apply_fn, batch, eps, vf, ent, False)
    np.testing.assert_allclose(aux_n["pg_loss"], ref, rtol=1e-5)
