"""Atomic, step-numbered orbax checkpoints of arbitrary pytrees (typed PRNG keys
included)."""

from __future__ import annotations

import contextlib
import json
import logging
import os
import shutil
import tempfile
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp

from jaxtrust.rl import devices

# orbax writes it inside the tmp dir before the rename
_STEP_METADATA = "_CHECKPOINT_METADATA"
_MANAGERS: dict[tuple[str, int | None], ocp.CheckpointManager] = {}


class CheckpointMismatch(ValueError):
    """A stored checkpoint whose arrays do not fit the structure asked for (a model
    trained under another config than the run's config.json describes)."""


@contextlib.contextmanager
def _quiet():
    """Silence orbax/absl INFO/WARNING logging for the duration of a call."""
    loggers = [logging.getLogger(n) for n in ("absl", "orbax", "orbax.checkpoint")]
    levels = [lg.level for lg in loggers]
    for lg in loggers:
        lg.setLevel(logging.ERROR)
    try:
        yield
    finally:
        for lg, lv in zip(loggers, levels, strict=True):
            lg.setLevel(lv)


def _is_key(x: Any) -> bool:
    return isinstance(x, jax.Array) and jax.dtypes.issubdtype(
        x.dtype, jax.dtypes.prng_key
    )


def _to_savable(tree: Any) -> Any:
    """Host numpy copies of the leaves, typed PRNG keys as their uint32 key data: orbax
    writes numpy leaves in about half the time of device arrays (no sharding metadata or
    replica bookkeeping; 0.08 against 0.14 s for 60 small leaves), and restore reads
    them back into whatever device arrays `like` asks for."""
    return jax.device_get(
        jax.tree.map(lambda x: jax.random.key_data(x) if _is_key(x) else x, tree)
    )


def _manager(directory: str, max_to_keep: int | None = None) -> ocp.CheckpointManager:
    """Synchronous (non-async) CheckpointManager for directory, cached per (path,
    max_to_keep)."""
    path = os.path.abspath(os.fspath(directory))
    k = (path, max_to_keep)
    if k not in _MANAGERS:
        # a run over several processes: process 0 writes alone (save), each reads
        # for itself, so no process waits inside orbax for another
        me = jax.process_index()
        alone = ocp.options.MultiprocessingOptions(
            primary_host=me, active_processes={me}
        )
        opts = ocp.CheckpointManagerOptions(
            max_to_keep=max_to_keep,
            enable_async_checkpointing=False,
            create=True,
            **({"multiprocessing_options": alone} if jax.process_count() > 1 else {}),
        )
        with _quiet():
            _MANAGERS[k] = ocp.CheckpointManager(path, options=opts)
    return _MANAGERS[k]


def save(
    directory: str, step: int, pytree: Any, *, max_to_keep: int | None = None
) -> None:
    """Write pytree as checkpoint `step` under directory (atomic tmp dir + rename);
    blocks; step must be new. Every process of a run over several calls it with the
    same (whole) values: process 0 writes, and all return once it has written."""
    if devices.writer():
        mgr = _manager(directory, max_to_keep)
        with _quiet():
            mgr.reload()
            mgr.save(
                int(step), args=ocp.args.StandardSave(_to_savable(pytree)), force=True
            )
            mgr.wait_until_finished()
    devices.barrier(f"saved {os.path.abspath(directory)} {step}")


def all_steps(directory: str) -> list[int]:
    """Sorted finalized checkpoint steps under directory (tmp / half-written dirs
    excluded)."""
    if not os.path.isdir(directory):
        return []
    mgr = _manager(directory)
    with _quiet():
        mgr.reload()  # pick up checkpoints written by other managers / processes
        # orbax already skips "<step>.orbax-checkpoint-tmp-*" dirs
        steps = mgr.all_steps()
    # also skip bare step dirs orbax never finalized (no step metadata file)
    return sorted(
        s
        for s in steps
        if os.path.isfile(os.path.join(directory, str(s), _STEP_METADATA))
    )


def latest_step(directory: str) -> int | None:
    """Largest finalized checkpoint step under directory, or None."""
    steps = all_steps(directory)
    return steps[-1] if steps else None


def _check_shapes(directory, step: int, target) -> None:
    """CheckpointMismatch, before orbax starts reading, where the stored arrays' shapes
    are not those of `target` (compared as sorted lists: the trees' key orders
    differ)."""
    path = os.path.abspath(os.path.join(str(directory), str(int(step)), "default"))
    if not os.path.isdir(path):
        return  # orbax says what is missing
    with _quiet():
        meta = ocp.StandardCheckpointer().metadata(path)
    tree = getattr(getattr(meta, "item_metadata", None), "tree", None)
    if tree is None:
        return
    stored = sorted(tuple(getattr(x, "shape", ())) for x in jax.tree.leaves(tree))
    wanted = sorted(tuple(x.shape) for x in jax.tree.leaves(target))
    if stored != wanted:
        extra = sorted(set(stored) - set(wanted))[:2]
        missing = sorted(set(wanted) - set(stored))[:2]
        raise CheckpointMismatch(
            f"{directory} (step {step}) does not match what its run's config builds: "
            f"{len(stored)} stored arrays against {len(wanted)} asked for; "
            f"stored shapes {extra} where {missing} are expected"
        )


def restore(directory: str, step: int, like: Any) -> Any:
    """Restore checkpoint `step` into the structure, dtypes and key impls of `like`
    (bit-identical)."""

    # onto this process's first device, whatever devices wrote it (a stage that split
    # its seeds over the host devices is read back by a process with one; each process
    # of a run over several reads it whole)
    here = jax.sharding.SingleDeviceSharding(jax.local_devices()[0])

    def abstract(x):
        if _is_key(x):
            x = jax.random.key_data(x)
        x = np.asarray(x) if not hasattr(x, "dtype") else x
        return jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=here)

    target = jax.tree.map(abstract, like)
    _check_shapes(directory, step, target)
    mgr = _manager(directory)
    with _quiet():
        mgr.reload()
        raw = mgr.restore(int(step), args=ocp.args.StandardRestore(target))

    def finish(r, x):
        # orbax returns device-committed arrays, which would make jitted fns recompile:
        # hand back uncommitted arrays like fresh jit outputs (exact same bytes)
        r = jnp.asarray(np.asarray(r))
        return (
            jax.random.wrap_key_data(r, impl=jax.random.key_impl(x))
            if _is_key(x)
            else r
        )

    return jax.tree.map(finish, raw, like)


def restore_raw(directory: str, step: int) -> Any:
    """Checkpoint `step` as saved: nested dicts of numpy arrays (keys as their uint32
    data), for reading a model without building its structure first."""
    mgr = _manager(directory)
    with _quiet():
        mgr.reload()
        raw = mgr.restore(int(step))
    return jax.tree.map(np.asarray, raw)


def write_json(path: str, obj: Any) -> None:
    """Atomically write obj as JSON to path (tmp file in the same dir, fsync,
    os.replace); in a run over several processes, process 0 alone writes."""
    if not devices.writer():
        return
    d = os.path.dirname(os.path.abspath(path))
    os.makedirs(d, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=d, prefix=".tmp-", suffix=".json")
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(obj, f, indent=2, sort_keys=True, default=_json_default)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def _json_default(o: Any) -> Any:
    if isinstance(o, (np.ndarray, jax.Array)):
        return np.asarray(o).tolist()
    if isinstance(o, np.generic):
        return o.item()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def save_model(directory: str, pytree: Any) -> None:
    """Write a stage's final product as step 0 of `directory`, replacing an earlier one
    (from a try that stopped before its stage was recorded as done)."""
    if os.path.exists(directory) and devices.writer():
        shutil.rmtree(directory)
    save(directory, 0, pytree)
