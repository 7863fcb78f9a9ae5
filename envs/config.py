"""The task's parameters, :class:`TaskConfig`, importable without the simulator (no SAPIEN, no
ManiSkill): the configs, the data splits and the training pipeline read it; :mod:`densephys.envs.task`
builds the scene from it (and re-exports it).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields

from densephys import actions as A
from densephys.envs.properties import SAMPLERS

__all__ = ["TaskConfig", "MIN_RESOLUTION", "PUSHER_SHAPES"]

MIN_RESOLUTION = 16
PUSHER_SHAPES = ("sphere", "paddle")


@dataclass
class TaskConfig:
    """Every parameter of the task (the fields of ``conf/env/*.yaml`` except ``name``).

    Lengths in metres, speeds in m/s, masses in kg, times in s.
    """

    interactions: tuple[str, ...] = ("slide", "collide")
    num_objects: int = 1
    max_objects: int = 4
    resolution: int = 64
    property_sampler: str = "uniform"
    shape_split: str = "train"
    num_train_shapes: int = 24
    num_test_shapes: int = 8
    workspace_half: float = 0.15
    """Object centroids must stay inside |x|, |y| <= workspace_half (see ``view_half``)."""
    start_half: float = 0.08
    """Objects start inside |x|, |y| <= start_half."""
    camera_height: float = 0.7
    table_friction: float = 0.5
    slide_speeds: tuple[float, ...] = (0.4, 0.55, 0.7, 0.85)
    slide_contact_stroke: float = 0.03
    """Distance (m) the pusher keeps moving at the slide speed after the object first moves."""
    slide_align_distance: float = 0.02
    """Before a slide's stroke the pusher moves this far (m) after first contact at
    ``slow_push_speed``, squaring the object up against it; 0: straight in at the slide speed."""
    slow_push_speed: float = 0.05
    slow_push_distance: float = 0.04
    pusher_shape: str = "paddle"
    """``sphere`` (radius ``pusher_radius``) or ``paddle``: a flat kinematic plate facing the push
    direction, ``2 * paddle_half_width`` wide, ``2 * pusher_radius`` thick and tall."""
    pusher_radius: float = 0.012
    paddle_half_width: float = 0.03
    """Half the paddle's width (m), across the push direction."""
    striker_mass: float = 0.04
    striker_radius: float = 0.02
    striker_length: float = 0.04
    collision_restitution: float = 0.8
    """Coefficient of restitution (1) of the striker-object impact. PhysX averages the two
    materials' restitutions, so during a collision both the striker's and the object's material
    get this value, and the object's goes back to 0 afterwards: pusher, table and ramp contacts
    stay inelastic."""
    bounce_threshold: float = 1.0
    """PhysX treats impacts slower than this (m/s, normal speed) as inelastic."""
    striker_park_on_bounce: bool = True
    """Take the striker out of the scene as soon as it moves back towards its ramp after the hit,
    so that it can neither roll back nor hit the object twice."""
    ramp_height: float = 0.2
    ramp_angle_deg: float = 25.0
    ramp_start: float = 0.2
    """|x| where each ramp meets the table (beyond the camera's view)."""
    sim_freq: int = 240
    max_interaction_time: float = 4.0
    rest_speed: float = 0.003
    """An object is at rest when its speed is below this (m/s) and its spin below 10x (rad/s)."""
    what_if_actions: int = 0
    """K: before each executed interaction, simulate K other random interactions from the same
    state (restoring it after each) and observe their exact flows (``keys.WHAT_IF``; what-if
    supervision, beyond the paper). 0: the paper."""

    def __post_init__(self):
        self.interactions = tuple(self.interactions)
        self.slide_speeds = tuple(float(s) for s in self.slide_speeds)
        for name in self.interactions:
            if name not in A.INTERACTIONS:
                raise ValueError(f"interactions: unknown interaction {name!r}; expected a subset of {A.INTERACTIONS}")
        if not self.interactions:
            raise ValueError("interactions: must name at least one interaction")
        if isinstance(self.what_if_actions, bool) or not isinstance(self.what_if_actions, int) \
                or self.what_if_actions < 0:
            raise ValueError(f"what_if_actions must be an int >= 0, got {self.what_if_actions!r}")
        if self.max_objects < 1:
            raise ValueError(f"max_objects must be >= 1, got {self.max_objects}")
        if not 1 <= self.num_objects <= self.max_objects:
            raise ValueError(f"num_objects must be in 1..max_objects={self.max_objects}, got {self.num_objects}")
        if self.resolution < MIN_RESOLUTION:
            raise ValueError(f"resolution must be >= {MIN_RESOLUTION} pixels, got {self.resolution}")
        if self.property_sampler not in SAMPLERS:
            raise ValueError(f"property_sampler must be one of {sorted(SAMPLERS)}, got {self.property_sampler!r}")
        if self.shape_split not in ("train", "test"):
            raise ValueError(f"shape_split must be 'train' or 'test', got {self.shape_split!r}")
        if self.num_train_shapes < self.max_objects or self.num_test_shapes < self.max_objects:
            raise ValueError(
                f"num_train_shapes ({self.num_train_shapes}) and num_test_shapes ({self.num_test_shapes}) "
                f"must each be >= max_objects ({self.max_objects})"
            )
        if len(self.slide_speeds) != A.NUM_SPEEDS or min(self.slide_speeds) <= 0:
            raise ValueError(f"slide_speeds must be {A.NUM_SPEEDS} positive speeds, got {self.slide_speeds}")
        for name in ("workspace_half", "start_half", "camera_height", "striker_mass", "ramp_height", "sim_freq",
                     "max_interaction_time", "slow_push_speed", "slow_push_distance", "slide_contact_stroke",
                     "pusher_radius", "paddle_half_width", "bounce_threshold"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if self.pusher_shape not in PUSHER_SHAPES:
            raise ValueError(f"pusher_shape must be one of {PUSHER_SHAPES}, got {self.pusher_shape!r}")
        if not 0.0 <= self.collision_restitution <= 1.0:
            raise ValueError(f"collision_restitution must be in [0, 1], got {self.collision_restitution}")
        if self.start_half >= self.workspace_half:
            raise ValueError(f"start_half ({self.start_half}) must be < workspace_half ({self.workspace_half})")
        if self.ramp_start <= self.view_half:
            raise ValueError(f"ramp_start ({self.ramp_start}) must be > workspace_half + 0.045 ({self.view_half}): "
                             "the ramps stand outside the camera's view")

    @classmethod
    def from_dict(cls, d: dict) -> "TaskConfig":
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ValueError(f"unknown env config field(s) {unknown}; expected some of {sorted(names)}")
        return cls(**d)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["interactions"] = list(self.interactions)
        d["slide_speeds"] = list(self.slide_speeds)
        return d

    @property
    def num_shapes(self) -> int:
        return self.num_train_shapes + self.num_test_shapes

    @property
    def view_half(self) -> float:
        """Half-width (m) of the table area the camera sees: the workspace plus the largest object
        radius (4 cm) plus 5 mm, so an object whose centroid is in the workspace is wholly in view."""
        return self.workspace_half + 0.045

    @property
    def camera_fov(self) -> float:
        """Vertical (= horizontal) field of view in radians, covering ``view_half`` on the table."""
        return 2 * math.atan(self.view_half / self.camera_height)
