"""The coin-collection social dilemma (appendix D): the second environment, through the
same layout compiler, PPO engine and stage runner as the kitchen.

    game.py        layouts (layouts/coins/*.txt), CoinParams, reset/step, CoinEnv
    population.py  the eight ABI partners, scripted ego, feints, partner_action
    presets.py     CoinConfig and its tiny / fast / paper presets
    stage.py       train_partners, load_partners, trait_check
    coplay.py      the coin game in the kitchen's PoolKitchen: partners, switching, play
    infer.py       stage 'inference': the Beta ABI model on the partners' histories
    trustor.py     stages 'trustpomdp' and 'pomdp' through trustor.build
    pipeline.py    CoinRunConfig, presets, train.py --env coins
    evaluate.py    eval.py on a coin run: results.json, Fig. 20, report.md
"""

from .game import (  # noqa: F401
    NUM_ACTIONS, PARTNER_FEATURES, CoinAction, CoinEnv, CoinParams, CoinState, load,
    make_params, obs_dim, observe, partner_features, reset, step,
)
from .population import (  # noqa: F401
    PROFILES, EgoMode, Member, PartnerPopulation, members, partner_action,
    scripted_ego_action,
)
from .presets import COIN_PRESETS, CoinConfig, coin_preset, paper_ppo  # noqa: F401
from .stage import (  # noqa: F401
    STAGE, load_partners, trait_check, train_partners, traits_table,
)
