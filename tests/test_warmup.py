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
import fastslam.core.kernels as kernels, fastslam.core.store as store
from fastslam.core.config import FilterConfig
from fastslam.core.filter import step
from fastslam.core.state import initial_state
from fastslam.core.warmup import warm_up
from fastslam.sources.scenario import load_scenario
from fastslam.sources.simulator import simulate

def signatures():
    return {{
        f"{{m.__name__}}.{{n}}": len(getattr(m, n).signatures)
        for m in (kernels, store) for n in dir(m)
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
        state = initial_state(recording.robot, cfg)
        for frame in recording.frames:
            state, _ = step(state, frame, recording.robot, cfg)
after = signatures()
print({{k: (before[k], v) for k, v in after.items() if v != before[k]}})
"""


def test_a_run_after_the_warm_up_compiles_nothing():
    proc = subprocess.run(
        [sys.executable, "-c", CHECK], capture_output=True, text=True, timeout=300
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "{}", proc.stdout
