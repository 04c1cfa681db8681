"""Hard variants, the blind teacher, disturbances and `irdp-sim check-variant`."""

import hashlib

import numpy as np

from pipelines.sim.env import make_env


def nominal_digest(task: str, seed: int, steps: int = 25) -> str:
    """sha256 of a nominal teacher run: parameters, commands, TCP pose and wrench (rounded to 1e-6)."""
    env = make_env(task, seed=seed, image_size=(32, 32))
    obs = env.reset(seed)
    teacher = env.task.make_teacher(env)
    h = hashlib.sha256(repr(sorted(env.params.items())).encode())
    for _ in range(steps):
        res = env.step(*teacher.act(obs))
        obs = res.obs
        for a in (res.cmd_pos_m, res.pose_pos_m, res.pose_quat_xyzw, obs.wrench_tcp):
            h.update(np.round(np.asarray(a, float), 6).tobytes())
        if res.done:
            break
    env.close()
    return h.hexdigest()[:16]
