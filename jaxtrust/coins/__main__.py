"""Train and check the coin partners: python -m jaxtrust.coins --preset fast --out DIR

    --set FIELD=VALUE (e.g. ppo.ent_coef=0.05, feint_steps=3), --resume, --force.
Writes DIR/config.json, checkpoints, models/coin_partners, summary.json and prints
the trait table.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path


def main(argv=None) -> int:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--preset", default="fast")
    p.add_argument("--layout", default=None)
    p.add_argument("--out", default=None)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE")
    p.add_argument("--resume", action="store_true")
    p.add_argument("--force", action="store_true")
    args = p.parse_args(sys.argv[1:] if argv is None else argv)
    from jaxtrust.coins.game import load
    from jaxtrust.coins.presets import coin_preset
    from jaxtrust.coins.stage import train_partners, traits_table
    from jaxtrust.kitchen.layout import LayoutError
    from jaxtrust.pipeline.cli import UsageError, fail, prepare_run_dir, update_summary
    from jaxtrust.pipeline.config import ConfigError, apply_overrides

    try:
        cfg = coin_preset(args.preset, args.layout, seed=args.seed)
        cfg = apply_overrides(cfg, args.set)
        load(cfg.layout)
        out = Path(args.out or f"runs/coins_{Path(cfg.layout).stem}_{cfg.preset}")
        prepare_run_dir(out, cfg, args.resume, args.force)
    except (ValueError, LayoutError, ConfigError, UsageError) as exc:
        return fail(str(exc))
    t0 = time.perf_counter()
    summary = train_partners(
        cfg, out, args.resume, log=lambda m: print(m, file=sys.stderr)
    )
    update_summary(out, "coin_partners", summary)
    print(traits_table(summary["members"]))
    print(json.dumps({"wall_s": round(time.perf_counter() - t0, 1), "run": str(out)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
