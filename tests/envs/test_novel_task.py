import numpy as np
import pytest

from densephys.envs import load_env_config
from densephys.envs.novel_task import CUBE_MASSES, CUBE_SPEEDS, CubeHitTask, search_hit

from tests.conftest import SMALL


@pytest.fixture(scope="module")
def hit_task():
    task = CubeHitTask(task_config=load_env_config("slide_collide", shape_split="test", **SMALL), obs_mode="none")
    yield task
    task.close()


def test_the_grids_are_the_papers():
    np.testing.assert_allclose(CUBE_MASSES, np.arange(11) * 0.03 + 0.40)
    np.testing.assert_allclose(CUBE_SPEEDS, np.arange(11) * 0.03 + 0.50)


def test_place_copies_the_object(hit_task):
    q = [np.cos(0.2), 0, 0, np.sin(0.2)]
    hit_task.place(3, [0.01, -0.02, 0.0, *q], mass=0.13, friction=0.45)
    pose = hit_task.object_poses()[0]
    np.testing.assert_allclose(pose[:2], [0.01, -0.02], atol=1e-6)
    assert hit_task.physics()["shape_id"][0] == 3
    np.testing.assert_allclose([hit_task.physics()["mass"][0], hit_task.physics()["friction"][0]], [0.13, 0.45], rtol=1e-6)


def test_hits_push_north_farther_for_lighter_objects_and_faster_cubes(hit_task):
    hit_task.place(3, [0, 0, 0, 1, 0, 0, 0], mass=0.15, friction=0.55)
    y = {}
    for m, v in ((0.4, 0.5), (0.7, 0.8)):
        for mass in (0.11, 0.20):
            end = hit_task.what_if_hit(0, m, v, mass=mass)[0]
            assert abs(end[0]) < 0.01 and end[1] > 0.005  # pushed north, not sideways
            y[m, v, mass] = end[1]
    np.testing.assert_allclose(hit_task.object_poses()[0, :2], [0, 0], atol=1e-7)  # restored
    assert y[0.7, 0.8, 0.11] > y[0.4, 0.5, 0.11] and y[0.7, 0.8, 0.20] > y[0.4, 0.5, 0.20]
    # elastic hit: the launch speed (1+e) m_c v / (m_c + m) falls with the object's mass
    assert y[0.7, 0.8, 0.11] > 1.2 * y[0.7, 0.8, 0.20]


def test_search_takes_the_candidate_nearest_the_target(hit_task):
    hit_task.place(3, [0, 0, 0, 1, 0, 0, 0], mass=0.15, friction=0.55)
    res = search_hit(hit_task, [0.0, 0.06])
    d = np.linalg.norm(res["ends"] - [0.0, 0.06], axis=-1)
    i, j = np.unravel_index(np.argmin(d), d.shape)
    assert (res["cube_mass"], res["cube_speed"]) == (CUBE_MASSES[i], CUBE_SPEEDS[j])
    # executing the chosen hit lands where the search simulated it
    end = hit_task.what_if_hit(0, res["cube_mass"], res["cube_speed"])[0, :2]
    np.testing.assert_allclose(end, res["predicted"], atol=2e-3)


def test_cube_friction_below_what_the_table_allows_is_refused():
    with pytest.raises(ValueError, match="cube_friction"):
        CubeHitTask(task_config=load_env_config("slide_collide", **SMALL), obs_mode="none", cube_friction=0.2)
