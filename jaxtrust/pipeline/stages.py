"""The pipeline's stages by name: each is
``train(cfg, run_dir, resume, log) -> summary``."""

from __future__ import annotations

from jaxtrust.methods import trustor, zsc
from jaxtrust.trust import inference, trustees


def _trustees(cfg, run_dir, resume, log=print):
    return trustees.train(cfg, run_dir, resume, log)


def _inference(cfg, run_dir, resume, log=print):
    return inference.train(cfg, run_dir, resume, log)


def _coplay(method):
    def run(cfg, run_dir, resume, log=print):
        return trustor.train(cfg, run_dir, resume, log, method=method)

    return run


def _zsc(method):
    def run(cfg, run_dir, resume, log=print):
        return zsc.train(cfg, run_dir, resume, log, method=method)

    return run


RUNNERS = {
    "trustees": _trustees,
    "inference": _inference,
    "trustpomdp": _coplay("trustpomdp"),
    "trustpomdp_continuous": _coplay("trustpomdp_continuous"),
    "pomdp": _coplay("pomdp"),
    "fcp": _zsc("fcp"),
    "mep": _zsc("mep"),
}
