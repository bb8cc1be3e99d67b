"""Compile (or load from numba's on-disk cache) every compiled kernel before it is needed.

A kernel compiles on its first call: several seconds for all of them on a machine that has no
cache yet, about 0.3 s to load them from the cache. Each service warms up before it declares
itself ready, so that no frame ever waits for a compiler; `fastslam demo` warms up once before
it starts its processes, so that they find the cache written.
"""

from __future__ import annotations

from itertools import product

import numpy as np

from fastslam.core.config import FilterConfig, RobotModel
from fastslam.core.frames import Frame
from fastslam.core.state import PriorMap, initial_state


def warm_up() -> None:
    """Run every compiled path once on tiny inputs: the step in both association modes, both
    step orders and both motion models, from an empty map and from a prior map, and with
    frames whose arrays are read-only (numba compiles a kernel apart for read-only arrays:
    2.5 s for the proposal's, which would otherwise fall on a robot's first onboard frame of
    a simulated or replayed run); frames without observations (the coast, caught up at the
    next frame); and a sweep of the store."""
    from fastslam.core.config import MotionConfig
    from fastslam.core.filter import step  # after the config: filter imports the kernels

    prior = PriorMap(
        np.array([1, 2], dtype=np.int64),
        np.array([[10.0, 1.0], [11.0, -4.0]]),
        np.tile(0.01 * np.eye(2), (2, 1, 1)),
    )
    z = [[10.0, 0.1], [12.0, -0.3], [5.0, 0.4]]
    for kind in ("bicycle", "unicycle"):
        robot = RobotModel(motion=MotionConfig(kind=kind))
        for association, order in product(("known", "unknown"), ("resample_first", "draw_first")):
            cfg = FilterConfig(
                particles=3, association=association, order=order, resample_threshold=1.0
            )
            for start, frozen in ((None, False), (prior, False), (None, True)):
                state = initial_state(robot, cfg, start)
                for seq in range(5):  # frame 3 without observations: a coast, caught up at 4
                    seen = (z, [1, 2, 3]) if seq != 3 else (np.zeros((0, 2)), [])
                    frame = Frame.make(seq, 0.025 * (seq + 1), 0.025, [3.0, 0.1], *seen)
                    if frozen:  # as the simulator and the dataset readers give them
                        for array in (frame.control, frame.z, frame.z_ids):
                            array.setflags(write=False)
                    state, _ = step(state, frame, robot, cfg)
                state.landmarks._pool._sweep()


if __name__ == "__main__":
    warm_up()
