"""Physics that the interactions must show (densephys.envs.calibration), on the env's own task.

The thresholds are the task's contract: slides launch at the speed the action names whatever the
shape and friction, their free slide follows v^2 / (2 mu g), and collisions with the light elastic
striker move the object by a distance that falls steeply with its mass.
"""

import numpy as np
import pytest

from densephys.envs.calibration import run_trials, summarise

SHAPES = range(8)  # two of each family


@pytest.fixture(scope="module")
def trials(env):
    task = env.task
    mus, ms = np.array([0.4, 0.55, 0.7]), np.array([0.11, 0.155, 0.2])
    return {k: run_trials(task, k, SHAPES, mus, ms, seed=1) for k in ("slide", "collide")}


def test_slide_launches_at_the_named_speed_for_every_shape_and_friction(env, trials):
    s = summarise(trials["slide"])
    v = env.config.slide_speeds[3]
    assert abs(s["launch_mean"] - v) < 0.05 * v, s
    # measured 0.07-0.09 over shapes and frictions (box / prism corners roll against the paddle);
    # the 5 mm sphere stroke it replaced gave 0.18-0.25
    assert s["launch_cv"] < 0.10, s
    assert abs(s["launch_slope_friction"]) < 0.05, s  # no trend with friction


def test_free_slide_follows_sliding_theory_at_a_known_launch(trials):
    s = summarise(trials["slide"])
    assert -1.15 <= s["free_slope_friction"] <= -0.85, s
    assert 0.93 < s["free_to_theory"] < 1.07, s


@pytest.mark.parametrize("mu", [0.4, 0.7])
def test_friction_mapping_against_the_table(env, mu):
    """Away from the table's own friction, so that the 2 mu - mu_table material mapping counts:
    without it the free slide would be 11-13% off v^2 / (2 mu g)."""
    assert mu != env.config.table_friction
    s = summarise(run_trials(env.task, "slide", [1, 5], [mu], [0.15, 0.15, 0.15], seed=2))  # cylinders
    assert 0.95 < s["free_to_theory"] < 1.05, s


def test_collision_distance_falls_steeply_with_mass(trials):
    c = summarise(trials["collide"])
    assert c["slope_mass_fixed_friction"] <= -1.3, c  # elastic theory -2 m / (m_s + m): -1.58 on the grid
    assert c["distance_mean"] >= 0.02, c
    assert c["tipped"] < 0.05, c


def test_calibration_refuses_bad_input(env):
    with pytest.raises(ValueError, match="kind"):
        run_trials(env.task, "push", [0], [0.5], [0.15])
    with pytest.raises(ValueError, match="one kind"):
        summarise([dict(kind="slide"), dict(kind="collide")])
