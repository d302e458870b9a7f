"""Toy PPO under device meshes, run as a subprocess by test_mesh.py with
XLA_FLAGS=--xla_force_host_platform_device_count=N (the device count is fixed when JAX
starts). Each job writes DIR/NAME.npz (the learners' parameters after UPDATES
updates) and one JSON line:

    python mesh_run.py DIR train:NAME:MESH ...   # 4 rows under MESH (replicate=R,env=E)
    python mesh_run.py DIR alone:NAME            # each row as a program of its own
    python mesh_run.py DIR layout:NAME:MESH      # only the mesh a program would get
    python mesh_run.py DIR save:NAME:MESH        # and the carry as DIR/NAME.ckpt
    python mesh_run.py DIR resume:NAME:MESH:FROM # DIR/FROM.ckpt restored (as
                                                 # NAME.restored.npz), one more chunk
"""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

import jax
import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from test_ppo import CFG as TOY  # noqa: E402
from toy_env import ToyEnv  # noqa: E402

from jaxtrust.rl import checkpoint, devices  # noqa: E402
from jaxtrust.rl.ppo import carry_shardings, make_train  # noqa: E402

ROWS = 4
UPDATES = 3
# test_ppo's toy learner, UPDATES updates in one chunk
CFG = dataclasses.replace(
    TOY, total_steps=TOY.batch_size * UPDATES, updates_per_chunk=UPDATES
)


def programs(rows: int = ROWS):
    """(init, chunk) of `rows` toy learners, jitted over the current mesh."""
    env = ToyEnv(num_agents=2, max_steps=8)
    init, chunk = make_train(CFG, env, env.default_params())
    state = carry_shardings
    v_init = devices.jit_over_seeds(
        jax.vmap(init),
        rows,
        ins=lambda lay: (lay.rows,),
        outs=state,
        num_envs=CFG.num_envs,
    )
    v_chunk = devices.jit_over_seeds(
        jax.vmap(chunk),
        rows,
        ins=lambda lay: (state(lay),),
        outs=lambda lay: (state(lay), lay.rows),
        num_envs=CFG.num_envs,
    )
    return v_init, v_chunk


def params_of(carry) -> list[np.ndarray]:
    return jax.tree.leaves(jax.device_get(carry.agents.params))


def job(out: Path, spec: str) -> dict:
    mode, name, *rest = spec.split(":")
    devices.set_mesh(devices.parse_mesh(rest[0] if rest else "replicate=1"))
    keys = jax.random.split(jax.random.key(0), ROWS)
    if mode == "layout":  # the mesh a 4-row program gets, nothing compiled
        lay = devices.layout(ROWS, CFG.num_envs)
        return {"job": spec, "mesh": dict(lay.rows.mesh.shape)}
    if mode == "alone":
        init1, chunk1 = programs(1)
        rows = [params_of(chunk1(init1(keys[i : i + 1]))[0]) for i in range(ROWS)]
        np.savez(
            out / f"{name}.npz", *(np.concatenate(x) for x in zip(*rows, strict=True))
        )
        return {"job": spec}
    v_init, v_chunk = programs()
    if mode == "resume":
        carry = checkpoint.restore(str(out / f"{rest[1]}.ckpt"), 0, v_init(keys))
        np.savez(out / f"{name}.restored.npz", *params_of(carry))
    else:
        carry = v_init(keys)
    carry, _ = v_chunk(carry)
    if mode == "save":
        checkpoint.save(str(out / f"{name}.ckpt"), 0, carry)
    np.savez(out / f"{name}.npz", *params_of(carry))
    lay = devices.layout(ROWS, CFG.num_envs)
    shape = {"replicate": 1, "env": 1} if lay is None else dict(lay.rows.mesh.shape)
    return {
        "job": spec,
        "mesh": shape,
        "obs_sharding": str(jax.tree.leaves(carry.obs)[0].sharding),
    }


if __name__ == "__main__":
    for spec in sys.argv[2:]:
        print(json.dumps(job(Path(sys.argv[1]), spec)), flush=True)
