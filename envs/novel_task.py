"""The novel collision task (paper 4.4): an auxiliary cube is launched at the object so that the
object slides to a target, with the cube's mass and speed chosen by simulating the hit with the
object's (decoded) properties.

:class:`CubeHitTask` is :class:`~densephys.envs.task.DensePhysTask` plus one dynamic cube, parked
out of the scene until :meth:`CubeHitTask.hit` places it ``gap`` metres south (-y) of the
object's bounding radius and launches it north (+y) at a given speed; the run ends when everything
rests. The cube-object contact is elastic like the striker's (``collision_restitution``), the cube
slides on the table with nominal friction ``cube_friction``. :meth:`CubeHitTask.what_if_hit`
simulates a hit with replaced object properties and restores the scene, with no rendering, so a
planner can try every candidate: :func:`search_hit` tries the paper's 11 x 11 grid of cube masses
and speeds (:data:`CUBE_MASSES`, :data:`CUBE_SPEEDS`).

Cube friction. PhysX averages the friction coefficients of the two materials in contact, and the
table's is ``table_friction`` (0.5), so the lowest nominal friction of anything on the table is
0.25 (a material of friction 0). The paper's cube has 0.2; ours has 0.25, the nearest we can make.
"""

from __future__ import annotations


import numpy as np
import sapien

from densephys.envs.task import DensePhysTask, TaskConfig

__all__ = ["CubeHitTask", "CUBE_MASSES", "CUBE_SPEEDS", "search_hit"]

CUBE_MASSES = np.round(np.arange(0.40, 0.70 + 1e-9, 0.03), 4)
"""Cube masses (kg) a planner chooses from: 0.40, 0.43, ..., 0.70 (11 values)."""
CUBE_SPEEDS = np.round(np.arange(0.50, 0.80 + 1e-9, 0.03), 4)
"""Cube launch speeds (m/s): 0.50, 0.53, ..., 0.80 (11 values)."""

_CUBE_PARK = np.array([5.0, 2.0, 1.0])


class CubeHitTask(DensePhysTask):
    """DensePhysTask with an auxiliary cube (module docs).

    Args:
        cube_half: half the cube's side (m).
        cube_friction: the cube's nominal friction against the table (>= table_friction / 2).
        gap: distance (m) between the cube's face and the object's bounding circle at launch.
        bounce_threshold: the scene's PhysX bounce threshold (m/s; None: the task config's). The
            cube's hits, at 0.5-0.8 m/s, are elastic only below it; the default 0.1 also changes
            other slow contacts, so explore in a :class:`DensePhysTask` scene and :meth:`place`
            the object here for the hits.
        other arguments: those of :class:`DensePhysTask`.
    """

    def __init__(self, *args, cube_half: float = 0.02, cube_friction: float = 0.25, gap: float = 0.01,
                 bounce_threshold: float | None = 0.1, **kwargs):
        self.cube_half, self.cube_friction, self.gap = float(cube_half), float(cube_friction), float(gap)
        self._bounce = bounce_threshold
        if not self.cube_half > 0:
            raise ValueError(f"cube_half must be positive (m), got {cube_half!r}")
        if not self.gap >= 0:
            raise ValueError(f"gap must be >= 0 (m), got {gap!r}")
        cfg = kwargs.get("task_config")
        cfg = TaskConfig.from_dict(cfg) if isinstance(cfg, dict) else (cfg or TaskConfig())
        if self.cube_friction < cfg.table_friction / 2:
            raise ValueError(f"cube_friction={cube_friction!r}: the lowest nominal friction on a table of friction "
                             f"{cfg.table_friction} is {cfg.table_friction / 2} (PhysX averages materials)")
        kwargs["task_config"] = cfg
        super().__init__(*args, **kwargs)

    @property
    def _default_sim_config(self):
        cfg = super()._default_sim_config
        if self._bounce is not None:
            cfg.scene_config.bounce_threshold = float(self._bounce)
        return cfg

    def _load_scene(self, options: dict):
        super()._load_scene(options)
        mu = 2 * self.cube_friction - self.cfg.table_friction
        self._cube_material = sapien.physx.PhysxMaterial(mu, mu, self.cfg.collision_restitution)
        b = self.scene.create_actor_builder()
        h = self.cube_half
        b.add_box_collision(half_size=[h, h, h], material=self._cube_material)
        b.add_box_visual(half_size=[h, h, h], material=sapien.render.RenderMaterial(base_color=[0.8, 0.3, 0.2, 1]))
        b.initial_pose = sapien.Pose(_CUBE_PARK)
        self.cube = b.build("aux_cube")

    def _initialize_episode(self, env_idx, options: dict):
        super()._initialize_episode(env_idx, options)
        self._park_cube()

    def _park_cube(self) -> None:
        body = self.cube._bodies[0]
        if body.is_enabled:
            body.disable()
        self.cube._objs[0].set_pose(sapien.Pose(_CUBE_PARK))

    def place(self, shape_id: int, pose, mass: float, friction: float) -> None:
        """Make the scene one object: shape ``shape_id`` at world ``pose`` (position + quaternion
        wxyz, at rest) with the given mass (kg) and nominal friction (copying an object from
        another scene, e.g. the one it was explored in)."""
        pose = np.asarray(pose, dtype=np.float64).reshape(-1)
        if pose.shape != (7,):
            raise ValueError(f"pose must be 7 numbers (x, y, z, qw, qx, qy, qz), got {pose.shape}")
        if self.cfg.num_objects != 1:
            raise ValueError(f"place() makes a one-object scene; this task has num_objects={self.cfg.num_objects}")
        self.reset(seed=0, options={"shape_ids": [int(shape_id)]})
        self.restore_objects([(pose[:3], pose[3:], np.zeros(3), np.zeros(3))])
        self.set_properties(0, mass=float(mass), friction=float(friction))

    def cube_start(self, slot: int = 0) -> np.ndarray:
        """Where the cube's centre starts (world xyz) for a hit on the object of ``slot``."""
        p = np.asarray(self._obj_body(slot).entity_pose.p, dtype=np.float64)
        r = self.shapes[self._active[slot]].radius
        return np.array([p[0], p[1] - (r + self.gap + self.cube_half), self.cube_half + 1e-4])

    def hit(self, slot: int, cube_mass: float, cube_speed: float) -> int:
        """Launch the cube north at the object of ``slot``; simulate until all rests. Returns the
        physics steps taken."""
        if not cube_mass > 0 or not cube_speed >= 0:
            raise ValueError(f"cube_mass must be > 0 kg and cube_speed >= 0 m/s, got {cube_mass!r}, {cube_speed!r}")
        c = self.cfg
        max_steps = int(c.max_interaction_time * c.sim_freq)
        body = self.cube._bodies[0]
        body.enable()
        body.set_mass(float(cube_mass))
        side = 2 * self.cube_half
        body.set_inertia([cube_mass * side * side / 6] * 3)
        self._set_body(self.cube, self.cube_start(slot), [1, 0, 0, 0])
        body.set_linear_velocity([0.0, float(cube_speed), 0.0])
        mat = self._materials[self._active[slot]]
        mat.set_restitution(c.collision_restitution)  # elastic against the cube only (as the striker)
        try:
            steps = self._settle(0, max_steps, extra_moving=lambda: float(np.linalg.norm(body.linear_velocity)) > 0.01)
        finally:
            mat.set_restitution(0.0)
            self._park_cube()
        self.last_interaction_steps = steps
        return steps

    def what_if_hit(self, slot: int, cube_mass: float, cube_speed: float, mass: float | None = None,
                    friction: float | None = None) -> np.ndarray:
        """Object poses ``[max_objects, 7]`` after a hit, with the object's mass / friction replaced;
        the scene is restored (see :meth:`DensePhysTask.simulate_restored`)."""
        return self.simulate_restored(lambda: self.hit(slot, cube_mass, cube_speed), slot, mass, friction)


def search_hit(task: CubeHitTask, target, slot: int = 0, mass: float | None = None,
               friction: float | None = None) -> dict:
    """The (cube mass, speed) of the 11 x 11 grid whose hit, simulated with the object's mass /
    friction replaced (None: its own), ends the object nearest ``target`` (xy).

    Returns ``{"cube_mass", "cube_speed", "predicted": [2] end xy, "distance": predicted distance
    to the target, "ends": [11, 11, 2]}``.
    """
    target = np.asarray(target, dtype=np.float64)[:2]
    ends = np.zeros((len(CUBE_MASSES), len(CUBE_SPEEDS), 2))
    for i, m in enumerate(CUBE_MASSES):
        for j, v in enumerate(CUBE_SPEEDS):
            ends[i, j] = task.what_if_hit(slot, float(m), float(v), mass, friction)[slot, :2]
    d = np.linalg.norm(ends - target, axis=-1)
    i, j = np.unravel_index(int(np.argmin(d)), d.shape)
    return {"cube_mass": float(CUBE_MASSES[i]), "cube_speed": float(CUBE_SPEEDS[j]), "predicted": ends[i, j],
            "distance": float(d[i, j]), "ends": ends}
