"""Host devices: split the CPU into one XLA device per core, and shard batch axes.

XLA runs one program on one CPU core; the environment and seed axes are data
parallel, so the command lines give XLA one host device per core and shard those
axes over them. Call ``use_all_cores()`` before JAX is first imported. Also here:
the XLA:CPU code generation flags of the env benchmark.
"""

from __future__ import annotations

import os
import sys
from typing import Any, NamedTuple

import numpy as np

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


# this process's place in a run over several processes (start_processes): (index,
# count); (0, 1) for a run in one process
_PROCESS = (0, 1)


def start_processes(
    coordinator: str, num_processes: int, process_id: int, timeout: int = 60
) -> None:
    """Join a run over `num_processes` processes (one per host, or several on one)
    through the coordinator at HOST:PORT (process 0 serves it), before JAX's first
    computation; CPU collectives over gloo. The learner programs' mesh then spans
    every process's devices; each process runs the whole pipeline, the stages
    outside the learners on its own devices (the same values everywhere), and only
    process 0 writes files (writer)."""
    global _PROCESS
    import jax

    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(
        coordinator, num_processes, process_id, initialization_timeout=timeout
    )
    _PROCESS = (process_id, num_processes)


def writer() -> bool:
    """Whether this process writes the run's files: process 0 of a run over several
    processes, or the only one."""
    return _PROCESS[0] == 0


def barrier(name: str) -> None:
    """Wait until every process of a run over several gets here (a no-op in one
    process): what process 0 wrote before it, the others may read after it."""
    if _PROCESS[1] > 1:
        from jax.experimental import multihost_utils

        multihost_utils.sync_global_devices(name)


class MeshError(ValueError):
    """A --mesh that the devices or the program's sizes cannot take."""


class MeshSpec(NamedTuple):
    """The learner programs' device mesh: `replicate` devices over the row axis
    (grid points x populations x seeds; None: as many of the visible devices as
    divide it), `env` devices over each row's environments."""

    replicate: int | None = None
    env: int = 1


_MESH = MeshSpec()


def parse_mesh(text: str) -> MeshSpec:
    """MeshSpec of 'replicate=R,env=E' (either part may be left out; MeshError for
    anything else)."""
    sizes: dict[str, int] = {}
    for part in (p.strip() for p in text.split(",")):
        name, eq, value = part.partition("=")
        name = name.strip()
        if not eq or name not in MeshSpec._fields:
            raise MeshError(
                f"--mesh {text!r}: give replicate=R and/or env=E (got {part!r})"
            )
        if name in sizes:
            raise MeshError(f"--mesh {text!r}: {name} given twice")
        try:
            sizes[name] = int(value)
        except ValueError:
            raise MeshError(
                f"--mesh {name}={value.strip()!r} is not an integer"
            ) from None
        if sizes[name] < 1:
            raise MeshError(f"--mesh {name}={sizes[name]} must be at least 1")
    return MeshSpec(**sizes)


def set_mesh(spec: MeshSpec) -> None:
    """Use `spec` for the learner programs built from now on in this process."""
    global _MESH
    _MESH = spec


def current_mesh() -> MeshSpec:
    return _MESH


def check_mesh(spec: MeshSpec, rows: int, num_envs: int, what: str = "") -> None:
    """MeshError, naming both numbers, where `spec` does not divide a program of
    `rows` rows of `num_envs` envs, or asks for more devices than are visible."""
    import jax

    where = f" ({what})" if what else ""
    if spec.replicate is not None and rows % spec.replicate:
        raise MeshError(
            f"--mesh replicate={spec.replicate} does not divide the {rows} learner "
            f"rows{where}"
        )
    if num_envs % spec.env:
        raise MeshError(
            f"--mesh env={spec.env} does not divide num_envs={num_envs}{where}"
        )
    want = (spec.replicate or 1) * spec.env
    if want > jax.device_count():
        raise MeshError(
            f"--mesh replicate={spec.replicate or 1},env={spec.env} needs {want} "
            f"devices; {jax.device_count()} are visible"
        )


def start_mesh(text: str | None) -> MeshSpec | None:
    """The parsed --mesh (MeshError for a bad one), or None without one."""
    return None if text is None else parse_mesh(text)


def start_devices(spec: MeshSpec | None, fast_compile: bool) -> None:
    """One host device per core, and at least as many as the mesh asks for, before
    JAX starts (use_all_cores); fast_compile adds FAST_COMPILE_FLAGS."""
    want = 0 if spec is None else (spec.replicate or 1) * spec.env
    use_all_cores(
        max(want, os.cpu_count() or 1),
        extra_flags=FAST_COMPILE_FLAGS if fast_compile else (),
    )


def use_mesh(spec: MeshSpec | None, programs) -> None:
    """Check the mesh against every learner program [(rows, num_envs, stage)]
    (MeshError naming the numbers) and use it from now on."""
    if spec is None:
        return
    for rows, num_envs, stage in programs:
        check_mesh(spec, rows, num_envs, stage)
    set_mesh(spec)


class Layout(NamedTuple):
    """The shardings of a learner program's arrays: `rows` splits the leading row
    axis over 'replicate'; `envs` also splits axis 1 (each row's envs) over 'env';
    `shared` is replicated."""

    rows: Any
    envs: Any
    shared: Any

    @property
    def replicate(self) -> int:
        return self.rows.mesh.shape["replicate"]

    @property
    def env(self) -> int:
        return self.rows.mesh.shape["env"]


def layout(n: int, num_envs: int | None = None, spec: MeshSpec | None = None):
    """The Layout of a program of n rows (of num_envs envs each) under `spec`
    (default: set_mesh's), or None where it runs on one device. Without an explicit
    replicate size the rows go over the most visible devices that divide n."""
    import jax
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    spec = _MESH if spec is None else spec
    check_mesh(spec, n, num_envs if num_envs is not None else spec.env)
    devs = jax.devices()
    rep = spec.replicate
    if rep is None:
        room = len(devs) // spec.env
        rep = max(d for d in range(1, room + 1) if n % d == 0)
    if rep * spec.env == 1:
        return None
    grid = np.array(devs[: rep * spec.env]).reshape(rep, spec.env)
    mesh = Mesh(grid, ("replicate", "env"))
    named = lambda *axes: NamedSharding(mesh, PartitionSpec(*axes))  # noqa: E731
    return Layout(named("replicate"), named("replicate", "env"), named())


def batch_sharding(n: int):
    """A sharding that splits a leading axis of size n over the devices that divide
    it."""
    import jax
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    devs = jax.devices()
    k = max(d for d in range(1, len(devs) + 1) if n % d == 0)
    return NamedSharding(Mesh(devs[:k], ("batch",)), PartitionSpec("batch"))


def jit_over_seeds(fn, n: int, ins=None, outs=None, num_envs: int | None = None):
    """jax.jit(fn), with its rows (seeds, or grid points x seeds) split over the
    devices of the current mesh (layout): ins / outs map a Layout to fn's in_ /
    out_shardings (None: unspecified). The rows are independent programs, so
    splitting them costs no communication: on the 2-core CPU two seeds of the
    trustpomdp learner train 2.0x as fast split as on one device
    (docs/PERFORMANCE.md). Split envs (MeshSpec.env) make XLA average the gradients
    and statistics over the env devices (docs/SCALING.md)."""
    import jax

    lay = layout(n, num_envs)
    if lay is None:
        return jax.jit(fn)
    kw = {k: f(lay) for k, f in (("in_shardings", ins), ("out_shardings", outs)) if f}
    return jax.jit(fn, **kw)


def seed_devices(n: int, num_envs: int | None = None) -> int:
    """How many devices the rows of a program of n rows are split over."""
    lay = layout(n, num_envs)
    return 1 if lay is None else lay.replicate


def mesh_record(n: int, num_envs: int | None = None) -> dict:
    """The mesh a program of n rows runs on, for its stage summary."""
    lay = layout(n, num_envs)
    return {"replicate": 1, "env": 1} if lay is None else dict(lay.rows.mesh.shape)


def shard_batch(tree, n: int):
    """Place every array of a pytree with leading axis n across the devices."""
    import jax

    return jax.device_put(tree, batch_sharding(n))


def to_host(tree):
    """The pytree with every array that spans several processes' devices gathered
    whole onto each process (multihost_utils.process_allgather; a collective, so
    every process calls it at the same point); typed PRNG keys stay keys. Arrays a
    process holds whole, as every array of a one-process run, are returned as they
    are."""
    import jax

    def one(x):
        if not isinstance(x, jax.Array) or x.is_fully_addressable:
            return x
        from jax.experimental import multihost_utils

        if jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key):
            data = multihost_utils.process_allgather(jax.random.key_data(x), tiled=True)
            return jax.random.wrap_key_data(data, impl=jax.random.key_impl(x))
        return multihost_utils.process_allgather(x, tiled=True)

    return jax.tree.map(one, tree)
