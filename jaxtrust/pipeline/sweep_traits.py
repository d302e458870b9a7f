"""The trustee traits of a sweep (``eval.py --run SWEEP --trustees``): every grid
point's ten trustees beside their paired partners, and for each swept ABI field the
trait its equation governs, averaged over the members it reaches and the other
fields' values, per value.

- ``trustee.alpha_high_b`` (Eq. 2, the helpers' weight on their own credit): the
  high-benevolence members' hand-overs (items they put on the counter that their
  partner takes);
- ``trustee.delta_low_i`` (Eq. 3, the low-integrity members' weight per violation):
  their bad-lettuce pick-ups;
- ``trustee.low_ability_beta`` (Eq. 1, softmax(beta * logits)): the low-ability
  members' action entropy.

With ``population`` swept (``--populations P``), it also sets the replicate
populations side by side: per member and trait, the value in each population (the mean
over the points of that population) and the spread between them, the variation that a
single population hides.

The traits are those each point's trustee stage measured when it was saved (with its
own beta, ``trustee.eval_episodes`` episodes per member), or rolled out again with
``--episodes N``. Writes SWEEP/trustee_traits.csv (one row per point and member),
SWEEP/trustee_traits.json and SWEEP/trustee_traits.md.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import NamedTuple

import numpy as np

from jaxtrust.pipeline.cli import UsageError, load_run
from jaxtrust.pipeline.sweep import SWEEP_FILE
from jaxtrust.rl import checkpoint
from jaxtrust.trust import trustees


class Governs(NamedTuple):
    """The trait a swept field governs: which members, which trait column, which way
    it should move as the field rises (+1 up, -1 down) and the equation's reason."""

    members: str  # the substring of a member name that selects them
    trait: str
    sign: int
    why: str


GOVERNS = {
    "trustee.alpha_high_b": Governs(
        "_highB",
        "handovers_to_partner",
        -1,
        "Eq. 2: more weight on its own credit, less on the partner's",
    ),
    "trustee.delta_low_i": Governs(
        "_lowI",
        "trustee_bad_lettuce",
        +1,
        "Eq. 3: more reward per norm violation",
    ),
    "trustee.low_ability_beta": Governs(
        "lowA_",
        "trustee_entropy",
        -1,
        "Eq. 1: softmax(beta * logits) sharpens as beta rises",
    ),
}


def point_traits(sweep: Path, point: str, episodes: int | None) -> list[dict]:
    """A point's trait rows: its summary's, or rolled out again with `episodes`."""
    run = sweep / "points" / point
    summ = json.loads((run / "summary.json").read_text())["stages"].get("trustees")
    if summ is None:
        raise UsageError(f"{run} has no trained trustees (run the sweep's trustees)")
    if episodes is None:
        return summ["members"]
    cfg = load_run(run)
    return trustees.evaluate(cfg, trustees.load_pairs(cfg, run), episodes=episodes)


def summarise(record: dict, traits: dict) -> list[dict]:
    """Per governed swept field: per value the mean trait over the members it
    reaches and the other fields' values, and whether it moves as the equation
    says (its sign from the lowest to the highest value, and monotone)."""
    out = []
    for field in record["fields"]:
        if field not in GOVERNS:
            continue
        g = GOVERNS[field]
        levels = sorted({p["values"][field] for p in record["points"]})
        means, per_member = [], {}
        for v in levels:
            vals = []
            for p in record["points"]:
                if p["values"][field] != v:
                    continue
                for r in traits[p["name"]]:
                    if g.members in r["name"]:
                        vals.append(r[g.trait])
                        per_member.setdefault(r["name"], {}).setdefault(v, []).append(
                            r[g.trait]
                        )
            means.append(float(np.mean(vals)))
        steps = np.sign(np.diff(means))
        out.append(
            dict(
                field=field,
                trait=g.trait,
                members=g.members.strip("_"),
                expected="falls" if g.sign < 0 else "rises",
                why=g.why,
                values=levels,
                mean=[round(m, 3) for m in means],
                per_member={
                    m: [round(float(np.mean(d[v])), 3) for v in levels]
                    for m, d in per_member.items()
                },
                as_expected=bool(np.sign(means[-1] - means[0]) == g.sign),
                monotone=bool(np.all(steps == g.sign)),
            )
        )
    return out


# the traits set side by side across replicate populations
POPULATION_TRAITS = (
    "team_return",
    "handovers_to_partner",
    "trustee_bad_lettuce",
    "trustee_salads",
    "trustee_entropy",
)


def populations(record: dict, traits: dict) -> dict | None:
    """With `population` swept: {"populations": [...], "members": {member: {trait:
    {"values": [per population], "spread": max - min}}}}; None without it."""
    if "population" not in record["fields"]:
        return None
    pops = sorted({p["values"]["population"] for p in record["points"]})
    members: dict = {}
    for trait in POPULATION_TRAITS:
        for k in pops:
            pts = [
                p["name"] for p in record["points"] if p["values"]["population"] == k
            ]
            for name in dict.fromkeys(r["name"] for r in traits[pts[0]]):
                vals = [r[trait] for q in pts for r in traits[q] if r["name"] == name]
                members.setdefault(name, {}).setdefault(trait, []).append(
                    float(np.mean(vals))
                )
    return {
        "populations": pops,
        "members": {
            m: {
                t: {
                    "values": [round(x, 3) for x in v],
                    "spread": round(max(v) - min(v), 3),
                }
                for t, v in d.items()
            }
            for m, d in members.items()
        },
    }


def population_markdown(pop: dict) -> list[str]:
    cols = pop["populations"]
    lines = [
        "## Replicate populations",
        "Each member's traits in each population (the spread: largest minus smallest).",
        "",
    ]
    for trait in POPULATION_TRAITS:
        lines += [
            f"### {trait}",
            "",
            "| member | " + " | ".join(f"population {c}" for c in cols) + " | spread |",
            "|---|" + "---:|" * (len(cols) + 1),
            *(
                f"| {m} | "
                + " | ".join(f"{x:g}" for x in d[trait]["values"])
                + f" | {d[trait]['spread']:g} |"
                for m, d in pop["members"].items()
            ),
            "",
        ]
    return lines


def markdown(rows: list[dict], layout: str, source: str, pop=None) -> str:
    lines = [f"Trustee traits of the sweep, {layout} ({source})", ""]
    for r in rows:
        vals = ", ".join(map(str, r["values"]))
        lines += [
            f"## {r['field']} ({vals}): {r['trait']} of the {r['members']} members",
            f"Expected: {r['expected']} ({r['why']}). Observed: "
            + ("as expected" if r["as_expected"] else "NOT as expected")
            + ("" if r["monotone"] else ", not monotone")
            + ".",
            "",
            "| member | " + " | ".join(map(str, r["values"])) + " |",
            "|---|" + "---|" * len(r["values"]),
            "| mean | " + " | ".join(f"{x:.3f}" for x in r["mean"]) + " |",
            *(
                f"| {m} | " + " | ".join(f"{x:.3f}" for x in xs) + " |"
                for m, xs in r["per_member"].items()
            ),
            "",
        ]
    if pop is not None:
        lines += population_markdown(pop)
    if not rows and pop is None:
        lines.append(
            "No swept field governs a trait here (sweep "
            + ", ".join(GOVERNS)
            + "); the per-point traits are in trustee_traits.csv."
        )
    return "\n".join(lines)


def main(sweep: Path, episodes: int | None) -> int:
    """eval.py --run SWEEP --trustees: write the files, print the table."""
    record = json.loads((sweep / SWEEP_FILE).read_text())
    traits = {
        p["name"]: point_traits(sweep, p["name"], episodes) for p in record["points"]
    }
    rows = summarise(record, traits)
    layout = record["base"]["layout"]
    source = (
        f"{episodes} episodes per member"
        if episodes
        else "the traits each point's stage measured"
    )
    with open(sweep / "trustee_traits.csv", "w", newline="") as f:
        keys = list(traits[record["points"][0]["name"]][0])
        w = csv.writer(f)
        w.writerow(["point", *record["fields"], *keys])
        for p in record["points"]:
            for r in traits[p["name"]]:
                w.writerow(
                    [p["name"], *(p["values"][x] for x in record["fields"])]
                    + [
                        ",".join(map(str, r[k])) if isinstance(r[k], list) else r[k]
                        for k in keys
                    ]
                )
    pop = populations(record, traits)
    checkpoint.write_json(
        str(sweep / "trustee_traits.json"),
        {"layout": layout, "source": source, "fields": rows, "populations": pop},
    )
    text = markdown(rows, layout, source, pop)
    (sweep / "trustee_traits.md").write_text(text + "\n")
    print(text)
    return 0
