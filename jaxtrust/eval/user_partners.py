"""``eval.py --partners FILE.py[:name1,name2]``: rule-based partners from a user's file.

The file is imported as a module; every policy it registers with
``@jaxtrust.kitchen.partners.register(name, trustworthy=..., benevolent=...,
integrity=...)`` joins the evaluation (or the names after the colon only). Each
partner is traced once on the run's kitchen before anything is compiled: it must
return one integer action. Every problem is one PartnerFileError naming the file and
the cause, and the registry is left as it was.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import jax
import jax.numpy as jnp

from jaxtrust.kitchen import env as kitchen
from jaxtrust.kitchen import partners

_LOADED: dict[Path, tuple[str, ...]] = {}  # file -> the partners it registered


class PartnerFileError(ValueError):
    """A partners file that cannot be used (the command line exits 2 with it)."""


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0] if text else ''}".rstrip(": ")


def check(name: str, params, where: str) -> None:
    """PartnerFileError unless partner `name` traces to one integer action."""
    policy = partners.REGISTRY[name].policy
    key = jax.random.key(0)
    state = jax.eval_shape(lambda k: kitchen.reset(k, params)[1], key)
    try:
        out = jax.eval_shape(lambda k, s: policy(k, s, params, 1), key, state)
    except Exception as exc:  # any error of the user's code, reported in one line
        raise PartnerFileError(
            f"{where}: partner {name!r} fails to trace: {_first_line(exc)}"
        ) from None
    if (
        not hasattr(out, "shape")
        or out.shape != ()
        or not jnp.issubdtype(out.dtype, jnp.integer)
    ):
        got = f"{out.dtype}{list(out.shape)}" if hasattr(out, "shape") else type(out)
        raise PartnerFileError(
            f"{where}: partner {name!r} returns {got}, not one integer action"
        )


def load(spec: str, params) -> tuple[str, ...]:
    """The names of the partners `spec` (FILE.py or FILE.py:name1,name2) registers,
    each checked on the kitchen `params`."""
    file, _, picked = spec.partition(":")
    path = Path(file)
    where = f"--partners {path}"
    if not path.is_file():
        raise PartnerFileError(f"{where}: no such file")
    for n in _LOADED.pop(path.resolve(), ()):  # the same file again: it replaces them
        partners.REGISTRY.pop(n, None)
    before = dict(partners.REGISTRY)
    try:
        mod_spec = importlib.util.spec_from_file_location(
            f"jaxtrust_user_partners_{abs(hash(str(path.resolve())))}", path
        )
        if mod_spec is None or mod_spec.loader is None:
            raise PartnerFileError(f"{where}: not a Python file")
        try:
            mod_spec.loader.exec_module(importlib.util.module_from_spec(mod_spec))
        except partners.PartnerClash as exc:
            raise PartnerFileError(f"{where}: {exc}") from None
        except Exception as exc:  # the user's module failed: one line, no traceback
            raise PartnerFileError(
                f"{where}: importing it raised {_first_line(exc)}"
            ) from None
        new = tuple(n for n in partners.REGISTRY if n not in before)
        if not new:
            raise PartnerFileError(
                f"{where}: registers no partner (decorate a policy with "
                "@jaxtrust.kitchen.partners.register)"
            )
        names = tuple(n for n in picked.split(",") if n) if picked else new
        unknown = [n for n in names if n not in new]
        if unknown:
            raise PartnerFileError(
                f"{where}: no partner {unknown[0]!r} in it (it registers: "
                f"{', '.join(new)})"
            )
        for n in names:
            check(n, params, where)
    except PartnerFileError:
        partners.REGISTRY.clear()
        partners.REGISTRY.update(before)
        raise
    _LOADED[path.resolve()] = new
    return names
