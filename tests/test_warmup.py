"""After `warm_up()`, no step of a run compiles a kernel: a frame never waits for numba.

numba compiles a kernel apart for each argument type it meets, read-only arrays included (the
simulator's frames are read-only). Checked in a fresh process, where only what warm_up and
the run itself compiled or loaded is there to see.
"""

import subprocess
import sys
from pathlib import Path

SCENARIO = Path(__file__).parent / "data" / "example_webmap.json"

CHECK = f"""
from numba.core.registry import CPUDispatcher
import numpy as np
import fastslam.core.coast as coast, fastslam.core.kernels as kernels, fastslam.core.store as store
from cloud_tracker.track import Track
from fastslam.core.mapping import map_slices
from fastslam.net import wire
from fastslam.net.messages import job_fields, record_fields, record_from
from particle_workers.service import compute
from fastslam.core.config import FilterConfig
from fastslam.core.filter import step
from fastslam.core.state import initial_state
from fastslam.core.warmup import warm_up
from fastslam.sources.scenario import load_scenario
from fastslam.sources.simulator import simulate

def signatures():
    return {{
        f"{{m.__name__}}.{{n}}": len(getattr(m, n).signatures)
        for m in (coast, kernels, store) for n in dir(m)
        if isinstance(getattr(m, n), CPUDispatcher)
    }}

recording = simulate(load_scenario({str(SCENARIO)!r}), 1, max_time_s=30)  # its own draws
# The case warm_up must cover: the simulator's observations are read-only.
assert not any(f.z.flags.writeable for f in recording.frames if len(f.z))
warm_up()
before = signatures()
assert any(before.values())
for order in ("resample_first", "draw_first"):
    for association in ("known", "unknown"):
        cfg = FilterConfig(particles=20, seed=1, order=order, association=association)
        state, record = initial_state(recording.robot, cfg), None
        for frame in recording.frames:
            state, info = step(state, frame, recording.robot, cfg)
            record = info.record or record
        # A worker's job as the tracker sends it (known association: the rows as last drawn,
        # the frames since to predict; unknown: predicted, none), decoded as the worker does.
        frame = next(f for f in recording.frames[::-1] if len(f.z))
        controls = np.array([frame.control] * 3)
        moves = [(controls, np.full(3, frame.dt_s))] if association == "known" else []
        moves.append((controls[:0], np.zeros(0)))
        slices = map_slices(state, state.poses, frame.z_ids, recording.robot.sensor,
                            association, cfg.candidate_margin_m)
        for move in moves:
            for cov in (state.pose_cov[:0], state.pose_cov):
                job = job_fields("r", frame.seq, 0, 20, recording.robot, cfg, state.poses, cov,
                                 move, frame.z, slices, 0)
                compute(wire.decode(wire.encode("track_job", job), "track_job"))
        # A tracker that replayed its journal: a record's rows as decoded, then a coast.
        track = Track.start("r", recording.robot, cfg, ("", ""))
        track.take_record(record_from(wire.decode(
            wire.encode("record", record_fields(record, -1)), "record")))
        track.coast_frame(next(f for f in recording.frames if not len(f.z)))
after = signatures()
print({{k: (before[k], v) for k, v in after.items() if v != before[k]}})
"""


def test_a_run_after_the_warm_up_compiles_nothing():
    proc = subprocess.run(
        [sys.executable, "-c", CHECK], capture_output=True, text=True, timeout=300
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "{}", proc.stdout
