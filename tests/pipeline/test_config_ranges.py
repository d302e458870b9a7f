"""Every numeric config field states its valid range where it is declared
(jaxtrust.fields.ranged), and a value outside it stops `--set` with a ConfigError that
names the dotted field, before anything is compiled. Table-driven over every numeric
field found by walking the config dataclasses; no training."""

from __future__ import annotations

import ast
import dataclasses
import json
import math
import subprocess
import sys
import typing
from pathlib import Path

import pytest

import train
from jaxtrust import fields
from jaxtrust.coins.pipeline import run_preset
from jaxtrust.coins.presets import COIN_PRESETS, CoinConfig, coin_preset
from jaxtrust.methods import config as methods_config
from jaxtrust.pipeline import config
from jaxtrust.pipeline.cli import ABSENT, changed_fields
from jaxtrust.rl.ppo import PPOConfig
from jaxtrust.trust import config as trust_config

ROOT = Path(__file__).resolve().parents[2]
SECTIONS = (
    PPOConfig,
    trust_config.TrusteeConfig,
    trust_config.InferenceConfig,
    methods_config.TrustorConfig,
    methods_config.ZSCConfig,
    config.RunConfig,
    CoinConfig,
)


def _scalar(typ) -> type | None:
    """int or float for a numeric field's type (a tuple of them: its element type)."""
    if typing.get_origin(typ) is tuple:
        typ = typing.get_args(typ)[0]
    return typ if typ in (int, float) else None  # bool is not a numeric field


def _leaves(cfg, prefix=""):
    """(dotted path, field, scalar type, is tuple) of every numeric leaf field of
    cfg."""
    hints = typing.get_type_hints(type(cfg))
    for f in dataclasses.fields(cfg):
        value = getattr(cfg, f.name)
        if dataclasses.is_dataclass(value):
            yield from _leaves(value, f"{prefix}{f.name}.")
        elif _scalar(hints[f.name]) is not None:
            yield (
                prefix + f.name,
                f,
                _scalar(hints[f.name]),
                typing.get_origin(hints[f.name]) is tuple,
            )


def _text(x) -> str:
    return str(x) if isinstance(x, int) else repr(float(x))


def _outside(rng: fields.Range, scalar: type) -> list:
    """Values just outside the range (and the non-finite ones for a float)."""
    out = []
    if rng.lo is not None:
        out.append(
            rng.lo
            if rng.lo_open
            else rng.lo - 1
            if scalar is int
            else math.nextafter(rng.lo, -math.inf)
        )
    if rng.hi is not None:
        out.append(
            rng.hi
            if rng.hi_open
            else rng.hi + 1
            if scalar is int
            else math.nextafter(rng.hi, math.inf)
        )
    if scalar is float:
        out += [math.nan, math.inf, -math.inf]
    return [int(x) if scalar is int else float(x) for x in out]


def _inside(rng: fields.Range, scalar: type, current) -> list:
    """Values in the range: each bound (just inside an open one) and the current one."""
    out = [current]
    for bound, is_open, step in ((rng.lo, rng.lo_open, 1), (rng.hi, rng.hi_open, -1)):
        if bound is not None:
            if not is_open:
                out.append(bound)
            else:
                out.append(
                    bound + step
                    if scalar is int
                    else math.nextafter(bound, step * math.inf)
                )
    return [int(x) if scalar is int else float(x) for x in out]


def _setting(path, value, is_tuple, base):
    """The --set text that puts `value` into the field (a tuple: as its first
    element)."""
    if not is_tuple:
        return f"{path}={_text(value)}"
    items = [_text(value)] + [_text(x) for x in base[1:]]
    return f"{path}={','.join(items)}"


def _get(cfg, path):
    for part in path.split("."):
        cfg = getattr(cfg, part)
    return cfg


# (what is built, the config it is built from): the kitchen's tiny preset, whose fields
# reach PPOConfig four times (trustee, trustor, zsc.sp_ppo, zsc.learner_ppo), and the
# coin game's CoinConfig (its partner stage's config, `python -m jaxtrust.coins --set`)
BASES = {"kitchen": lambda: config.preset("tiny"), "coins": lambda: coin_preset("tiny")}


def _cases(inside: bool):
    cases = []
    for name, make in BASES.items():
        cfg = make()
        for path, f, scalar, is_tuple in _leaves(cfg):
            rng = fields.field_range(f)
            assert rng is not None, f"{path} states no range"
            current = _get(cfg, path)
            first = current[0] if is_tuple else current
            values = _inside(rng, scalar, first) if inside else _outside(rng, scalar)
            for v in values:
                text = _setting(path, v, is_tuple, current)
                cases.append(pytest.param(name, path, text, id=f"{name}:{text}"))
    return cases


@pytest.mark.parametrize("cls", SECTIONS, ids=lambda c: c.__name__)
def test_every_numeric_field_states_its_range(cls):
    hints = typing.get_type_hints(cls)
    numeric = [f for f in dataclasses.fields(cls) if _scalar(hints[f.name]) is not None]
    assert numeric
    missing = [f.name for f in numeric if fields.field_range(f) is None]
    assert not missing, f"{cls.__name__}: fields without a range: {missing}"
    for f in dataclasses.fields(cls):  # and only numeric fields have one
        assert fields.field_range(f) is None or f in numeric, f.name


@pytest.mark.parametrize("base,path,setting", _cases(inside=False))
def test_a_value_outside_the_range_is_refused(base, path, setting):
    cfg = BASES[base]()
    with pytest.raises(config.ConfigError) as info:
        config.apply_overrides(cfg, [setting])
    assert isinstance(info.value, fields.RangeError)
    msg = str(info.value)
    assert msg.startswith(path) and "out of range: must be" in msg, msg
    assert info.value.field in (path, f"{path}[0]")
    assert "\n" not in msg


@pytest.mark.parametrize("base,path,setting", _cases(inside=True))
def test_a_value_inside_the_range_is_accepted(base, path, setting):
    """No range error; a bound may still break a consistency check between fields
    (k_a > window, total_steps below one batch), which names the field too."""
    cfg = BASES[base]()
    try:
        new = config.apply_overrides(cfg, [setting])
    except config.ConfigError as exc:
        assert not isinstance(exc, fields.RangeError), str(exc)
        assert path in str(exc) and "out of range" not in str(exc)
    else:
        want = setting.split("=", 1)[1].split(",")[0]
        got = _get(new, path)
        got = got[0] if isinstance(got, tuple) else got
        assert float(got) == float(want)


def test_the_range_checks_cover_the_table_of_cases():
    """The tables are as large as the walk says (so a new field is in them)."""
    outside, inside = _cases(False), _cases(True)
    paths = {p.values[1] for p in outside} | {p.values[1] for p in inside}
    every = {path for make in BASES.values() for path, *_ in _leaves(make())}
    assert paths == every and len(every) > 100


@pytest.mark.parametrize("name", config.PRESETS)
@pytest.mark.parametrize("layout", train.PAPER_LAYOUTS)
def test_the_presets_construct(name, layout):
    cfg = config.preset(name, layout)
    assert cfg == config.from_dict(json.loads(json.dumps(config.to_dict(cfg))))
    fields.check_ranges(cfg)


@pytest.mark.parametrize("name", COIN_PRESETS)
def test_the_coin_presets_construct(name):
    coins = coin_preset(name)
    assert coins == config.from_dict(config.to_dict(coins), CoinConfig)
    run = run_preset(name)
    assert run == config.from_dict(
        json.loads(json.dumps(config.to_dict(run))), type(run)
    )


RESULTS = sorted((ROOT / "docs" / "results").glob("*/config.json"))


@pytest.mark.parametrize("path", RESULTS, ids=lambda p: p.parent.name)
def test_the_stored_run_configs_load_as_written(path):
    d = json.loads(path.read_text())
    if d.get("env", "kitchen") != "kitchen" or "trustee" not in d:
        pytest.skip(f"{path} is not a kitchen RunConfig")
    cfg = config.from_dict(d)
    d.pop("provenance", None)  # where the run came from: not part of its config
    again = json.loads(json.dumps(config.to_dict(cfg)))
    # every stored value comes back as written; only fields added since differ
    assert [k for k, x, _ in changed_fields(d, again) if x is not ABSENT] == []
    assert config.from_dict(again) == cfg


def test_stored_results_exist():
    assert RESULTS, "docs/results/*/config.json"


def test_from_dict_names_the_dotted_field():
    d = config.to_dict(config.preset("tiny"))
    d["zsc"]["learner_ppo"]["gamma"] = 0.0
    with pytest.raises(
        fields.RangeError,
        match=r"^zsc\.learner_ppo\.gamma = 0\.0 is out "
        r"of range: must be in \(0, 1\]$",
    ):
        config.from_dict(d)


def test_direct_construction_checks_too():
    with pytest.raises(fields.RangeError, match=r"^lr = -1\.0 .* must be > 0$"):
        PPOConfig(lr=-1.0)
    with pytest.raises(fields.RangeError, match=r"^hidden\[1\] = 0 .* must be >= 1$"):
        PPOConfig(hidden=(8, 0))
    with pytest.raises(fields.RangeError, match="must be an integer >= 1"):
        PPOConfig(num_envs=2.5)
    with pytest.raises(fields.RangeError, match="must be a number > 0"):
        PPOConfig(lr="fast")
    with pytest.raises(fields.RangeError, match="must be finite and in"):
        trust_config.InferenceConfig(rho=math.nan)
    with pytest.raises(fields.RangeError, match=r"^step_cost = inf .* must be finite$"):
        CoinConfig(step_cost=math.inf)
    assert CoinConfig(stolen_penalty=-100.0, step_cost=3.0).step_cost == 3.0  # signed


def test_ranged_and_range():
    assert fields.Range(0, 1, lo_open=True).describe() == "must be in (0, 1]"
    assert fields.Range(lo=1).describe() == "must be >= 1"
    assert fields.Range().describe() == "must be finite"
    assert 0.5 in fields.Range(0, 1) and 0 not in fields.Range(0, lo_open=True)
    nan = float("nan")
    assert nan not in fields.Range() and math.inf not in fields.Range(lo=0)
    with pytest.raises(TypeError):
        fields.ranged(1.0, gt=0, ge=0)
    assert issubclass(fields.RangeError, config.ConfigError)
    assert config.ConfigError is fields.ConfigError


def test_each_layer_owns_its_config():
    assert config.TrusteeConfig is trust_config.TrusteeConfig
    assert config.InferenceConfig is trust_config.InferenceConfig
    assert config.TrustorConfig is methods_config.TrustorConfig
    assert config.ZSCConfig is methods_config.ZSCConfig
    allowed = {
        "fields.py": set(),
        "trust/config.py": {"jaxtrust.fields", "jaxtrust.rl.ppo"},
        "methods/config.py": {
            "jaxtrust.fields",
            "jaxtrust.rl.ppo",
            "jaxtrust.trust.config",
        },
    }
    for rel, ok in allowed.items():
        tree = ast.parse((ROOT / "jaxtrust" / rel).read_text())
        names = {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
        names |= {
            a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names
        }
        ours = {n for n in names if n and n.startswith("jaxtrust")}
        assert ours <= ok, (rel, ours - ok)
        assert not any(
            isinstance(n, ast.ImportFrom) and n.level for n in ast.walk(tree)
        )


BAD = (
    "trustee.ppo.lr=-1",
    "trustee.ppo.gamma=1.5",
    "trustee.ppo.ent_coef=-5",
    "trustee.ppo.lr=nan",
)


@pytest.fixture
def no_xla(monkeypatch):
    """Setting up XLA (the step before anything compiles) fails the test."""

    def boom(*a, **k):
        raise AssertionError("reached XLA set-up")

    from jaxtrust.rl import devices

    monkeypatch.setattr(devices, "use_all_cores", boom)


@pytest.mark.parametrize("setting", BAD)
def test_train_stops_on_a_bad_value_before_compiling(setting, tmp_path, capsys, no_xla):
    out = tmp_path / "run"
    assert train.main(["--preset", "tiny", "--set", setting, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    field, value = setting.split("=")
    assert err.count("\n") == 1 and err.startswith(f"error: {field} = ")
    assert "out of range: must be" in err and value.lstrip("-") in err
    assert not out.exists()  # no config.json, checkpoints or metrics


def test_train_coins_stops_on_a_bad_value(tmp_path, capsys, no_xla):
    out = tmp_path / "run"
    assert (
        train.main(
            [
                "--env",
                "coins",
                "--preset",
                "tiny",
                "--set",
                "trustor.ppo.lr=-1",
                "--out",
                str(out),
            ]
        )
        == 2
    )
    err = capsys.readouterr().err
    assert err == "error: trustor.ppo.lr = -1.0 is out of range: must be > 0\n"
    assert not out.exists()


def test_train_script_exit_code_and_one_line(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.run(
        [
            sys.executable,
            "train.py",
            "--preset",
            "tiny",
            "--set",
            "trustee.ppo.lr=-1",
            "--out",
            str(out),
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert proc.returncode == 2
    assert proc.stderr == "error: trustee.ppo.lr = -1.0 is out of range: must be > 0\n"
    assert not out.exists()
