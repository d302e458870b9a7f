"""The coin-collection social dilemma (appendix D): the second environment, through the
same layout compiler, PPO engine and stage runner as the kitchen.

    game.py        layouts (jaxtrust/layouts/coins/), CoinParams, reset/step, CoinEnv
    population.py  the eight ABI partners, scripted ego, feints, partner_action
    repeated.py    the repeated game's scripted partners with memory, reference egos
    presets.py     CoinConfig and its tiny / fast / paper / repeated presets
    stage.py       train_partners, load_partners, trait_check
    coplay.py      the coin game in the engine's PoolEnv: partners, switching, play
    infer.py       stage 'inference': the Beta ABI model on the partners' histories
    trustor.py     stages 'trustpomdp' and 'pomdp' through trustor.build
    config.py      CoinRunConfig, its presets, the stages and methods
    pipeline.py    train.py --env coins: plan, run the stages, evaluate
    evaluate.py    eval.py on a coin run: results.json, Fig. 20, report.md
    replicates.py  --populations P: the population runs pooled (paired, Holm, MDE)
"""
