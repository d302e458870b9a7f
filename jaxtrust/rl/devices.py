"""Host devices: split the CPU into one XLA device per core, and shard batch axes.

XLA runs one program on one CPU core; the environment and seed axes are data
parallel, so the command lines give XLA one host device per core and shard those
axes over them. Call ``use_all_cores()`` before JAX is first imported. Also here:
the XLA:CPU code generation flags of the env benchmark.
"""

from __future__ import annotations

import os
import sys

# XLA:CPU code generation for the kitchen's many small integer and table-lookup
# fusions (docs/PERFORMANCE.md): the LLVM loop emitters vectorise them along the env
# axis where the newer MLIR fusion emitters emit scalar loops, and 512-bit vectors
# suit the AVX-512 hosts. The env benchmark opts in; whether a training run gains
# depends on its network, so it is not the default.
ENV_XLA_FLAGS = (
    "--xla_cpu_use_fusion_emitters=false",
    "--xla_cpu_prefer_vector_width=512",
)


# XLA:CPU without LLVM's optimisation passes and with the older loop fusion emitters
# (which compile about twice as fast at level 0): the tiny preset and the tests, whose
# time is compilation (RunConfig.fast_compile, docs/PERFORMANCE.md)
FAST_COMPILE_FLAGS = (
    "--xla_backend_optimization_level=0",
    "--xla_cpu_use_fusion_emitters=false",
)


def _backends_ready() -> bool:
    if "jax" in sys.modules and "jax._src.xla_bridge" in sys.modules:
        from jax._src import xla_bridge

        return xla_bridge.backends_are_initialized()
    return False


def use_all_cores(count: int | None = None, extra_flags=()) -> None:
    """Ask XLA for one host device per core, unless XLA_FLAGS already says otherwise.

    extra_flags (e.g. ENV_XLA_FLAGS) are added unless XLA_FLAGS already sets them.
    Nothing changes once a JAX backend is running: then a note says which of
    extra_flags the running backend lacks.
    """
    if _backends_ready():
        running = os.environ.get("XLA_FLAGS", "").split()
        missing = [f for f in extra_flags if f not in running]
        if missing:
            print(
                f"note: XLA is already running without {' '.join(missing)}; "
                "it applies to a process that starts with it",
                file=sys.stderr,
            )
        return
    flags = os.environ.get("XLA_FLAGS", "").split()
    if not any("xla_force_host_platform_device_count" in f for f in flags):
        flags.append(
            f"--xla_force_host_platform_device_count={count or os.cpu_count() or 1}"
        )
    for flag in extra_flags:
        if not any(f.split("=")[0] == flag.split("=")[0] for f in flags):
            flags.append(flag)
    os.environ["XLA_FLAGS"] = " ".join(flags)


def batch_sharding(n: int):
    """A sharding that splits a leading axis of size n over the devices that divide
    it."""
    import jax
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    devs = jax.devices()
    k = max(d for d in range(1, len(devs) + 1) if n % d == 0)
    return NamedSharding(Mesh(devs[:k], ("batch",)), PartitionSpec("batch"))


def seed_shardings(n: int):
    """(batched, replicated) shardings for a leading seed axis of size n split over the
    host devices, or None when it cannot be split (one device, or n not divisible by
    any device count above 1). The seeds of a method are independent programs, so
    splitting them costs no communication: on the 2-core CPU two seeds of the
    trustpomdp learner train 2.0x as fast split as on one device
    (docs/PERFORMANCE.md)."""
    from jax.sharding import NamedSharding, PartitionSpec

    batched = batch_sharding(n)
    if batched.mesh.size == 1:
        return None
    return batched, NamedSharding(batched.mesh, PartitionSpec())


def jit_over_seeds(fn, n: int, ins=None, outs=None):
    """jax.jit(fn), with the seed axis split over the host devices when it splits
    (seed_shardings): ins / outs map (batched, shared) to fn's in_ / out_shardings
    (None: unspecified)."""
    import jax

    split = seed_shardings(n)
    if split is None:
        return jax.jit(fn)
    kw = {
        k: f(*split) for k, f in (("in_shardings", ins), ("out_shardings", outs)) if f
    }
    return jax.jit(fn, **kw)


def seed_devices(n: int) -> int:
    """How many host devices a seed axis of size n is split over (seed_shardings)."""
    split = seed_shardings(n)
    return 1 if split is None else split[0].mesh.size


def shard_batch(tree, n: int):
    """Place every array of a pytree with leading axis n across the devices."""
    import jax

    return jax.device_put(tree, batch_sharding(n))
