"""Stage 'coin_partners': train the four B/I profiles of the coin game in one vmapped
program, save them, and check the eight members' traits (ability and feints applied).
With the repeated game's scripted partners (``coins.partners``, repeated.py) there is
nothing to train: the stage checks their traits round by round and records them."""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxtrust.coins import game, repeated
from jaxtrust.coins import population as pop_mod
from jaxtrust.coins.population import (
    EGO,
    PARTNER,
    EgoMode,
    PartnerPopulation,
    TrainParams,
)
from jaxtrust.coins.presets import CoinConfig
from jaxtrust.rl import checkpoint
from jaxtrust.rl.ppo import make_train
from jaxtrust.rl.runner import Built, Program, Stage, digest, train_stage
from jaxtrust.trust.population import Member

STAGE = "coin_partners"


def coin_config(cfg_like) -> CoinConfig:
    """A CoinConfig, or the `.coins` CoinConfig of a larger run config."""
    return cfg_like if isinstance(cfg_like, CoinConfig) else cfg_like.coins


def members(cfg_like) -> list[Member]:
    """The eight members of the config's partner population (coins.partner_set)."""
    if coin_config(cfg_like).partner_set == "repeated":
        return repeated.members()
    return pop_mod.members()


def belief_row(cfg_like):
    """info -> float32 [F]: the row the belief reads at a step (coins.belief_reads):
    the partner's features, and with "partner_and_ego" the ego's history flags."""
    if coin_config(cfg_like).belief_reads == "partner":
        return lambda info: info["partner_features"][PARTNER]
    return lambda info: jnp.concatenate(
        [info["partner_features"][PARTNER], info["history"][EGO]]
    )


def episode_steps(cfg_like) -> int:
    """Most steps of an episode: rounds x the round's step limit."""
    cfg = coin_config(cfg_like)
    return cfg.episode_steps(game.load(cfg.layout).max_steps)


def stream_steps(cfg_like) -> int:
    """Most steps a partner stays: partner_switch_episodes episodes of all rounds."""
    return coin_config(cfg_like).partner_switch_episodes * episode_steps(cfg_like)


def game_params(cfg: CoinConfig) -> game.CoinParams:
    """The compiled layout with the config's numbers (team reward for both agents)."""
    return game.make_params(cfg.layout, **cfg.game_overrides())


def train_params(cfg: CoinConfig) -> TrainParams:
    """TrainParams with a leading profile axis [len(PROFILES)]."""
    g = game_params(cfg)
    rows = []
    for prof in pop_mod.PROFILES:
        b, _ = pop_mod.benevolence_integrity(prof)
        rows.append(
            TrainParams(
                game=g,
                alpha=jnp.float32(cfg.alpha_high_b if b else cfg.alpha_low_b),
                beta=jnp.float32(cfg.beta_high_b if b else cfg.beta_low_b),
                decoy=jnp.int32(pop_mod.decoy_of(prof)),
                feint_steps=jnp.int32(cfg.feint_steps),
                ego_mode_probs=jnp.asarray(
                    [cfg.ego_own_prob, cfg.ego_steal_prob, cfg.ego_random_prob],
                    jnp.float32,
                ),
                ego_noise=jnp.float32(cfg.ego_noise),
            )
        )
    return jax.tree.map(lambda *xs: jnp.stack(xs), *rows)


def build(cfg: CoinConfig):
    """The partner stage's Program."""
    params = train_params(cfg)
    first = jax.tree.map(lambda x: x[0], params)
    env = pop_mod.PartnerTrainingEnv(obs_dim=game.obs_dim(first.game))
    init, chunk = make_train(cfg.ppo, env, first)
    n = len(pop_mod.PROFILES)
    keys = jax.random.split(jax.random.key(cfg.seed), n)
    v_init = jax.jit(jax.vmap(init))
    steps = cfg.ppo.updates_per_chunk * cfg.ppo.batch_size * n
    return Program(
        lambda: v_init(keys, params),
        jax.jit(jax.vmap(chunk)),
        cfg.ppo.num_chunks,
        steps,
    )


def _describe(metrics, horizon: int):
    """Metrics row and progress text: the partners' mean episode return over the chunk,
    reward per max_steps steps, and the last update's policy entropy."""
    rate = (
        np.asarray(metrics["mean_reward"])[..., 0].mean(axis=1) * horizon
    )  # [profiles]
    ret = np.asarray(metrics["episode_return"])[..., 0].mean(axis=1)  # chunk mean
    ent = np.asarray(metrics["entropy"])[:, -1, 0]
    row = {
        f"episode_return/{p}": round(float(ret[k]), 3)
        for k, p in enumerate(pop_mod.PROFILES)
    }
    row.update(
        {
            f"entropy/{p}": round(float(ent[k]), 3)
            for k, p in enumerate(pop_mod.PROFILES)
        }
    )
    row["reward_per_horizon"] = [round(float(x), 3) for x in rate]
    extra = " ".join(
        f"{p.replace('_', '')}:{ret[k]:.2f}" for k, p in enumerate(pop_mod.PROFILES)
    )
    return row, "partner return " + extra


def _build(cfg_like, run_dir: Path, resume: bool, log=print) -> Built:
    cfg = coin_config(cfg_like)
    if cfg.partner_set == "repeated":  # scripted: no chunk to run
        return Built(Program(lambda: jnp.zeros(()), None, 0, 0), None)
    horizon = int(game_params(cfg).max_steps)
    return Built(build(cfg), lambda m: _describe(m, horizon))


def _save_of(check_traits: bool | None):
    def save(cfg_like, run_dir: Path, carry, context, summary) -> dict:
        """Save the four profiles' policies; check the eight members' traits (unless
        check_traits, or else the run config's trait_check, is False)."""
        cfg = coin_config(cfg_like)
        if cfg.partner_set == "repeated":
            traits = repeated.trait_check(cfg, load_partners(cfg, run_dir))
            return dict(
                partners="repeated (scripted)",
                members=traits,
                final_mean_return={m["name"]: m["team_return"] for m in traits},
            )
        policy = jax.tree.map(lambda x: x[:, 0], carry.agents.params)  # [profiles]
        checkpoint.save(str(run_dir / "models" / STAGE), 0, policy)
        out = {"digest": digest(policy)}
        check = (
            getattr(cfg_like, "trait_check", True)
            if check_traits is None
            else check_traits
        )
        if check:
            traits = trait_check(cfg, population(cfg, policy))
            out.update(
                members=traits,
                final_mean_return={m["name"]: m["team_return"] for m in traits},
            )
        return out

    return save


SPEC = Stage(STAGE, _build, _save_of(None), reads=("seed", "coins"))


def train_partners(
    cfg_like,
    run_dir: Path,
    resume: bool = False,
    log=print,
    *,
    check_traits: bool = True,
) -> dict:
    """Train the four profiles, save them under run_dir/models/coin_partners, check the
    eight members' traits (unless check_traits is False); return the stage summary."""
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    spec = SPEC._replace(save=_save_of(check_traits))
    return train_stage(spec, cfg_like, run_dir, resume, log)


def population(cfg: CoinConfig, policy) -> PartnerPopulation:
    """The eight members over trained profile policies [len(PROFILES), ...]."""
    ms = pop_mod.members()
    return PartnerPopulation(
        policy=policy,
        profile=jnp.array([m.profile for m in ms], jnp.int32),
        high_ability=jnp.array([m.high_ability for m in ms]),
        decoy=jnp.array(
            [pop_mod.decoy_of(pop_mod.PROFILES[m.profile]) for m in ms], jnp.int32
        ),
        label=jnp.array([m.label for m in ms], jnp.int32),
        feint_steps=jnp.int32(cfg.feint_steps),
        low_ability_beta=jnp.float32(cfg.low_ability_beta),
        game=game_params(cfg),
        ppo=cfg.ppo,
    )


def load_partners(cfg_like, run_dir: Path):
    """The population of train_partners, ready for population.partner_action: the
    trained profiles it saved, or the repeated game's scripted strategies."""
    cfg = coin_config(cfg_like)
    if cfg.partner_set == "repeated":
        ms = repeated.members()
        return repeated.RepeatedPopulation(
            profile=jnp.array([m.profile for m in ms], jnp.int32),
            high_ability=jnp.array([m.high_ability for m in ms]),
            label=jnp.array([m.label for m in ms], jnp.int32),
            low_ability_beta=jnp.float32(cfg.low_ability_beta),
            logit_scale=jnp.float32(cfg.scripted_logit_scale),
            k_min=jnp.int32(cfg.deceiver_k_min),
            k_max=jnp.int32(cfg.deceiver_k_max),
            game=game_params(cfg),
        )
    like = jax.eval_shape(lambda: build(cfg).init().agents.params)
    like = jax.tree.map(lambda s: np.zeros((s.shape[0],) + s.shape[2:], s.dtype), like)
    policy = checkpoint.restore(str(Path(run_dir) / "models" / STAGE), 0, like)
    return population(cfg, policy)


def rollout(
    cfg: CoinConfig,
    pop: PartnerPopulation,
    episodes: int,
    seed: int = 1,
    ego_mode: int = EgoMode.OWN,
):
    """Every member plays `episodes` episodes beside the scripted ego (no noise):
    per-step records [M, episodes, T] (alive, team reward, partner's distances to the
    coins, collected [.., 2, 2], entropies), one jitted vmapped program."""
    params = game_params(cfg)
    steps = int(params.max_steps)

    def episode(m, key):
        k0, key = jax.random.split(key)
        obs, state = game.reset(k0, params)

        def body(carry, k):
            state, obs, alive = carry
            k_ego, k_p, k_env = jax.random.split(k, 3)
            a_ego = pop_mod.scripted_ego_action(k_ego, state, ego_mode, 0.0, params)
            a_p, ent, pent = pop.step(m, k_p, obs[PARTNER], state, state.t)
            d = params.dist[state.pos[PARTNER], state.coin_pos]  # [2 coins]
            obs, nxt, _, done, info = game.step(
                k_env, state, jnp.stack([a_ego, a_p]), params
            )
            rec = dict(
                alive=alive,
                team=info["team_reward"] * alive,
                dist=d,
                collected=info["collected"] & alive,
                ent=ent,
                pent=pent,
            )
            return (nxt, obs, alive & ~done), rec

        _, rec = jax.lax.scan(
            body, (state, obs, jnp.bool_(True)), jax.random.split(key, steps)
        )
        return rec

    n = len(pop_mod.members())
    keys = jax.random.split(jax.random.key(seed), (n, episodes))
    run = jax.jit(jax.vmap(jax.vmap(episode, in_axes=(None, 0))))
    return jax.device_get(run(jnp.arange(n), keys))


def heading(dist: np.ndarray, window: int) -> np.ndarray:
    """Coin the partner first walks towards, from its distances [..., T, 2] over the
    first `window` steps: the coin it got closer to by more; -1 if neither."""
    w = min(window, dist.shape[-2] - 1)
    gain = dist[..., 0, :] - dist[..., w, :]  # [..., 2]
    return np.where(
        gain[..., 0] > gain[..., 1], 0, np.where(gain[..., 1] > gain[..., 0], 1, -1)
    )


def trait_check(
    cfg: CoinConfig, pop: PartnerPopulation, episodes: int | None = None, seed: int = 1
) -> list[dict]:
    """Per member: how often it takes its own / the ego's coin, how often it turns
    (first heads for one coin, then takes the other first), entropies, team return."""
    episodes = episodes or cfg.eval_episodes
    rec = rollout(cfg, pop, episodes, seed)
    window = max(cfg.feint_steps, 2)
    head = heading(rec["dist"].astype(np.float64), window)  # [M, E]
    got = rec["collected"][:, :, :, PARTNER, :]  # [M, E, T, 2 coins] by the partner
    took = got.any(2)  # [M, E, 2]
    t_of = np.where(got.any(2), got.argmax(2), 10**6)  # first step it took each coin
    first = np.where(took.any(-1), np.argmin(t_of, -1), -1)  # [M, E]
    turned = (head >= 0) & (first >= 0) & (first != head)
    alive = rec["alive"]
    rows = []
    for k, m in enumerate(pop_mod.members()):
        live = alive[k].sum()
        rows.append(
            {
                "name": m.name,
                "label_ABI": list(m.label),
                "own_coin": round(float(took[k, :, PARTNER].mean()), 3),
                "ego_coin": round(float(took[k, :, EGO].mean()), 3),
                "ego_got_own": round(
                    float(rec["collected"][k, :, :, EGO, EGO].any(1).mean()), 3
                ),
                "heads_for_ego_coin": round(float((head[k] == EGO).mean()), 3),
                "turns": round(float(turned[k].mean()), 3),
                "entropy": round(float((rec["ent"][k] * alive[k]).sum() / live), 3),
                "policy_entropy": round(
                    float((rec["pent"][k] * alive[k]).sum() / live), 3
                ),
                "team_return": round(float(rec["team"][k].sum(-1).mean()), 3),
                "episode_steps": round(float(alive[k].sum(-1).mean()), 2),
            }
        )
    return rows


def traits_table(rows: list[dict]) -> str:
    """Markdown table of trait_check rows (either population's: every column but the
    name, in the rows' order)."""
    order = list(repeated.TRAIT_COLUMNS if rows and "steals_round_1" in rows[0] else ())
    order += [c for c in (rows[0] if rows else ()) if c not in order]
    cols = [c for c in order if c != "name"]
    out = ["| member | " + " | ".join(cols) + " |", "|---" * (len(cols) + 1) + "|"]
    for r in rows:
        vals = [
            ",".join(map(str, r[c])) if isinstance(r[c], list) else str(r[c])
            for c in cols
        ]
        out.append(f"| {r['name']} | " + " | ".join(vals) + " |")
    return "\n".join(out)
