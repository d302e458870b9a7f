"""The kitchen is the bottom layer: importing it loads no module of the learning
layers (rl, trust, methods, eval, pipeline, bench) nor the coin game."""

import subprocess
import sys

import pytest

LEARNING = ("rl", "trust", "methods", "eval", "pipeline", "bench", "coins")


@pytest.mark.parametrize(
    "module",
    [
        "jaxtrust.kitchen.env",
        "jaxtrust.kitchen.partners",
        "jaxtrust.kitchen.render",
        "jaxtrust.kitchen.demo",
    ],
)
def test_kitchen_imports_nothing_from_learning(module):
    code = (
        f"import sys, {module}; "
        "print(' '.join(sorted(m for m in sys.modules if m.startswith('jaxtrust.'))))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], check=True, capture_output=True, text=True
    ).stdout.split()
    assert module in out
    assert [m for m in out if m.split(".")[1] in LEARNING] == []


def test_coin_game_imports_only_the_kitchen():
    code = (
        "import sys, jaxtrust.coins.game; "
        "print(' '.join(sorted(m for m in sys.modules if m.startswith('jaxtrust.'))))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], check=True, capture_output=True, text=True
    ).stdout.split()
    assert "jaxtrust.coins.game" in out
    assert {m.split(".")[1] for m in out} <= {"kitchen", "coins"}
