"""The kitchen pipeline's stages, in order: one Stage record each (rl.runner.Stage),
registered here; train.py trains any of them with rl.runner.train_stage."""

from __future__ import annotations

from jaxtrust.methods import trustor, zsc
from jaxtrust.rl.runner import StageSet
from jaxtrust.trust import inference, trustees

KITCHEN = StageSet(
    trustees.SPEC,
    inference.SPEC,
    trustor.SPECS["trustpomdp"],
    trustor.SPECS["trustpomdp_continuous"],
    trustor.SPECS["pomdp"],
    zsc.SPECS["fcp"],
    zsc.SPECS["mep"],
)
STAGES = KITCHEN.names
METHODS = KITCHEN.methods  # trained agents
# top-level fields no stage's result depends on: the preset's name (its values are in
# the other fields) and the compilation flags
UNREAD_FIELDS = ("preset", "fast_compile")


def stage_reads(stage: str, field_name: str) -> bool:
    """Whether `stage` reads the dotted config field (its Stage record's reads and
    ignores; a top-level field that no stage names counts as read by all)."""
    return KITCHEN.reads(stage, field_name, UNREAD_FIELDS)
