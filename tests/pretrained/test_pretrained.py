"""The shipped trained agents: the npz format, every shipped entry complete and loading
as the run it came from, and eval.py's refusals."""

import json

import jax
import numpy as np
import pytest

import eval as evaluate
from jaxtrust import pretrained
from jaxtrust.eval import evaluation
from jaxtrust.pipeline.cli import UsageError, load_run
from jaxtrust.pipeline.config import from_dict
from jaxtrust.trust import model as trust_model
from jaxtrust.trust import trustees


def test_flatten_names_arrays_by_their_paths_and_unflatten_inverts_it():
    tree = {"params": {"a": {"kernel": np.ones((2, 3))}, "b": np.arange(4)}}
    flat = pretrained.flatten(tree)
    assert set(flat) == {"params/a/kernel", "params/b"}
    back = pretrained.unflatten(flat)
    assert back["params"]["a"]["kernel"].shape == (2, 3)
    np.testing.assert_array_equal(back["params"]["b"], np.arange(4))
    with pytest.raises(ValueError, match="'/'"):
        pretrained.flatten({"a/b": np.zeros(1)})


def test_every_shipped_entry_is_complete_and_small():
    names = pretrained.names()
    assert "divided_room" in names
    total = 0
    for name in names:
        man = pretrained.manifest(name)
        root = pretrained.DIR / name
        assert set(man["methods"]) <= set(man["models"])
        assert {"trustees", "inference"} <= set(man["models"])
        for entry in man["models"].values():
            assert (root / entry["file"]).stat().st_size == entry["bytes"]
        cfg = from_dict(json.loads((root / "config.json").read_text()))
        assert cfg.seeds == man["seeds"] and cfg.layout == man["layout"]
        # the means the entry names are those of the results.json it ships
        results = json.loads((root / "results.json").read_text())
        for lay, means in man["record_means"].items():
            got = {m: c["mean"] for m, c in results["layouts"][lay]["methods"].items()}
            assert got == means
        total += sum(f.stat().st_size for f in root.rglob("*") if f.is_file())
    assert total < 40 * 2**20


def test_a_materialised_entry_loads_as_the_shipped_arrays(tmp_path):
    name = "divided_room"
    run = pretrained.materialise(name, tmp_path / name)
    cfg = load_run(run)
    root = pretrained.DIR / name
    for method in pretrained.manifest(name)["methods"]:
        _, agents = evaluation.load_agents(cfg, run, method)
        with np.load(root / "models" / f"{method}.npz") as z:
            flat = {k: z[k] for k in z.files}
        got = pretrained.flatten(jax.tree.map(np.asarray, agents))
        assert set(got) == set(flat)
        for k in flat:
            np.testing.assert_array_equal(got[k], flat[k])
    trained = json.loads((run / "config.json").read_text())["provenance"]
    assert trained == pretrained.manifest(name)["trained"]  # results.json will name it
    pairs = trustees.load_pairs(cfg, run)
    assert jax.tree.leaves(pairs)[0].shape[:2] == (5, 2)  # five profiles, two seats
    model = trust_model.load(cfg, run)
    assert jax.tree.leaves(model)
    again = pretrained.materialise(name, tmp_path / name)  # an earlier copy is replaced
    assert again == run


def test_list_names_every_entry_with_its_code_version(capsys):
    from jaxtrust.pretrained.__main__ import main

    assert main(["list"]) == 0
    out = capsys.readouterr().out
    for name in pretrained.names():
        commit = pretrained.manifest(name)["trained"].get("git_commit", "unknown")
        assert name in out and commit in out
    assert main([]) == 2


def test_eval_refuses_an_unknown_entry_and_an_out_that_holds_something_else(
    tmp_path, capsys
):
    assert evaluate.main(["--run", "pretrained:nowhere", "--out", str(tmp_path)]) == 2
    assert "shipped: divided_room" in capsys.readouterr().err
    other = tmp_path / "a_run"
    other.mkdir()
    (other / "config.json").write_text("{}")
    assert evaluate.main(["--run", "pretrained:divided_room", "--out", str(other)]) == 2
    assert "holds something else" in capsys.readouterr().err
    assert (other / "config.json").read_text() == "{}"
    with pytest.raises(UsageError):
        pretrained.export(tmp_path, "../x", root=tmp_path)
