"""Unknown association's gates from a simulated world's landmark spacing
(fastslam.sources.spacing)."""

import argparse
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from fastslam.apps.service_args import gate_overrides
from fastslam.core.config import FilterConfig
from fastslam.evaluation.runner import evaluate, run_filter
from fastslam.sources.scenario import load_scenario
from fastslam.sources.simulator import simulate
from fastslam.sources.spacing import (
    ACCEPT_OF_SPACING,
    NEW_OF_SPACING,
    nearest_spacing_m,
    spacing_gates,
    spacing_nis,
)

SCENARIO = Path(__file__).parent / "data" / "example_webmap.json"


def test_nearest_spacing_is_the_closest_pair_by_brute_force():
    points = np.random.default_rng(4).uniform(-50.0, 50.0, size=(200, 2))
    d = np.hypot(*(points[:, None, :] - points[None, :, :]).transpose(2, 0, 1))
    np.fill_diagonal(d, np.inf)
    assert nearest_spacing_m(points) == pytest.approx(d.min(), rel=1e-12)
    assert nearest_spacing_m(points[:1]) == math.inf


def test_webmap_gates_follow_its_spacing_and_sensor():
    scenario = load_scenario(SCENARIO)
    # Bailey's world: its nearest landmarks are 19.53 m apart; a 30 m, 1 deg sensor.
    assert nearest_spacing_m(scenario.landmarks) == pytest.approx(19.527, abs=1e-3)
    nis = (19.5269 / (30.0 * math.radians(1.0))) ** 2
    assert spacing_nis(scenario) == pytest.approx(nis, rel=1e-4)
    gates = spacing_gates(scenario)
    assert gates["gate_accept"] == pytest.approx(ACCEPT_OF_SPACING * nis, rel=1e-4)
    assert gates["gate_new"] == pytest.approx(NEW_OF_SPACING * nis, rel=1e-4)
    FilterConfig(**gates)  # valid: accept <= new


def test_a_dense_world_and_a_single_landmark_keep_the_default_gates():
    scenario = load_scenario(SCENARIO)
    defaults = FilterConfig()
    dense = replace(scenario, landmarks=np.array([[0.0, 0.0], [0.5, 0.0], [40.0, 0.0]]))
    single = replace(scenario, landmarks=np.array([[3.0, 4.0]]))
    for world in (dense, single):
        gates = spacing_gates(world)
        assert gates == {"gate_accept": defaults.gate_accept, "gate_new": defaults.gate_new}
    # A sensor twice as precise in bearing makes the same spacing four times the NIS.
    half = scenario.sensor.bearing_std_rad / 2
    sharp = replace(scenario, sensor=replace(scenario.sensor, bearing_std_rad=half))
    assert spacing_nis(sharp) == pytest.approx(4 * spacing_nis(scenario), rel=1e-12)


def _args(**kw):
    base = {"scenario": SCENARIO, "association": "unknown", "victoria": None}
    return argparse.Namespace(**(base | kw))


def test_the_cli_takes_the_spacing_gates_with_unknown_association_only():
    gates = spacing_gates(load_scenario(SCENARIO))
    assert gate_overrides(_args()) == gates
    assert gate_overrides(_args(association="known")) == {}
    assert gate_overrides(_args(association=None)) == {}  # the default, known
    # An option given wins over the world's gate.
    assert gate_overrides(_args(gate_accept=9.0)) == gates | {"gate_accept": 9.0}


def test_webmap_unknown_association_closes_the_loop_with_the_spacing_gates():
    """The whole two-loop run, 100 particles, seed 0 (docs/accuracy.md, "Unknown association"):
    with the spacing gates the map holds the 30 landmarks seen and the error is known
    association's; with the noise's gates (4 / 25) the second loop maps them again."""
    scenario = load_scenario(SCENARIO)
    recording = simulate(scenario, 0)

    def run(**kw):
        return evaluate(run_filter(recording, FilterConfig(particles=100, seed=0, **kw), False))

    known = run(association="known")
    spaced = run(association="unknown", **spacing_gates(scenario))
    narrow = run(association="unknown")
    assert known["landmarks_mapped"] == 30
    assert spaced["landmarks_mapped"] <= 31
    assert spaced["ate_rmse_m"] <= 1.2 * known["ate_rmse_m"]
    assert narrow["landmarks_mapped"] >= 45
