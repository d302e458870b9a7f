"""``python -m jaxtrust.demo``: one episode of a trained belief learner with one
partner, drawn as a GIF with the learner's A, B and I belief beside the kitchen at
every step.

    python -m jaxtrust.demo --run pretrained:divided_room \\
        --partner pass_dirty_lettuce --gif out.gif
    python -m jaxtrust.demo --run runs/ra --partner switch:high_to_low --gif ra.gif
    python -m jaxtrust.demo --run runs/ra --partners mine.py --partner late_helper

--partner is a registered rule-based partner (the C.2 set, or one that --partners
FILE.py registers), or switch:KIND, a partner whose benevolence switches at the
layout's switch step (KIND: high_to_low, low_to_high, always_high, always_low; the
default is switch:high_to_low). The learner acts greedily. A shipped run is read
from a temporary copy, never written to.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

from jaxtrust.rl.devices import use_all_cores


def _args(argv):
    p = argparse.ArgumentParser(
        prog="python -m jaxtrust.demo",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--run", required=True, help="run directory or pretrained:NAME")
    p.add_argument(
        "--partner",
        default="switch:high_to_low",
        help="partner name or switch:KIND (default switch:high_to_low)",
    )
    p.add_argument("--partners", help="FILE.py[:NAME,...] registering more partners")
    p.add_argument(
        "--method",
        default="trustpomdp",
        help="a belief method: trustpomdp (default) or trustpomdp_continuous",
    )
    p.add_argument(
        "--seed-index", type=int, default=0, help="which of the run's learners"
    )
    p.add_argument("--seed", type=int, default=0, help="rollout key (default 0)")
    p.add_argument("--steps", type=int, help="steps to play (default: the episode)")
    p.add_argument(
        "--every", type=int, default=1, help="draw every K-th step (default 1)"
    )
    p.add_argument("--fps", type=int, default=8, help="GIF frames per second")
    p.add_argument(
        "--gif",
        help="where to write (.gif, or .png for the last frame; default "
        "runs/demo/LAYOUT_METHOD_PARTNER.gif)",
    )
    return p.parse_args(argv)


def _run(args, run: Path) -> int:
    from jaxtrust.eval import belief_gif, evaluation, user_partners
    from jaxtrust.kitchen import env as kitchen
    from jaxtrust.kitchen import partners
    from jaxtrust.kitchen.layout import load
    from jaxtrust.pipeline.cli import UsageError, load_run

    cfg = load_run(run)
    if not evaluation.uses_belief(args.method):
        raise UsageError(
            f"--method {args.method}: not a belief method (trustpomdp, "
            "trustpomdp_continuous)"
        )
    if args.method not in evaluation.trained_methods(run):
        raise UsageError(f"{run} has no trained {args.method}")
    if not 0 <= args.seed_index < cfg.seeds:
        raise UsageError(
            f"--seed-index {args.seed_index}: the run has {cfg.seeds} learners "
            f"(0 to {cfg.seeds - 1})"
        )
    for flag, v in (("--steps", args.steps), ("--every", args.every)):
        if v is not None and v <= 0:
            raise UsageError(f"{flag} must be positive")
    if args.fps <= 0:
        raise UsageError("--fps must be positive")
    lay = load(cfg.layout)
    if args.partners is not None:
        user_partners.load(args.partners, kitchen.make_params(lay))
    if args.partner.startswith("switch:"):
        kind = args.partner[len("switch:") :]
        if kind not in partners.SWITCHES:
            raise UsageError(
                f"--partner {args.partner}: no switching kind {kind!r} (known: "
                f"{', '.join(partners.SWITCH_KINDS)})"
            )
    elif args.partner not in partners.REGISTRY:
        raise UsageError(
            f"--partner {args.partner}: no such partner (known: "
            f"{', '.join(partners.REGISTRY)}, or switch:KIND)"
        )
    if args.steps is not None and args.steps > lay.max_steps:
        raise UsageError(f"--steps {args.steps}: the episode has {lay.max_steps}")
    tag = args.partner.replace(":", "_")
    out = Path(args.gif or f"runs/demo/{lay.name}_{args.method}_{tag}.gif")
    ep = evaluation.belief_episode(
        cfg, run, args.method, args.partner, args.seed_index, args.seed, args.steps
    )
    title = f"{args.method} seed {args.seed_index} with {args.partner}"
    path = belief_gif.write(ep, lay, out, title, args.every, args.fps)
    b = ep["belief"][-1]
    print(
        f"{lay.name}: {title}: team return {ep['return']:.0f}, "
        f"{int(ep['put_down'].sum())} partner put-downs, waits "
        f"{ep['waits'].mean():.0%} of the steps; belief at the end A {b[0]:.2f}, "
        f"B {b[1]:.2f}, I {b[2]:.2f}\nwrote {path} ({path.stat().st_size / 1024:.0f} "
        "KiB)"
    )
    return 0


def main(argv=None) -> int:
    args = _args(sys.argv[1:] if argv is None else argv)
    use_all_cores()
    from jaxtrust import pretrained
    from jaxtrust.eval.user_partners import PartnerFileError
    from jaxtrust.kitchen.layout import LayoutError
    from jaxtrust.pipeline.cli import UsageError, fail

    try:
        if args.run.startswith(pretrained.PREFIX):
            name = args.run[len(pretrained.PREFIX) :]
            with tempfile.TemporaryDirectory(prefix="jaxtrust-demo-") as tmp:
                run = pretrained.materialise(name, Path(tmp) / name)
                return _run(args, run)
        return _run(args, Path(args.run))
    except (UsageError, PartnerFileError, LayoutError) as exc:
        return fail(str(exc))


if __name__ == "__main__":
    sys.exit(main())
