"""A hand-made study database, written through StudyDB, and the record of what went in.

Fourteen participants complete the study; three more are excluded: one with a cut
round, one who failed an attention check, one who never finished. The excluded ones
and participant 0's practice rounds carry a reward of 5000, so any of them counted
would move the means far from the included participants'. Every participant has an
introduction of two steps (a wait, then a delivery) whose steps' rewards are 5000 too;
participant 1's is cut after its first step (the analysis reads no introduction)."""

from typing import NamedTuple

import numpy as np
import pytest

from jaxtrust.kitchen.constants import Event
from jaxtrust.study.design import assign
from jaxtrust.study.schema import Step, StudyDB

N_INCLUDED = 14
OUTLIER = 5000.0
DELIVERED = 1 << int(Event.DELIVER_OK)  # a step's events: the human delivered
BASE = {"trustpomdp": 600.0, "pomdp": 520.0, "fcp": 400.0, "mep": 300.0}


class Study(NamedTuple):
    """The database and, per included participant, what the analysis should see."""

    path: object
    included: list  # [{"code", "layout", "reward": {m: mean}, "ratings": {m: 7}}]
    incomplete: list  # codes
    failed_attention: list  # codes


def _step(method, reward):
    belief = (0.5, 0.6, 0.4) if method == "trustpomdp" else None
    return Step(0, 1, 11, 0, 0, reward, 10.0, belief)


def build_study(path, rounds_per_task=2) -> Study:
    rng = np.random.default_rng(7)
    db = StudyDB.create(path, rounds_per_task=rounds_per_task)
    included, incomplete, failed = [], [], []
    for k in range(N_INCLUDED + 3):
        excluded = k >= N_INCLUDED
        a = assign(k)
        code = db.add_participant(a, run_digest="0" * 16, recruitment_id=f"rec{k}")
        intro = db.start_introduction(code)
        db.add_intro_step(intro, Step(0, 0, 0, 0, 0, OUTLIER, 9.0))
        if k == 1:
            db.cut_introduction(intro)
        else:
            db.add_intro_step(intro, Step(1, 0, 11, 0, DELIVERED, OUTLIER, 9.0))
            db.finish_introduction(intro)
        reward, ratings = {}, {}
        for task, m in enumerate(a.methods):
            if k == 0:  # a practice round that must not count
                rid = db.start_round(code, task, 0, practice=True)
                db.finish_round(rid, OUTLIER)
            rounds = rng.normal(BASE[m], 120.0, rounds_per_task).round(1)
            if excluded:
                rounds[:] = OUTLIER
            for r, value in enumerate(rounds):
                rid = db.start_round(code, task, r)
                db.add_persona(rid, "a chef who waits for help", replayed=task > 0)
                db.add_step(rid, _step(m, -1.0))
                if k == N_INCLUDED and task == 1 and r == 1:
                    db.cut_round(rid)
                else:
                    db.finish_round(rid, value)
            reward[m] = float(rounds.mean())
            # ratings 1..7 with many ties, TrustPOMDP a little higher
            ratings[m] = tuple(
                int(v) for v in rng.integers(3 if m == "trustpomdp" else 1, 8, 7)
            )
            attention = 2 if (k == N_INCLUDED + 1 and task == 2) else 4
            db.add_answers(code, task, ratings[m], attention)
        if k != N_INCLUDED + 2:
            db.finish_participant(code)
        if k == N_INCLUDED + 1:
            failed.append(code)
        elif excluded:
            incomplete.append(code)
        else:
            included.append(
                {"code": code, "layout": a.layout, "reward": reward, "ratings": ratings}
            )
    db.close()
    return Study(path, included, incomplete, failed)


@pytest.fixture
def make_study():
    return build_study


@pytest.fixture(scope="session")
def study(tmp_path_factory) -> Study:
    return build_study(tmp_path_factory.mktemp("study") / "study.db")
