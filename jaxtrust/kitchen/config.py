"""The kitchen's run settings (``--set kitchen.FIELD=...``): what the trustor observes.

The layout's own settings (reset period, time limit, chop strokes) live in its text
file; these are the ones a run chooses for a layout."""

from __future__ import annotations

from dataclasses import dataclass

from jaxtrust.kitchen import env


@dataclass(frozen=True)
class KitchenConfig:
    """The trustor's view of the kitchen; the partners' is always the paper's."""

    # hidden quality: the trustor, its policy and its belief model read the "bad"
    # attribute of no item it does not hold (jaxtrust.kitchen.observations); off is
    # the paper's kitchen, where every item's quality is in the observation
    hidden_quality: bool = False


def trustor_params(cfg):
    """EnvParams of the kitchen as a run's trustor sees it: cfg.layout with cfg.kitchen
    (cfg: a RunConfig)."""
    return env.make_params(cfg.layout, hide_quality=cfg.kitchen.hidden_quality)
