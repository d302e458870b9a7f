"""Provenance: what config.json and results.json record of where a run came from, and
eval.py --pool refusing to mix code versions."""

import json
import re
import shutil
from pathlib import Path

import pytest

import eval as evaluate
from jaxtrust.fields import ConfigError
from jaxtrust.pipeline import provenance
from jaxtrust.pipeline.cli import load_run, prepare_run_dir
from jaxtrust.pipeline.config import from_dict, preset, to_dict

KEPT = Path(__file__).parents[2] / "docs" / "results"


def test_the_record_names_the_code_the_libraries_and_the_machine():
    rec = provenance.collect(["train.py", "--preset", "tiny"])
    assert tuple(rec) == provenance.FIELDS
    assert rec["command"] == "train.py --preset tiny"
    assert re.fullmatch(r"[0-9a-f]{40}", rec["git_commit"])  # the tests run in a clone
    assert isinstance(rec["git_dirty"], bool)
    assert rec["device"] and rec["jax"] and rec["jaxlib"]
    assert re.fullmatch(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d\+00:00", rec["date"])


def test_outside_a_checkout_the_code_version_is_unknown(tmp_path):
    assert provenance.code_version(tmp_path) == ("unknown", None)
    assert provenance.version_of(None) == "unknown"
    assert (
        provenance.version_of({"git_commit": "abc", "git_dirty": True}) == "abc+dirty"
    )


def test_config_json_carries_the_record_and_reads_back_as_the_config(tmp_path):
    cfg = preset("tiny")
    prepare_run_dir(tmp_path / "run", cfg, resume=False, force=False)
    written = json.loads((tmp_path / "run" / "config.json").read_text())
    assert set(written["provenance"]) == set(provenance.FIELDS)
    assert load_run(tmp_path / "run") == cfg
    prepare_run_dir(tmp_path / "run", cfg, resume=True, force=False)  # not a change
    assert from_dict({**to_dict(cfg), "provenance": {"x": 1}}) == cfg
    nested = to_dict(cfg)
    nested["trustee"]["provenance"] = {}  # only the top level may carry it
    with pytest.raises(ConfigError, match="trustee.provenance"):
        from_dict(nested)


def _source(tmp_path, name, commit):
    """A kept evaluation copied with a provenance record naming `commit`."""
    out = tmp_path / name
    shutil.copytree(KEPT / name, out)
    cfg = json.loads((out / "config.json").read_text())
    cfg["provenance"] = {"git_commit": commit, "git_dirty": False}
    (out / "config.json").write_text(json.dumps(cfg))
    return str(out)


def test_pool_refuses_sources_of_different_code_versions(tmp_path, capsys):
    a = _source(tmp_path, "dr4", "a" * 40)
    b = _source(tmp_path, "dre4", "b" * 40)
    out = tmp_path / "pooled"
    assert evaluate.main(["--pool", a, b, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert (
        len(err) == 1
        and "different code versions" in err[0]
        and "--allow-mixed" in err[0]
    )
    assert not out.exists()
    assert evaluate.main(["--pool", a, b, "--out", str(out), "--allow-mixed"]) == 0
    pooled = json.loads((out / "results.json").read_text())
    assert {k: v["git_commit"] for k, v in pooled["provenance"]["sources"].items()} == {
        a: "a" * 40,
        b: "b" * 40,
    }
    report = (out / "report.md").read_text()
    assert f"code version {'a' * 40}" in report and f"code version {'b' * 40}" in report


def test_pool_of_one_code_version_needs_no_flag(tmp_path):
    a = _source(tmp_path, "dr4", "c" * 40)
    b = _source(tmp_path, "dre4", "c" * 40)
    assert evaluate.main(["--pool", a, b, "--out", str(tmp_path / "pooled")]) == 0
