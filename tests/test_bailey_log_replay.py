"""The reader of Bailey-run logs (benchmarks/bailey_log_replay.py) returns the logged data."""

import re

import numpy as np
import pytest

from benchmarks.bailey_log_replay import LogError, read_log
from fastslam.sources.scenario import load_scenario
from fastslam.sources.simulator import simulate

from .test_simulator import EXAMPLE as SCENARIO


def _write_log(path, recording):
    lines = []
    for frame, pose in zip(recording.frames, recording.truth_poses, strict=True):
        lines.append("c " + " ".join(repr(float(v)) for v in (*frame.control, *pose)))
        if frame.z.shape[0] or frame.seq % 8 == 7:
            for ident, (r, b) in zip(frame.z_ids, frame.z, strict=True):
                lines.append(f"z {int(ident) + 1} {float(r)!r} {float(b)!r}")
            lines.append("o")
    path.write_text("\n".join(lines) + "\n")


def test_a_log_reads_back_as_the_frames_it_was_written_from(tmp_path):
    recording = simulate(load_scenario(SCENARIO), 3, max_time_s=20.0)
    _write_log(tmp_path / "run.log", recording)
    frames, truth = read_log(tmp_path / "run.log", 0.025)
    assert len(frames) == len(recording.frames)
    np.testing.assert_array_equal(truth, recording.truth_poses)
    for got, want in zip(frames, recording.frames, strict=True):
        np.testing.assert_array_equal(got.control, want.control)
        np.testing.assert_array_equal(got.z, want.z)
        np.testing.assert_array_equal(got.z_ids, want.z_ids)
        assert got.dt_s == 0.025 and got.t_s == pytest.approx(want.t_s)
    assert sum(f.z.shape[0] > 0 for f in frames) > 10


@pytest.mark.parametrize(
    ("text", "line"),
    [
        ("c 1 2 3\n", 1),
        ("z 1 2.0 0.1\n", 1),
        ("c 1 0 0 0 0\nz 1 2.0 0.1\nc 1 0 0 0 0\n", 3),
        ("c 1 0 0 0 0\nc 1 x 0 0 0\n", 2),
    ],
)
def test_a_malformed_log_is_rejected_naming_the_line(tmp_path, text, line):
    (tmp_path / "bad.log").write_text(text)
    with pytest.raises(LogError, match=re.escape(f"bad.log:{line}:")):
        read_log(tmp_path / "bad.log", 0.025)
