"""The tiny pipeline run that the pipeline tests read (trained once per test run)."""

import pytest

import train


@pytest.fixture(scope="package")
def tiny_run(tmp_path_factory):
    """Every stage of the tiny preset, two seeds, no evaluation."""
    out = tmp_path_factory.mktemp("pipeline") / "run"
    code = train.main(
        ["--preset", "tiny", "--seeds", "2", "--out", str(out), "--no-eval"]
    )
    assert code == 0
    return out
