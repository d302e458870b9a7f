"""eval.py --partners: a user's file of rule-based partners, and each way it can be
wrong stopping with one message that names the file, the registry left as it was."""

from pathlib import Path

import pytest

from jaxtrust.eval import user_partners
from jaxtrust.kitchen import env as kitchen
from jaxtrust.kitchen import partners

EXAMPLE = Path(__file__).parents[1] / "data" / "partners_example.py"
PARAMS = kitchen.make_params("divided_room")


@pytest.fixture(autouse=True)
def registry_kept():
    before = dict(partners.REGISTRY)
    yield
    partners.REGISTRY.clear()
    partners.REGISTRY.update(before)


def test_the_example_file_registers_its_two_partners_with_their_labels():
    names = user_partners.load(str(EXAMPLE), PARAMS)
    assert names == ("lettuce_then_dirty_alone", "never_moves")
    spec = partners.REGISTRY["lettuce_then_dirty_alone"]
    assert (spec.trustworthy, spec.benevolent, spec.integrity) == (False, True, False)
    assert list(partners.belief_labels(names)[:, 1:].ravel()) == [1.0, 0.0, 0.0, 1.0]


def test_names_after_the_colon_pick_partners():
    assert user_partners.load(f"{EXAMPLE}:never_moves", PARAMS) == ("never_moves",)


BAD = {
    "missing": (None, "no such file"),
    "nothing": ("X = 1\n", "registers no partner"),
    "raises": (
        "raise RuntimeError('boom')\n",
        "importing it raised RuntimeError: boom",
    ),
    "clash": (
        "from jaxtrust.kitchen.partners import register\n"
        "@register('pass_plate', trustworthy=False)\n"
        "def p(key, state, params, agent):\n    return 0\n",
        "'pass_plate' is already registered",
    ),
    "float": (
        "import jax.numpy as jnp\n"
        "from jaxtrust.kitchen.partners import register\n"
        "@register('floaty', trustworthy=False)\n"
        "def p(key, state, params, agent):\n    return jnp.float32(0)\n",
        "returns float32[], not one integer action",
    ),
    "shape": (
        "import jax.numpy as jnp\n"
        "from jaxtrust.kitchen.partners import register\n"
        "@register('twice', trustworthy=False)\n"
        "def p(key, state, params, agent):\n    return jnp.zeros(2, jnp.int32)\n",
        "returns int32[2], not one integer action",
    ),
    "trace": (
        "from jaxtrust.kitchen.partners import register\n"
        "@register('broken', trustworthy=False)\n"
        "def p(key, state, params, agent):\n    return state.no_such_field\n",
        "partner 'broken' fails to trace: AttributeError",
    ),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_a_bad_file_is_one_message_naming_it(case, tmp_path):
    text, says = BAD[case]
    path = tmp_path / f"{case}.py"
    if text is not None:
        path.write_text(text)
    before = set(partners.REGISTRY)
    with pytest.raises(user_partners.PartnerFileError) as err:
        user_partners.load(str(path), PARAMS)
    msg = str(err.value)
    assert msg.startswith(f"--partners {path}: ") and says in msg
    assert "\n" not in msg
    assert set(partners.REGISTRY) == before


def test_an_unknown_name_is_refused():
    with pytest.raises(user_partners.PartnerFileError, match="no partner 'nope' in it"):
        user_partners.load(f"{EXAMPLE}:nope", PARAMS)
