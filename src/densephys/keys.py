"""Every TensorDict key densephys reads or writes, in one place.

Import these names; never retype the strings. Shapes are per environment step, with the
environment's batch size in front (``[]`` for one env, ``[B]`` for a ParallelEnv, and
``[num_sequences, steps]`` in a collected dataset).

Observations (written by :class:`densephys.envs.DensePhysEnv` at reset and in ``"next"``):

- ``DEPTH``          ``[1, H, W]`` float32, metres along the camera axis, 0 where nothing is hit.
- ``SEGMENTATION``   ``[H, W]`` uint8, 0 background, ``k`` for object slot ``k - 1``.
- ``FLOW``           ``[2, H, W]`` float32. In ``"next"``: displacement in pixels of each
                     object pixel visible at t to where its material point is at t+1
                     (channel 0 along columns / x, channel 1 along rows / y); 0 elsewhere. At the
                     root (after ``step_mdp``) it is therefore the observed motion of the
                     *previous* interaction, zeros at reset: what ``model.observed_flow`` reads.
- ``OBJECT_POSE``    ``[max_objects, 7]`` float32, world position (m) + quaternion (wxyz) per slot.
- ``PHYSICS``        nested ground truth (never read by models): ``MASS`` and ``FRICTION``
                     ``[max_objects]`` float32 (kg, nominal coefficient against the table),
                     ``MATERIAL`` / ``MASS_BIN`` / ``FRICTION_BIN`` / ``SHAPE_ID``
                     ``[max_objects]`` int64 (-1 where absent or not defined), ``PRESENT`` bool.
- ``IS_INIT``        ``[1]`` bool, True on the first observation of a sequence.
- ``INTERACTION_COUNTS`` ``[NUM_TYPES, max_objects]`` int64: how often each interaction was applied
                     to each object so far in this sequence (the balanced-random policy reads it);
                     not stored in datasets (the actions give it).
- ``OUT_OF_WORKSPACE`` ``[1]`` bool: an object's centroid left the workspace during this step.
- ``WHAT_IF``        nested, only when the env config's ``what_if_actions`` K > 0 (what-if
                     supervision): ``(WHAT_IF, FLOW)`` ``[K, 2, H, W]`` float32, in ``"next"`` the
                     exact flow that each of K other interactions would have caused from the state
                     at t (simulated and restored before the executed one ran);
                     ``(WHAT_IF, ACTION)`` ``[K, 5]`` int64 those interactions' ``type,
                     object, direction, speed, side``; ``(WHAT_IF, ACTION_VECTOR)``
                     ``[K, ACTION_VECTOR_DIM]`` float32 their encoded vectors (zeros at reset).
- ``REDRAWS``        int64 scalar, in collected datasets only: how often the collector re-drew
                     this sequence because an object left the workspace (same in every step).

Slide-to-target (written by :class:`densephys.envs.SlideTarget`, a transform of the env):

- ``TARGET``         ``[2]`` float32, world xy (m) the object should slide to; NaN while none is set.
- ``GOAL_DEPTH``     ``[1, H, W]`` float32, the depth image with the object moved to the target
                     (the inverse and Push-Net-style planners read it; zeros while none is set).
- ``GOAL_SEGMENTATION`` ``[H, W]`` uint8, the segmentation of that image.

Action (the env's action spec is the composite ``ACTION``; see :mod:`densephys.actions`):

- ``ACTION_TYPE``, ``ACTION_OBJECT``, ``ACTION_DIRECTION``, ``ACTION_SPEED``, ``ACTION_SIDE``:
  int64 scalars.
- ``ACTION_VECTOR``  ``[ACTION_VECTOR_DIM]`` float32, the encoded action the model reads; written
  by policies with :func:`densephys.actions.encode_action`.

Model outputs (:mod:`densephys.models`): ``PRED_FLOW`` ``[2, H, W]``, ``ACTION_LOGITS`` (inverse
model), ``R_V`` / ``R_P`` / ``R_A`` / ``R_M`` (the memory's own state)
``[C, H', W']`` and the recurrent state ``MODEL_STATE`` (R_a of the previous step), which is read
at the root and written to ``("next", MODEL_STATE)``.

Planners (:mod:`densephys.policies.planners`): ``PLANNED_POSITION`` ``[2]`` float32, the world xy
(m) where the planner expects the object to end; ``PUSHNET_STATE`` the nested recurrent state of
the Push-Net-style planner (read at the root, written to ``("next", PUSHNET_STATE)``).
"""

# observations
DEPTH = "depth"
SEGMENTATION = "segmentation"
FLOW = "flow"
OBJECT_POSE = "object_pose"
IS_INIT = "is_init"
PHYSICS = "physics"
MASS = "mass"
FRICTION = "friction"
MATERIAL = "material"
MASS_BIN = "mass_bin"
FRICTION_BIN = "friction_bin"
SHAPE_ID = "shape_id"
PRESENT = "present"
REDRAWS = "redraws"
WHAT_IF = "what_if"
OUT_OF_WORKSPACE = "out_of_workspace"
INTERACTION_COUNTS = "interaction_counts"

# slide-to-target
TARGET = "target"
GOAL_DEPTH = "goal_depth"
GOAL_SEGMENTATION = "goal_segmentation"

# torchrl standard keys
NEXT = "next"
NEXT_DEPTH = (NEXT, DEPTH)
NEXT_SEGMENTATION = (NEXT, SEGMENTATION)
NEXT_FLOW = (NEXT, FLOW)
NEXT_WHAT_IF_FLOW = (NEXT, WHAT_IF, FLOW)
DONE = "done"
TERMINATED = "terminated"
TRUNCATED = "truncated"
REWARD = "reward"

# action
ACTION = "action"
ACTION_TYPE = (ACTION, "type")
ACTION_OBJECT = (ACTION, "object")
ACTION_DIRECTION = (ACTION, "direction")
ACTION_SPEED = (ACTION, "speed")
ACTION_SIDE = (ACTION, "side")
ACTION_VECTOR = "action_vector"
WHAT_IF_ACTION_VECTOR = (WHAT_IF, ACTION_VECTOR)
"""The what-if actions' vectors where a model reads them (a training batch's root, ``[B, T, K, A]``)."""
NEXT_WHAT_IF_ACTION_VECTOR = (NEXT, WHAT_IF, ACTION_VECTOR)
NEXT_WHAT_IF_ACTION = (NEXT, WHAT_IF, ACTION)

# model
PRED_FLOW = "flow_pred"
R_V = "R_v"
R_P = "R_p"
R_A = "R_a"
PRED_WHAT_IF_FLOW = (WHAT_IF, PRED_FLOW)
"""DensePhysNet in training: the predicted flow of each what-if action ``[B, T, K, 2, H, W]``."""
R_M = "R_m"
"""DensePhysNet: the memory's own state after each step, in that step's frame (``DensePhysNetOutput.r_m``)."""
REPRESENTATIONS = (R_P, R_V, R_M)
"""The representations a probe decodes; their keys are also their names in the probe results."""
MODEL_STATE = "densephys_state"
ACTION_LOGITS = "action_logits"
"""Inverse model: nested ``(ACTION_LOGITS, field)`` logits of each action field."""

# planners
PLANNED_POSITION = "planned_position"
PUSHNET_STATE = "pushnet_state"
OBSERVER_STATE = "observer_state"
"""The information-seeking policy's nested state (``densephys.policies.InformationSeekingPolicy``):
``log_belief [30, 30]`` over (friction bin, mass bin), ``predicted [30, 30, 3]`` the motion each
hypothesis gives under the action just chosen, ``pose [7]`` the object's pose before it,
``pending [1]`` whether an update is due and ``steps [1]`` the interactions seen; read at the
root, written to ``("next", OBSERVER_STATE)``."""
