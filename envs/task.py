"""The DensePhys slide / collide task as a ManiSkill3 environment.

A table (the plane z = 0) holds 1 to ``max_objects`` procedurally generated objects of unknown
mass and friction inside a square workspace watched by one top-down depth + segmentation camera.
There is no robot arm: the task drives its own kinematic pusher (a 12 mm sphere) and a striker
cylinder (r 2 cm, length 4 cm) that rolls down one of two ramps placed beyond the camera's view
on the left (-x) and right (+x). One ``step`` is one whole interaction: the physics runs until
every object is at rest (or ``max_interaction_time``), then the camera renders.

**Task**: none (no reward, never terminates): it is a data source for learning physics.

**Randomizations** (per episode, from the reset seed): which shapes (from the train or the test
split), the objects' positions (non-overlapping, inside the start region) and yaw, and their
mass and friction (``property_sampler``, see :mod:`densephys.envs.properties`).

**Interactions** (the action is ``[type, object, direction, speed, side]``, see
:mod:`densephys.actions`):

- *slide*: the pusher starts behind the object on the side opposite to ``direction``, moves
  through the object's centroid at ``slide_speeds[speed]`` m/s, keeps going for
  ``slide_contact_stroke`` after first contact and stops; the object slides on.
- *slow push*: the same at ``slow_push_speed`` for ``slow_push_distance`` after contact: the
  object moves with the pusher and stops with it (quasi-static).
- *collide*: the striker is released at rest near the top of the left (side 0) or right
  (side 1) ramp at the object's y, rolls down and along the table, and hits the object.

**Physics notes** (SAPIEN / PhysX): friction between two shapes is the average of their two
materials, so an object of nominal friction ``mu`` against the table gets the material value
``2 mu - table_friction``; masses are set together with the inertia (``set_mass`` alone keeps
the old inertia); restitution is 0 (inelastic impacts).

Use it from gymnasium with ``gym.make("DensePhys-SlideCollide-v1", obs_mode="depth+segmentation",
render_backend="cpu")`` (any ManiSkill observation mode), or through the torchrl wrapper
:func:`densephys.envs.make_env`, which adds metric depth and the exact ground-truth flow.
"""

from __future__ import annotations

import math
import time

import gymnasium as gym
import numpy as np
import sapien
import torch
from mani_skill.envs.sapien_env import BaseEnv
from mani_skill.sensors.camera import CameraConfig
from mani_skill.utils import sapien_utils
from mani_skill.utils.registration import register_env
from mani_skill.utils.structs.types import SceneConfig, SimConfig

from densephys import actions as A
from densephys.envs.config import TaskConfig
from densephys.envs.properties import Properties, sample_properties
from densephys.envs.shapes import make_shape, mesh_file, shape_ids

ENV_ID = "DensePhys-SlideCollide-v1"
INTERACTION_SETS = {
    "slide_collide": ("slide", "collide"),
    "slide": ("slide",),
    "collide": ("collide",),
    "slow_push": ("slow_push",),
    "slow_push_collide": ("slow_push", "collide"),
}
"""Named interaction sets (the ``env=`` configs)."""

_PARK = np.array([5.0, 5.0, 0.0])
_STRIKER_PARK = np.array([5.0, 3.0, 1.0])


def _sq(v) -> float:
    return float(v @ v)


def _quat_z(yaw: float) -> list[float]:
    return [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]


def _quat_y(angle: float) -> list[float]:
    return [math.cos(angle / 2), 0.0, math.sin(angle / 2), 0.0]


@register_env(ENV_ID, max_episode_steps=1000)
class DensePhysTask(BaseEnv):
    """ManiSkill3 task: objects of unknown mass and friction, slid and collided (module docs)."""

    SUPPORTED_ROBOTS = ["none"]
    SUPPORTED_OBS_MODES = ("none", "state_dict", "state", "sensor_data", "any_textures")
    SUPPORTED_REWARD_MODES = ("none",)

    def __init__(self, *args, task_config: TaskConfig | dict | None = None, robot_uids="none", **kwargs):
        if task_config is None:
            task_config = TaskConfig()
        elif isinstance(task_config, dict):
            task_config = TaskConfig.from_dict(task_config)
        self.cfg: TaskConfig = task_config
        kwargs.setdefault("sim_backend", "physx_cpu")
        kwargs.setdefault("render_backend", "cpu")
        kwargs.setdefault("enhanced_determinism", True)
        if kwargs.get("num_envs", 1) != 1:
            raise ValueError("DensePhysTask runs one env per process (CPU physics); vectorise with processes")
        self._props = Properties(np.zeros(0), np.zeros(0), np.zeros(0, dtype=np.int64))
        self._active: list[int] = []  # shape index of the object in each slot
        self.physx_seconds = 0.0
        self.last_release: dict | None = None  # see _push: the object's launch in the last slide
        super().__init__(*args, robot_uids=robot_uids, **kwargs)
        self.single_action_space = self._make_action_space()
        self.action_space = self.single_action_space
        self._warm_up()

    def _make_action_space(self) -> gym.spaces.MultiDiscrete:
        """``[type, object, direction, speed, side]`` whose every sample is valid: the object ranges
        over the present objects and the type over the offered interactions (``start`` = the lowest
        offered type index). Interaction sets with a gap in their type indices (slide + slow push)
        still raise for the type in the gap."""
        types = sorted(A.INTERACTIONS.index(n) for n in self.cfg.interactions)
        lo, hi = types[0], types[-1]
        return gym.spaces.MultiDiscrete([hi - lo + 1, self.cfg.num_objects, A.NUM_DIRECTIONS, A.NUM_SPEEDS, A.NUM_SIDES],
                                        start=[lo, 0, 0, 0, 0])

    def _warm_up(self) -> None:
        """Run one episode of every interaction type once.

        PhysX's first simulated steps after scene creation differ at the 1e-5 level from later
        ones (internal caches are built lazily); after this, an episode seed gives bit-identical
        rollouts in a fresh env and in one that ran other episodes before.
        """
        self.reset(seed=0)
        for t in range(A.NUM_TYPES):
            self.run_interaction(dict(type=t, object=0, direction=0, speed=0, side=t % 2))

    # ------------------------------------------------------------------ configuration
    @property
    def _default_sim_config(self):
        return SimConfig(
            sim_freq=self.cfg.sim_freq,
            control_freq=self.cfg.sim_freq,
            scene_config=SceneConfig(bounce_threshold=self.cfg.bounce_threshold, enable_enhanced_determinism=True),
        )

    @property
    def _default_sensor_configs(self):
        c = self.cfg
        pose = sapien_utils.look_at(eye=[0, 0, c.camera_height], target=[0, 0, 0], up=[0, 1, 0])
        return [CameraConfig("cam", pose=pose, width=c.resolution, height=c.resolution, fov=c.camera_fov,
                             near=0.05, far=2 * c.camera_height, shader_pack="default")]

    @property
    def _default_human_render_camera_configs(self):
        pose = sapien_utils.look_at([0.35, -0.45, 0.45], [0.0, 0.0, 0.0])
        return CameraConfig("render_camera", pose=pose, width=256, height=256, fov=1.0, shader_pack="default")

    # ------------------------------------------------------------------ scene
    def _load_scene(self, options: dict):
        # built in this order, as always: the order of creation fixes the actors' ids (segmentation)
        self._build_table()
        self._build_objects()
        self._build_pusher()
        self._build_striker()
        self._build_ramps()
        self._seg_lut = None

    def _build_table(self) -> None:
        """The table: an infinite plane at z = 0."""
        c, scene = self.cfg, self.scene
        b = scene.create_actor_builder()
        table_mat = sapien.physx.PhysxMaterial(c.table_friction, c.table_friction, 0.0)
        b.add_plane_collision(sapien.Pose(q=[0.7071068, 0, -0.7071068, 0]), material=table_mat)
        b.add_plane_visual(sapien.Pose(q=[0.7071068, 0, -0.7071068, 0]), scale=[4, 4, 4])
        b.initial_pose = sapien.Pose()  # the default, set explicitly (else ManiSkill warns at every build)
        self.table = b.build_static("table")

    def _build_objects(self) -> None:
        """One actor per shape (its own material), parked off camera when unused."""
        c, scene = self.cfg, self.scene
        self._materials = []
        self.shapes = [make_shape(k) for k in range(c.num_shapes)]
        self.objects = []
        for k, shape in enumerate(self.shapes):
            mat = sapien.physx.PhysxMaterial(0.5, 0.5, 0.0)
            b = scene.create_actor_builder()
            path = mesh_file(shape)
            b.add_convex_collision_from_file(path, material=mat, density=1000.0)
            b.add_visual_from_file(path, material=sapien.render.RenderMaterial(base_color=[0.6, 0.6, 0.6, 1]))
            b.initial_pose = sapien.Pose(self._park_position(k))
            actor = b.build(f"shape_{k}")
            self.objects.append(actor)
            self._materials.append(mat)
        self._base_mass = [o._bodies[0].mass for o in self.objects]
        self._base_inertia = [np.array(o._bodies[0].inertia) for o in self.objects]

    def _build_pusher(self) -> None:
        """The pusher: a kinematic sphere or paddle (a paddle's face normal is its local +x)."""
        c, scene = self.cfg, self.scene
        b = scene.create_actor_builder()
        pusher_mat = sapien.physx.PhysxMaterial(0.3, 0.3, 0.0)
        if c.pusher_shape == "sphere":
            b.add_sphere_collision(radius=c.pusher_radius, material=pusher_mat)
            b.add_sphere_visual(radius=c.pusher_radius)
        else:
            half = [c.pusher_radius, c.paddle_half_width, c.pusher_radius]
            b.add_box_collision(half_size=half, material=pusher_mat)
            b.add_box_visual(half_size=half)
        b.initial_pose = sapien.Pose(_PARK + [0, -1, c.pusher_radius])
        self.pusher = b.build_kinematic("pusher")

    def _build_striker(self) -> None:
        """The striker: a dynamic cylinder, its axis along world y."""
        # PhysX's cylinder is a faceted convex mesh that loses ~60% of its speed in 0.5 s of
        # rolling; an analytic capsule of the same radius rolls without loss. The striker's
        # collision shape is therefore a capsule (a sphere for the paper's 4 cm x r 2 cm) with the
        # mass and inertia of the solid cylinder, and it renders as the cylinder.
        c, scene = self.cfg, self.scene
        b = scene.create_actor_builder()
        r, L, m = c.striker_radius, c.striker_length, c.striker_mass
        self._striker_material = sapien.physx.PhysxMaterial(0.8, 0.8, c.collision_restitution)
        b.add_capsule_collision(radius=r, half_length=max(0.0, L / 2 - r), material=self._striker_material)
        b.add_cylinder_visual(radius=r, half_length=L / 2)
        b.initial_pose = sapien.Pose(_STRIKER_PARK, _quat_z(math.pi / 2))
        self.striker = b.build("striker")
        sb = self.striker._bodies[0]
        sb.set_mass(m)
        sb.set_inertia([0.5 * m * r * r, m * (3 * r * r + L * L) / 12, m * (3 * r * r + L * L) / 12])

    def _build_ramps(self) -> None:
        """The two ramps (static, beyond the camera's view)."""
        c, scene = self.cfg, self.scene
        th = math.radians(c.ramp_angle_deg)
        run = c.ramp_height / math.tan(th)
        half_len = 0.5 * math.hypot(run, c.ramp_height) + 0.02
        thick = 0.01
        self._ramp_geom = []
        for d in (-1, 1):
            # surface line from (d*ramp_start, 0) up to (d*(ramp_start+run), ramp_height)
            mid = np.array([d * (c.ramp_start + run / 2), 0.0, c.ramp_height / 2])
            up_dir = np.array([d * math.cos(th), 0.0, math.sin(th)])
            normal = np.array([-d * math.sin(th), 0.0, math.cos(th)])
            centre = mid + up_dir * 0.02 - normal * thick
            b = scene.create_actor_builder()
            q = _quat_y(-d * th)
            b.add_box_collision(half_size=[half_len, 0.25, thick], material=sapien.physx.PhysxMaterial(0.8, 0.8, 0.0))
            b.add_box_visual(half_size=[half_len, 0.25, thick])
            b.initial_pose = sapien.Pose(centre, q)
            b.build_static(f"ramp_{'left' if d < 0 else 'right'}")
            self._ramp_geom.append((mid, up_dir, normal, run))

    def _park_position(self, k: int) -> np.ndarray:
        return _PARK + np.array([0.15 * (k % 10), 0.15 * (k // 10), 0.0])

    # ------------------------------------------------------------------ episodes
    def _initialize_episode(self, env_idx: torch.Tensor, options: dict):
        c = self.cfg
        rng = np.random.default_rng(int(self._episode_seed[0]))
        pool = shape_ids(c.shape_split, c.num_train_shapes, c.num_test_shapes)
        chosen = [int(k) for k in rng.choice(pool, size=c.num_objects, replace=False)]
        if options.get("shape_ids") is not None:  # reset(options={"shape_ids": [...]}) names the shapes
            chosen = [int(k) for k in options["shape_ids"]]
            if len(chosen) != c.num_objects or not all(0 <= k < c.num_shapes for k in chosen):
                raise ValueError(f"options['shape_ids'] must name {c.num_objects} shape id(s) in "
                                 f"0..{c.num_shapes - 1}, got {options['shape_ids']}")
        self._props = sample_properties(c.property_sampler, rng, c.num_objects)
        # Unused objects are taken out of the physics scene (disabled: no contacts, no cost) and
        # parked off camera. An episode can still inherit traces of earlier ones in the same scene
        # (PhysX island order etc., ~1e-5 m); a freshly built env is bit-reproducible, so the
        # collector builds one per chunk of sequences.
        for k, o in enumerate(self.objects):
            if o._bodies[0].is_enabled:
                o._bodies[0].disable()
            o._objs[0].set_pose(sapien.Pose(self._park_position(k)))
        # each object at a random free spot; if one finds none (crowded scenes), all start again
        # (a scene placed at the first attempt draws exactly what it did before this retry existed)
        for _attempt in range(100):
            placed: list[tuple[np.ndarray, float]] = []
            for slot, k in enumerate(chosen):
                r = self.shapes[k].radius
                for _ in range(1000):
                    p = rng.uniform(-c.start_half, c.start_half, size=2)
                    if all(np.linalg.norm(p - q) > r + rq + 0.01 for q, rq in placed):
                        break
                else:
                    break  # no room for this one: start the scene again
                placed.append((p, r))
                o = self.objects[k]
                o._objs[0].set_pose(sapien.Pose([p[0], p[1], 0.0], _quat_z(rng.uniform(0, 2 * math.pi))))
                o._bodies[0].enable()
                self._set_body(o, [p[0], p[1], 0.0], o._objs[0].pose.q)
                self._set_physics(k, self._props.mass[slot], self._props.friction[slot])
            if len(placed) == len(chosen):
                break
        else:
            raise RuntimeError(f"could not place {len(chosen)} objects without overlap in 100 attempts; lower "
                               f"num_objects or raise start_half ({c.start_half})")
        self._active = chosen
        self._park_striker()
        self._set_body(self.pusher, _PARK + [0, -1, c.pusher_radius], [1, 0, 0, 0])
        self.pusher._bodies[0].set_kinematic_target(sapien.Pose(_PARK + [0, -1, c.pusher_radius]))
        # one physics step at rest, so that the first interaction starts, as every later one does,
        # from a scene that has simulated since its objects were placed (PhysX keeps contact state
        # beyond poses and velocities; see run_interaction)
        self._simulate(1)
        self._seg_lut = None

    def set_object_pose(self, slot: int, xy, yaw: float) -> None:
        """Put the object in ``slot`` at rest at table position ``xy`` (m) with ``yaw`` (rad)."""
        if not 0 <= slot < len(self._active):
            raise ValueError(f"slot must be in 0..{len(self._active) - 1}, got {slot}")
        self._set_body(self.objects[self._active[slot]], [float(xy[0]), float(xy[1]), 0.0], _quat_z(float(yaw)))

    # ------------------------------------------------------------------ what-if (planners, references)
    def object_snapshot(self) -> list[tuple[np.ndarray, ...]]:
        """Pose and velocities of every present object: ``[(p, q, v, w)]`` per slot."""
        out = []
        for slot in range(len(self._active)):
            b = self._obj_body(slot)
            pose = b.entity_pose
            out.append((np.array(pose.p), np.array(pose.q), np.array(b.linear_velocity), np.array(b.angular_velocity)))
        return out

    def restore_objects(self, snapshot: list[tuple[np.ndarray, ...]]) -> None:
        """Put every object back as :meth:`object_snapshot` recorded it."""
        if len(snapshot) != len(self._active):
            raise ValueError(f"snapshot holds {len(snapshot)} object(s), the scene {len(self._active)}")
        for slot, (p, q, v, w) in enumerate(snapshot):
            actor = self.objects[self._active[slot]]
            self._set_body(actor, p, q)
            actor._bodies[0].set_linear_velocity(v)
            actor._bodies[0].set_angular_velocity(w)

    def what_if(self, action: dict[str, int], mass: float | None = None, friction: float | None = None) -> np.ndarray:
        """The object poses ``[max_objects, 7]`` after ``action``, simulated from the current state
        with the acted-on object's mass (kg) and / or nominal friction replaced; the scene (poses,
        velocities, properties) is restored afterwards. No rendering."""
        a = self.parse_action(action)
        return self.simulate_restored(lambda: self.run_interaction(a), a["object"], mass, friction)

    def simulate_restored(self, run, slot: int, mass: float | None = None, friction: float | None = None) -> np.ndarray:
        """Call ``run()`` (which simulates) with the mass / friction of ``slot`` replaced, and return
        the object poses after it; the objects' poses, velocities and properties are restored."""
        snap = self.object_snapshot()
        old_m, old_f = float(self._props.mass[slot]), float(self._props.friction[slot])
        try:
            if mass is not None or friction is not None:
                self.set_properties(slot, mass=mass, friction=friction)
            run()
            return self.object_poses()
        finally:
            self.set_properties(slot, mass=old_m, friction=old_f)
            self.restore_objects(snap)

    def render_object_at(self, slot: int, xy) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`render_camera` with the object of ``slot`` moved to table position ``xy`` (m),
        keeping its height and orientation (a goal image); the scene is restored afterwards."""
        if not 0 <= slot < len(self._active):
            raise ValueError(f"slot must be in 0..{len(self._active) - 1}, got {slot}")
        snap = self.object_snapshot()
        p, q = snap[slot][0], snap[slot][1]
        self._set_body(self.objects[self._active[slot]], [float(xy[0]), float(xy[1]), float(p[2])], q)
        try:
            return self.render_camera()
        finally:
            self.restore_objects(snap)

    def _set_body(self, actor, p, q):
        ent = actor._objs[0]
        ent.set_pose(sapien.Pose(np.asarray(p, dtype=np.float32), np.asarray(q, dtype=np.float32)))
        body = actor._bodies[0]
        if isinstance(body, sapien.physx.PhysxRigidDynamicComponent) and not body.kinematic:
            body.set_linear_velocity([0, 0, 0])
            body.set_angular_velocity([0, 0, 0])

    def set_properties(self, slot: int, mass: float | None = None, friction: float | None = None) -> None:
        """Override the mass (kg) and / or nominal friction of the object in ``slot`` (tests, planners)."""
        if not 0 <= slot < len(self._active):
            raise ValueError(f"slot must be in 0..{len(self._active) - 1}, got {slot}")
        if mass is not None:
            self._props.mass[slot] = mass
        if friction is not None:
            self._props.friction[slot] = friction
        self._set_physics(self._active[slot], self._props.mass[slot], self._props.friction[slot])

    def _set_physics(self, k: int, mass: float, friction: float):
        body = self.objects[k]._bodies[0]
        body.set_mass(float(mass))
        body.set_inertia(self._base_inertia[k] * (float(mass) / self._base_mass[k]))
        mu = 2 * float(friction) - self.cfg.table_friction  # PhysX averages the two materials
        self._materials[k].set_static_friction(mu)
        self._materials[k].set_dynamic_friction(mu)

    # ------------------------------------------------------------------ stepping
    def parse_action(self, action) -> dict[str, int]:
        """Turn a ``[type, object, direction, speed, side]`` array or a dict into checked ints."""
        names = A.FIELD_NAMES
        if isinstance(action, dict):
            a = {n: int(np.asarray(action.get(n, 0)).reshape(-1)[0]) for n in names}
        else:
            arr = np.asarray(action.cpu() if isinstance(action, torch.Tensor) else action).reshape(-1)
            if arr.size != 5:
                raise ValueError(f"action must have 5 entries [type, object, direction, speed, side], got {arr.size}")
            a = dict(zip(names, (int(x) for x in arr)))
        if not 0 <= a["type"] < A.NUM_TYPES or A.INTERACTIONS[a["type"]] not in self.cfg.interactions:
            allowed = [f"{A.INTERACTIONS.index(n)} ({n})" for n in self.cfg.interactions]
            raise ValueError(f"action type {a['type']} is not offered by this env; expected one of {allowed}")
        if not 0 <= a["object"] < self.cfg.num_objects:
            raise ValueError(f"action object {a['object']} out of range: this scene has {self.cfg.num_objects} object(s)")
        for n, size in (("direction", A.NUM_DIRECTIONS), ("speed", A.NUM_SPEEDS), ("side", A.NUM_SIDES)):
            if not 0 <= a[n] < size:
                raise ValueError(f"action {n} must be in 0..{size - 1}, got {a[n]}")
        return a

    def _step_action(self, action):
        self.run_interaction(self.parse_action(action))
        return action

    def run_interaction(self, a: dict[str, int]) -> int:
        """Run one (checked) interaction to rest; returns and records the physics steps taken.

        Every interaction starts by setting the objects to their own poses and velocities
        (:meth:`restore_objects`), the state a what-if leaves behind: PhysX's pose round trip is
        not bit-exact and the interactions amplify it (a what-if and the interaction after it
        differed by up to ~7 mm), so an interaction now gives the same motion whether or not
        what-ifs ran before it (``tests/envs/test_env.py``)."""
        self.restore_objects(self.object_snapshot())
        t = a["type"]
        if t == A.COLLIDE:
            steps = self._collide(a["object"], a["side"])
        else:
            speed = self.cfg.slide_speeds[a["speed"]] if t == A.SLIDE else self.cfg.slow_push_speed
            stroke = self.cfg.slide_contact_stroke if t == A.SLIDE else self.cfg.slow_push_distance
            steps = self._push(a["object"], a["direction"], speed, stroke)
        self.last_interaction_steps = steps
        return steps

    def _simulate(self, n: int) -> None:
        """``n`` PhysX steps; their time accumulates in ``self.physx_seconds`` (benchmarks)."""
        px = self.scene.px
        t = time.perf_counter()
        for _ in range(n):
            px.step()
        self.physx_seconds += time.perf_counter() - t

    def _obj_body(self, slot):
        return self.objects[self._active[slot]]._bodies[0]

    def _at_rest(self) -> bool:
        lim = self.cfg.rest_speed
        for slot in range(len(self._active)):
            b = self._obj_body(slot)
            v, w = b.linear_velocity, b.angular_velocity
            if float(v @ v) > lim * lim or float(w @ w) > 100 * lim * lim:
                return False
        return True

    def _settle(self, steps: int, max_steps: int, extra_moving=None) -> int:
        """Step until all objects (and ``extra_moving()`` if given) are at rest for 4 checks."""
        calm = 0
        while steps < max_steps:
            self._simulate(4)
            steps += 4
            moving = not self._at_rest() or (extra_moving is not None and extra_moving())
            calm = 0 if moving else calm + 1
            if calm >= 4:
                break
        return steps

    def _push(self, slot: int, direction: int, speed: float, stroke: float) -> int:
        c = self.cfg
        dt = 1.0 / c.sim_freq
        max_steps = int(c.max_interaction_time * c.sim_freq)
        obj = self._obj_body(slot)
        centre = np.array(obj.entity_pose.p, dtype=np.float64)
        ang = float(A.direction_angle(direction))
        u = np.array([math.cos(ang), math.sin(ang), 0.0])
        r_obj = self.shapes[self._active[slot]].radius
        z = c.pusher_radius + 0.002
        start = np.array([centre[0], centre[1], z]) - u * (r_obj + c.pusher_radius + 0.01)
        q = _quat_z(ang)
        pusher = self.pusher._bodies[0]
        self.pusher._objs[0].set_pose(sapien.Pose(start, q))
        pusher.set_kinematic_target(sapien.Pose(start, q))
        # phases (speed, distance after first contact): a slide first squares the object up against
        # the pusher at the slow-push speed (``slide_align_distance``), then strokes at its speed
        phases = [(speed, stroke)]
        if speed != c.slow_push_speed and c.slide_align_distance > 0:
            phases = [(c.slow_push_speed, c.slide_align_distance), (speed, stroke)]
        travelled, contact_at, steps = 0.0, None, 0
        max_travel = 2 * r_obj + c.pusher_radius + 0.02 + sum(d for _, d in phases)
        goal = 0.0
        for v, dist in phases:
            while steps < max_steps:
                travelled += v * dt
                pusher.set_kinematic_target(sapien.Pose(start + u * travelled, q))
                self._simulate(1)
                steps += 1
                if contact_at is None and _sq(obj.linear_velocity) > 1e-4:  # the object started moving
                    contact_at = travelled
                if (contact_at is not None and travelled - contact_at >= goal + dist) or travelled >= max_travel:
                    break
            goal += dist
            if contact_at is None:
                break  # missed the object: no stroke
        # the object's speed along the push and its position as the pusher stops: its launch
        self.last_release = dict(speed=float(np.asarray(obj.linear_velocity) @ u),
                                 position=np.asarray(obj.entity_pose.p, dtype=np.float64).copy(),
                                 contact=contact_at is not None)
        # stop the pusher; let the object separate (slide) or settle (slow push), then park it
        stop = start + u * travelled
        pusher.set_kinematic_target(sapien.Pose(stop, q))
        self._simulate(1)
        steps += 1
        steps = self._settle(steps, max_steps)
        self.pusher._objs[0].set_pose(sapien.Pose(_PARK + [0, -1, c.pusher_radius]))
        pusher.set_kinematic_target(sapien.Pose(_PARK + [0, -1, c.pusher_radius]))
        return steps

    def _collide(self, slot: int, side: int) -> int:
        c = self.cfg
        max_steps = int(c.max_interaction_time * c.sim_freq)
        y = float(self._obj_body(slot).entity_pose.p[1])
        mid, up_dir, normal, run = self._ramp_geom[side]
        # release point: near the top of the ramp, resting on its surface
        s = 0.5 * math.hypot(run, c.ramp_height) - 1.5 * c.striker_radius
        p = mid + up_dir * s + normal * (c.striker_radius + 1e-3)
        p[1] = y
        self.striker._objs[0].set_pose(sapien.Pose(p, _quat_z(math.pi / 2)))
        striker = self.striker._bodies[0]
        striker.enable()
        self._set_body(self.striker, p, _quat_z(math.pi / 2))
        mat = self._materials[self._active[slot]]
        mat.set_restitution(c.collision_restitution)  # elastic against the striker only (see TaskConfig)
        travel = 1.0 if side == 0 else -1.0  # +x from the left ramp
        steps = 0
        # roll until the striker has reached the workspace, then until everything rests
        while steps < max_steps and abs(float(striker.entity_pose.p[0])) > c.workspace_half + 0.02:
            self._simulate(4)
            steps += 4
            if np.linalg.norm(striker.linear_velocity) < 1e-3 and steps > 40:
                break  # stuck on the ramp
        if c.striker_park_on_bounce:
            # step singly until the striker turns back (it bounced off the object) or has passed
            while steps < max_steps and striker.is_enabled:
                self._simulate(1)
                steps += 1
                if travel * float(striker.linear_velocity[0]) < 0 or abs(float(striker.entity_pose.p[0])) > c.ramp_start:
                    self._park_striker()
        steps = self._settle(steps, max_steps, extra_moving=lambda: striker.is_enabled and (
            np.linalg.norm(striker.linear_velocity) > 0.05 and abs(float(striker.entity_pose.p[0])) < c.workspace_half + 0.03))
        self._park_striker()
        mat.set_restitution(0.0)
        return steps

    def _park_striker(self) -> None:
        body = self.striker._bodies[0]
        if body.is_enabled:
            body.disable()  # out of the physics scene between collisions
        self.striker._objs[0].set_pose(sapien.Pose(_STRIKER_PARK, _quat_z(math.pi / 2)))

    def _get_obs_agent(self):
        return dict()  # no robot

    def get_state_dict(self):
        """Simulation state (poses and velocities of every actor); there is no agent.

        Always holds an ``articulations`` entry, empty here: ManiSkill's flat-state path
        (``set_state(get_state())``) reads it from the state kept at reconfiguration, and the scene
        drops it when it has no articulation.
        """
        state = self.scene.get_sim_state()
        state.setdefault("articulations", {})
        return state

    # ------------------------------------------------------------------ observations
    def evaluate(self) -> dict:
        return {"out_of_workspace": torch.tensor([self.out_of_workspace()])}

    def out_of_workspace(self) -> bool:
        """True if an object's centroid left |x|, |y| <= workspace_half or fell below the table."""
        for slot in range(len(self._active)):
            p = np.asarray(self._obj_body(slot).entity_pose.p)
            if abs(p[0]) > self.cfg.workspace_half or abs(p[1]) > self.cfg.workspace_half or p[2] < -0.01:
                return True
        return False

    def _get_obs_extra(self, info: dict):
        return dict(object_pose=torch.as_tensor(self.object_poses())[None],
                    mass=torch.as_tensor(self.physics()["mass"])[None],
                    friction=torch.as_tensor(self.physics()["friction"])[None])

    def object_poses(self) -> np.ndarray:
        """``[max_objects, 7]`` float32 world poses (position, quaternion wxyz); zeros for empty slots."""
        out = np.zeros((self.cfg.max_objects, 7), dtype=np.float32)
        for slot in range(len(self._active)):
            pose = self._obj_body(slot).entity_pose
            out[slot, :3] = pose.p
            out[slot, 3:] = pose.q
        return out

    def physics(self) -> dict[str, np.ndarray]:
        """Ground truth per object slot, padded with 0 (floats) or -1 (labels) for empty slots."""
        m, n = self.cfg.max_objects, len(self._active)
        out = dict(
            mass=np.zeros(m, np.float32), friction=np.zeros(m, np.float32),
            material=np.full(m, -1, np.int64), mass_bin=np.full(m, -1, np.int64),
            friction_bin=np.full(m, -1, np.int64), shape_id=np.full(m, -1, np.int64),
            present=np.zeros(m, bool),
        )
        if n:
            out["mass"][:n] = self._props.mass
            out["friction"][:n] = self._props.friction
            out["material"][:n] = self._props.material
            out["mass_bin"][:n] = self._props.mass_bin
            out["friction_bin"][:n] = self._props.friction_bin
            out["shape_id"][:n] = self._active
            out["present"][:n] = True
        return out

    @property
    def camera(self):
        """The ManiSkill camera sensor (``.get_params()`` gives intrinsic_cv, extrinsic_cv, cam2world_gl)."""
        return self.scene.sensors["cam"]

    def render_camera(self) -> tuple[np.ndarray, np.ndarray]:
        """Render the top-down camera.

        Returns:
            position ``[H, W, 3]`` float32: the hit point of each pixel in the camera's OpenGL
            frame (x right, y up, z backwards; metres), and segmentation ``[H, W]`` uint8
            (0 background, k for object slot k-1).
        """
        # straight to SAPIEN (one sub-scene, CPU): ManiSkill's batched sensor path costs ~0.7 ms more
        self.scene.sub_scenes[0].update_render()
        cam = self.camera.camera._render_cameras[0]
        cam.take_picture()
        pos = cam.get_picture("Position")[..., :3]
        seg_ids = cam.get_picture("Segmentation")[..., 1].astype(np.int64)
        if self._seg_lut is None:
            lut = np.zeros(max(int(seg_ids.max()), max(o.per_scene_id[0].item() for o in self.objects)) + 1, np.uint8)
            for slot, k in enumerate(self._active):
                lut[int(self.objects[k].per_scene_id[0])] = slot + 1
            self._seg_lut = lut
        seg = self._seg_lut[np.clip(seg_ids, 0, len(self._seg_lut) - 1)]
        return pos, seg
