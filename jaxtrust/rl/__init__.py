"""The game-agnostic learning engine: networks, the PPO loss and trainer, co-play with
a partner pool over any game, the chunked stage runner, checkpoints and devices."""
