"""Benchmarks: ``python -m jaxtrust.bench env|train|coplay|gated|sweep|play [--json]``
(train and gated: bench/ppo.py, coplay: bench/coplay.py, sweep: bench/sweep.py, play:
bench/play.py; ``coplay --seeds N [--run runs/NAME] [--compare] [--mesh M ...]``;
``gated [--minibatch-size ROWS]``;
``sweep --points 8 [--learner pomdp] [--seeds 1]``;
``play --players 8 [--steps 200] [--run RUN|pretrained:NAME] [--key-ms 100]``).

env: 4096 kitchens vmapped, a lax.scan of 1000 steps of random high-level actions,
timed after compilation (best of 5 runs), the environment axis sharded over one XLA
device per core.
Prints steps per second, compile time, JAX version, device and the XLA flags.
``--default-codegen`` leaves out devices.ENV_XLA_FLAGS (see docs/PERFORMANCE.md).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time

from jaxtrust.rl.devices import ENV_XLA_FLAGS, batch_sharding, use_all_cores

use_all_cores()

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
from jax.sharding import NamedSharding, PartitionSpec  # noqa: E402

from jaxtrust.kitchen import env as kitchen  # noqa: E402
from jaxtrust.kitchen.constants import NUM_HL_ACTIONS  # noqa: E402


def random_actions(key, num_envs: int) -> jax.Array:
    """int32 [2, num_envs] uniform high-level actions, two from each random 32-bit word.

    Each 16-bit half h gives (h * NUM_HL_ACTIONS) >> 16 (bias below 2e-4): a quarter of
    the random bits and threefry work of jax.random.randint, which draws two words
    per value and would cost a third of the time of a step here.
    """
    bits = jax.random.bits(key, (num_envs,), jnp.uint32)
    halves = jnp.stack([bits & 0xFFFF, bits >> 16])
    return ((halves * NUM_HL_ACTIONS) >> 16).astype(jnp.int32)


def bench_env(
    layout: str = "resource_asymmetry",
    num_envs: int = 4096,
    steps: int = 1000,
    repeats: int = 5,
) -> dict:
    """Measure vmapped environment steps per second (random high-level actions)."""
    params = kitchen.make_params(layout)
    sharding = batch_sharding(num_envs)
    agents_by_env = NamedSharding(sharding.mesh, PartitionSpec(None, *sharding.spec))

    def run(key, state):
        def body(carry, _):
            state, key, acc = carry
            key, k_act, k_env = jax.random.split(key, 3)
            # drawn sharded like the envs, agents first: vmapped over axis 1
            actions = jax.lax.with_sharding_constraint(
                random_actions(k_act, num_envs), agents_by_env
            )
            obs, state, reward, done, _ = jax.vmap(
                kitchen.step, in_axes=(0, 0, 1, None)
            )(jax.random.split(k_env, num_envs), state, actions, params)
            # per-environment sums: no cross-device reduction inside the loop
            return (state, key, acc + reward[:, 0] + obs.sum((1, 2))), None

        acc0 = jnp.zeros(num_envs, jnp.float32)
        (state, _, acc), _ = jax.lax.scan(body, (state, key, acc0), None, steps)
        return acc

    _, state = jax.vmap(kitchen.reset, in_axes=(0, None))(
        jax.random.split(jax.random.key(0), num_envs), params
    )
    state = jax.device_put(state, sharding)
    fn = jax.jit(run)
    t0 = time.perf_counter()
    compiled = fn.lower(jax.random.key(0), state).compile()
    compile_s = time.perf_counter() - t0
    compiled(jax.random.key(0), state).block_until_ready()  # warm-up
    best = float("inf")
    for r in range(repeats):
        t0 = time.perf_counter()
        compiled(jax.random.key(r + 1), state).block_until_ready()
        best = min(best, time.perf_counter() - t0)
    return {
        "bench": "env",
        "layout": layout,
        "num_envs": num_envs,
        "steps": steps,
        "env_steps_per_s": num_envs * steps / best,
        "best_s": best,
        "compile_s": compile_s,
        "jax": jax.__version__,
        "device": str(jax.devices()[0].device_kind),
        "devices": len(state.pos.sharding.device_set),
        "platform": platform.processor() or platform.machine(),
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
    }


def bench_train(
    layout: str = "resource_asymmetry",
    num_envs: int | None = None,
    steps: int | None = None,
    minibatch_size: int | None = None,
) -> dict:
    """PPO training throughput (jaxtrust.bench.ppo), with the paper's networks."""
    from jaxtrust.bench.ppo import bench_train as run

    kw = {
        k: v
        for k, v in dict(
            num_envs=num_envs, num_steps=steps, minibatch_size=minibatch_size
        ).items()
        if v is not None
    }
    return run(layout=layout, **kw)


def bench_coplay(
    layout: str = "resource_asymmetry",
    seeds: int = 1,
    run: str | None = None,
    compare: bool = False,
    learners=None,
    meshes=None,
    **_,
) -> dict:
    """Co-play training throughput per learner, fast preset (jaxtrust.bench.ppo)."""
    from jaxtrust.bench.coplay import LEARNERS
    from jaxtrust.bench.coplay import bench_coplay as bench

    return bench(
        layout=layout,
        seeds=seeds,
        run=run,
        compare=compare,
        learners=learners or LEARNERS,
        meshes=meshes,
    )


def bench_gated(rows: int | None = None, **_) -> dict:
    """The gated network's gradient step per gate_impl (jaxtrust.bench.ppo)."""
    from jaxtrust.bench.ppo import bench_gated as bench

    return bench(**({} if rows is None else {"rows": rows}))


def bench_sweep(points: int = 8, seeds: int = 1, learner: str = "pomdp", **_) -> dict:
    """A sweep's wall time three ways, compile included (jaxtrust.bench.sweep)."""
    from jaxtrust.bench.sweep import bench_sweep as bench

    return bench(points=points, seeds=seeds, learner=learner)


def bench_play(
    players: int = 8,
    steps: int | None = None,
    run: str | None = None,
    key_ms: float = 100.0,
    command: str | None = None,
    **_,
) -> dict:
    """The play server's step latency under scripted players (jaxtrust.bench.play)."""
    from jaxtrust.bench.play import bench_play as bench

    return bench(
        players=players,
        steps=200 if steps is None else steps,
        run=run,
        key_ms=key_ms,
        command=command,
    )


BENCHES = {
    "env": bench_env,
    "train": bench_train,
    "coplay": bench_coplay,
    "gated": bench_gated,
    "sweep": bench_sweep,
    "play": bench_play,
}
CODEGEN_FLAGS = {"env": ENV_XLA_FLAGS}  # XLA flags each benchmark runs with


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m jaxtrust.bench")
    parser.add_argument("which", choices=sorted(BENCHES))
    parser.add_argument("--json", action="store_true", help="print one JSON line")
    parser.add_argument("--layout", default="resource_asymmetry")
    parser.add_argument(
        "--num-envs", type=int, default=None, help="env: 4096; train: 256"
    )
    parser.add_argument(
        "--steps",
        type=int,
        default=None,
        help="env: scan length, 1000; train: rollout length, 128; play: the round "
        "steps each player plays, 200",
    )
    parser.add_argument(
        "--minibatch-size",
        type=int,
        default=None,
        help="train: 4096; gated: the rows of a gradient step, 2048",
    )
    parser.add_argument(
        "--seeds",
        type=int,
        default=1,
        help="coplay: seeds trained side by side, split over the host "
        "devices when their count divides it",
    )
    parser.add_argument(
        "--run",
        default=None,
        help="coplay: a run directory whose trained trustees, belief "
        "model and config to use (default: random ones, fast preset); play: the "
        "run served, as python -m jaxtrust.play --run takes it (default "
        "pretrained:divided_room)",
    )
    parser.add_argument(
        "--compare",
        action="store_true",
        help="coplay: also time the reference implementations (the "
        "gated copies, every partner network on every env), "
        "interleaved in this process, and print the ratios",
    )
    parser.add_argument(
        "--learners",
        default=None,
        help="coplay: a comma-separated subset of trustpomdp, "
        "trustpomdp_continuous, pomdp, fcp, mep (default: all)",
    )
    parser.add_argument(
        "--mesh",
        action="append",
        default=None,
        metavar="replicate=R,env=E",
        help="coplay: time the learners under this device mesh (repeatable: "
        "each mesh interleaved with the others; docs/SCALING.md)",
    )
    parser.add_argument(
        "--points", type=int, default=8, help="sweep: grid points (default 8)"
    )
    parser.add_argument(
        "--learner",
        default="pomdp",
        help="sweep: the co-play learner swept (trustpomdp, "
        "trustpomdp_continuous, pomdp; default pomdp)",
    )
    parser.add_argument(
        "--players", type=int, default=8, help="play: scripted players (default 8)"
    )
    parser.add_argument(
        "--key-ms",
        type=float,
        default=100.0,
        help="play: the shortest time between a player's keys, ms (default 100; "
        "0: each key as soon as the last one's reply is in)",
    )
    parser.add_argument(
        "--default-codegen",
        action="store_true",
        help="run without the benchmark's XLA code generation flags",
    )
    args = parser.parse_args(argv)
    if not args.default_codegen:
        use_all_cores(
            extra_flags=CODEGEN_FLAGS.get(args.which, ())
        )  # before any backend
    kw = {
        k: v
        for k, v in dict(num_envs=args.num_envs, steps=args.steps).items()
        if v is not None
    }
    if args.which == "train" and args.minibatch_size is not None:
        kw["minibatch_size"] = args.minibatch_size
    if args.which == "gated":
        if args.minibatch_size is not None and args.minibatch_size < 1:
            from jaxtrust.pipeline.cli import fail

            return fail("--minibatch-size must be at least 1")
        kw = {"rows": args.minibatch_size}
    if args.which == "sweep":
        from jaxtrust.methods.trustor import METHODS
        from jaxtrust.pipeline.cli import fail

        if args.points < 1 or args.seeds < 1:
            return fail("--points and --seeds must be at least 1")
        if args.learner not in METHODS:
            return fail(f"--learner {args.learner}: one of {', '.join(METHODS)}")
        kw = dict(points=args.points, seeds=args.seeds, learner=args.learner)
    if args.which == "coplay":
        from pathlib import Path

        from jaxtrust.pipeline.cli import UsageError, fail, load_run

        try:
            if args.seeds < 1:
                raise UsageError("--seeds must be at least 1")
            if args.run is not None:
                load_run(
                    Path(args.run)
                )  # one clear message for a directory without a run
        except UsageError as exc:
            return fail(str(exc))
        from jaxtrust.bench.coplay import LEARNERS
        from jaxtrust.pipeline.cli import select_stages

        try:
            learners = (
                None
                if args.learners is None
                else select_stages(args.learners, LEARNERS, "learner")
            )
        except UsageError as exc:
            return fail(str(exc))
        kw.update(
            seeds=args.seeds,
            run=args.run,
            compare=args.compare,
            learners=learners,
            meshes=args.mesh,
        )
    if args.which == "play":
        import importlib.util

        from jaxtrust.pipeline.cli import fail
        from jaxtrust.play.__main__ import SERVER_MODULES

        # the server's modules and the players' websockets client: the [play] extra
        need = (*SERVER_MODULES, "websockets")
        if missing := [m for m in need if importlib.util.find_spec(m) is None]:
            return fail(
                f"bench play needs {', '.join(missing)}: "
                'pip install -e ".[play]" (or pip install "jaxtrust[play]")'
            )
        if args.players < 1 or (args.steps is not None and args.steps < 1):
            return fail("--players and --steps must be at least 1")
        if args.key_ms < 0:
            return fail("--key-ms must be at least 0")
        line = sys.argv[1:] if argv is None else list(argv)
        kw.update(
            players=args.players,
            run=args.run,
            key_ms=args.key_ms,
            command=" ".join(["python -m jaxtrust.bench", *line]),
        )
    from jaxtrust.kitchen.layout import LayoutError
    from jaxtrust.pipeline.cli import UsageError, fail
    from jaxtrust.rl.devices import MeshError
    from jaxtrust.study.schema import StudyError

    try:
        res = BENCHES[args.which](layout=args.layout, **kw)
    # raised before anything compiles: a mesh that does not fit; play: a run, layout
    # or database the server refuses
    except (MeshError, UsageError, LayoutError, StudyError) as exc:
        return fail(str(exc))
    if args.json:
        print(json.dumps(res))
    else:
        for k, v in res.items():
            print(f"{k:>16}: {v:,.1f}" if isinstance(v, float) else f"{k:>16}: {v}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
