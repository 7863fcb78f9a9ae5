"""Slide-to-target planners as torchrl policies (paper 4.3).

The task: one push must make an object slide to a target (``keys.TARGET``, world xy in metres,
written into the observation by :class:`densephys.envs.SlideTarget`). Every planner chooses one
of the 64 slides of the object (16 directions x 4 speeds, :func:`slide_candidates`) and writes it
as the env's action (``("action", field)`` and ``keys.ACTION_VECTOR``), so that
``env.rollout(policy=planner)`` and collectors work as with any torchrl policy.

- :class:`FlowPlanner`: a world model that predicts flow (DensePhysNet, the forward model, any
  model with the step-mode contract: reads ``depth``, ``action_vector`` and optionally
  ``is_init`` / ``keys.MODEL_STATE``, writes ``keys.PRED_FLOW``). All 64 candidates are one
  batched step of the model, from the current recurrent state; each candidate's end position is
  the object's silhouette moved by the predicted flow, converted to metres with the camera
  matrices (:class:`densephys.camera.Camera`); the candidate that ends nearest the target wins.
- :class:`InversePlanner`: the inverse model reads the current depth image and the goal image
  (``keys.GOAL_DEPTH``: the object rendered at the target) and the most probable slide is taken.
- :class:`PushNetPlanner`: the Push-Net-style model scores every candidate for the outcome
  (current mask, goal mask) given its LSTM history; the best-scoring one is taken. (Our
  Push-Net has no distance head: it was trained to tell the action that explains an outcome.)
- :class:`SimulatedPlanner`: the references. Each candidate is simulated in SAPIEN from the
  current scene (:meth:`densephys.envs.DensePhysTask.what_if`), with the object's true properties
  (``properties="true"``: the best the discrete action set allows) or with the training
  distribution's mean (``"prior"``: what no inference gives). It reads the simulator, not the
  observation: a bound for the task, not a robot's planner.

Recurrent state. Every executed interaction, exploratory or planned, must reach the model's
memory through the same step call, without flow. A planner's :meth:`~SlidePlanner.advance`
writes the state after the action in the tensordict (``("next", keys.MODEL_STATE)`` for
DensePhysNet, ``("next", keys.PUSHNET_STATE)`` for Push-Net), and ``forward`` = choose + advance.
:class:`ExploreThenPlan` runs the balanced-random policy for the first steps of a sequence and
advances the planner's memory on its actions, then plans.

Each planner also writes ``keys.PLANNED_POSITION`` ``[2]``: where it expects the object to end
(NaN for the inverse and Push-Net planners, which do not predict positions).
"""

from __future__ import annotations

import math

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase

from densephys import actions as A
from densephys import keys
from densephys.camera import Camera

__all__ = ["PLANNERS", "register_planner", "make_planner", "NUM_CANDIDATES", "slide_candidates", "simulated_slide_ends", "SlidePlanner", "FlowPlanner", "InversePlanner",
           "PushNetPlanner", "SimulatedPlanner", "ExploreThenPlan", "prior_properties"]

NUM_CANDIDATES = A.NUM_DIRECTIONS * A.NUM_SPEEDS
"""The slides a planner chooses among: candidate ``i`` is direction ``i // 4``, speed ``i % 4``."""

_ACTION_KEYS = [keys.ACTION_TYPE, keys.ACTION_OBJECT, keys.ACTION_DIRECTION, keys.ACTION_SPEED, keys.ACTION_SIDE]


def slide_candidates(batch: torch.Size | tuple = (), slot: int = 0) -> TensorDict:
    """The 64 slides of object ``slot`` as an action tensordict of batch ``[*batch, 64]``."""
    i = torch.arange(NUM_CANDIDATES)
    shape = (*batch, NUM_CANDIDATES)
    fields = {"type": torch.full_like(i, A.SLIDE), "object": torch.full_like(i, slot),
              "direction": i // A.NUM_SPEEDS, "speed": i % A.NUM_SPEEDS, "side": torch.zeros_like(i)}
    return TensorDict({k: v.expand(shape).clone() for k, v in fields.items()}, batch_size=shape)


def simulated_slide_ends(task, slot: int = 0, mass: float | None = None, friction: float | None = None) -> torch.Tensor:
    """``[64, 2]`` (float64) world xy where each of the 64 slides leaves object ``slot``, simulated in
    ``task`` from its current scene (restored after each) with that mass / friction (None: its own)."""
    cands = slide_candidates((), slot)
    ends = [torch.from_numpy(task.what_if({n: int(cands.get(n)[i]) for n in A.FIELD_NAMES}, mass=mass,
                                          friction=friction)[slot, :2].copy()) for i in range(NUM_CANDIDATES)]
    return torch.stack(ends).double()


def prior_properties() -> dict[str, float]:
    """Mean mass (kg) and friction of the training distribution (the paper's 30 x 30 grid)."""
    from densephys.envs.properties import FRICTION_GRID, MASS_GRID

    return {"mass": float(MASS_GRID.mean()), "friction": float(FRICTION_GRID.mean())}


class SlidePlanner(TensorDictModuleBase):
    """Base class: choose one of the 64 slides of object ``slot`` (module docs).

    Subclasses implement :meth:`choose` (and :meth:`advance` if they have a memory).

    Args:
        max_objects: the env's ``max_objects`` (the action vector's object centroids).
        slot: the object to slide.
    """

    def __init__(self, max_objects: int, slot: int = 0):
        super().__init__()
        if not 0 <= slot < max_objects:
            raise ValueError(f"slot must be in 0..{max_objects - 1}, got {slot}")
        self.max_objects = int(max_objects)
        self.slot = int(slot)
        self.in_keys = [keys.DEPTH, keys.SEGMENTATION, keys.TARGET]
        self.out_keys = [*_ACTION_KEYS, keys.ACTION_VECTOR, keys.PLANNED_POSITION]

    # ---- to implement --------------------------------------------------------------------
    def choose(self, td: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor]:
        """``(candidate index [N] int64, expected end xy [N, 2] float (NaN if unknown))`` for a
        flat ``[N]`` tensordict."""
        raise NotImplementedError

    def advance(self, td: TensorDictBase) -> TensorDictBase:
        """Write the memory after the action in ``td`` to ``("next", ...)`` (no memory: nothing)."""
        return td

    # ---- shared --------------------------------------------------------------------------
    def candidate_vectors(self, td: TensorDictBase) -> torch.Tensor:
        """``[N, 64, ACTION_VECTOR_DIM]`` action vectors of the candidates in a flat ``[N]`` td."""
        seg = td.get(keys.SEGMENTATION)
        cands = slide_candidates(td.batch_size, self.slot)
        return A.encode_action(cands, seg.unsqueeze(1).expand(*seg.shape[:1], NUM_CANDIDATES, *seg.shape[1:]),
                               self.max_objects)

    def target(self, td: TensorDictBase) -> torch.Tensor:
        if keys.TARGET not in td.keys():
            raise KeyError(f"a planner reads the target {keys.TARGET!r} (add densephys.envs.SlideTarget to the env)")
        t = td.get(keys.TARGET).double()
        if not torch.isfinite(t).all():
            raise ValueError(f"{keys.TARGET!r} is not set (NaN): call SlideTarget.set_target(xy) before planning")
        return t

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        batch = tensordict.batch_size
        flat = tensordict.reshape(-1) if len(batch) != 1 else tensordict
        with torch.no_grad():
            idx, planned = self.choose(flat)
        cands = slide_candidates((), self.slot)
        for key in _ACTION_KEYS:
            tensordict.set(key, cands.get(key[1])[idx].reshape(batch))
        tensordict.set(keys.ACTION_VECTOR, A.encode_action(tensordict.get(keys.ACTION), tensordict.get(keys.SEGMENTATION),
                                                           self.max_objects))
        tensordict.set(keys.PLANNED_POSITION, planned.float().reshape(*batch, 2))
        with torch.no_grad():
            return self.advance(tensordict)


class FlowPlanner(SlidePlanner):
    """Enumerate the 64 slides through a flow-predicting world model (module docs).

    Args:
        model: a step-mode tensordict module writing ``keys.PRED_FLOW``; if it has
            ``step_candidates(depth, vectors, state, is_init)`` (DensePhysNet, the forward model),
            the action-independent half of the step runs once.
        camera: the env's :class:`~densephys.camera.Camera` (``Camera.from_info(env.camera_info())``).
        max_objects, slot: see :class:`SlidePlanner`.
    """

    def __init__(self, model, camera: Camera, max_objects: int, slot: int = 0):
        super().__init__(max_objects, slot)
        self.model = model
        self.camera = camera
        self.in_keys = [*self.in_keys, keys.IS_INIT, keys.MODEL_STATE]
        if keys.FLOW in getattr(model, "in_keys", ()):
            self.in_keys.append(keys.FLOW)
        self.out_keys = [*self.out_keys, (keys.NEXT, keys.MODEL_STATE)]

    def predicted_flows(self, td: TensorDictBase, vectors: torch.Tensor) -> torch.Tensor:
        """``[N, 64, 2, H, W]`` predicted flow of each candidate."""
        depth = td.get(keys.DEPTH)
        state, is_init = td.get(keys.MODEL_STATE, None), td.get(keys.IS_INIT, None)
        # the observed motion of the last interaction, for models that read it (root keys.FLOW)
        observed = td.get(keys.FLOW, None) if keys.FLOW in getattr(self.model, "in_keys", ()) else None
        if hasattr(self.model, "step_candidates"):
            extra = {} if observed is None else {"observed_flow": observed}
            return self.model.step_candidates(depth, vectors, state, is_init, **extra).float()
        n, k = vectors.shape[:2]
        rep = lambda x: x.unsqueeze(1).expand(n, k, *x.shape[1:]).reshape(n * k, *x.shape[1:])  # noqa: E731
        step = TensorDict({keys.DEPTH: rep(depth), keys.ACTION_VECTOR: vectors.reshape(n * k, -1)}, batch_size=[n * k])
        if state is not None:
            step.set(keys.MODEL_STATE, rep(state))
        if is_init is not None:
            step.set(keys.IS_INIT, rep(is_init))
        if observed is not None:
            step.set(keys.FLOW, rep(observed))
        with _step_mode(self.model):
            out = self.model(step)
        flow = out.get(keys.PRED_FLOW).float()
        return flow.reshape(n, k, *flow.shape[1:])

    def predicted_ends(self, td: TensorDictBase) -> torch.Tensor:
        """``[N, 64, 2]`` world xy (m) where each candidate leaves the object."""
        flows = self.predicted_flows(td, self.candidate_vectors(td))  # [N, 64, 2, H, W]
        depth = td.get(keys.DEPTH).unsqueeze(1)  # [N, 1, 1, H, W]
        mask = (td.get(keys.SEGMENTATION) == self.slot + 1).unsqueeze(1)  # [N, 1, H, W]
        return self.camera.object_positions(depth, mask, flows)

    def choose(self, td):
        ends = self.predicted_ends(td)  # [N, 64, 2]
        dist = (ends - self.target(td).unsqueeze(1)).norm(dim=-1)
        idx = torch.nan_to_num(dist, nan=math.inf).argmin(-1)
        return idx, ends[torch.arange(len(idx)), idx]

    def advance(self, td):
        """One step of the model on the action taken (no flow given): its memory for the next step."""
        with _step_mode(self.model):
            self.model(td)
        return td


class InversePlanner(SlidePlanner):
    """The inverse model's most probable slide towards the goal image (module docs).

    The joint score of (direction, speed) is the sum of the two fields' log-probabilities.
    """

    def __init__(self, model, max_objects: int, slot: int = 0):
        super().__init__(max_objects, slot)
        self.model = model
        self.in_keys = [*self.in_keys, keys.GOAL_DEPTH]

    def choose(self, td):
        self.target(td)
        _, logits = self.model.features_and_logits(td.get(keys.DEPTH).float(), td.get(keys.GOAL_DEPTH).float())
        d = logits["direction"].log_softmax(-1)  # [N, 16]
        s = logits["speed"].log_softmax(-1)  # [N, 4]
        joint = (d.unsqueeze(-1) + s.unsqueeze(-2)).reshape(len(d), -1)  # index = direction * 4 + speed
        idx = joint.argmax(-1)
        return idx, torch.full((len(idx), 2), float("nan"))


class PushNetPlanner(SlidePlanner):
    """Push-Net-style: the best-scoring slide for (current mask, goal mask) (module docs).

    The LSTM history lives in the tensordict (``keys.PUSHNET_STATE``: ``h``, ``c``, and the last
    step's mask and action, folded into ``h, c`` once its outcome, the current mask, is seen).
    """

    def __init__(self, model, max_objects: int, slot: int = 0):
        super().__init__(max_objects, slot)
        self.model = model
        self.in_keys = [*self.in_keys, keys.GOAL_SEGMENTATION, keys.IS_INIT, keys.PUSHNET_STATE]
        self.out_keys = [*self.out_keys, (keys.NEXT, keys.PUSHNET_STATE)]

    def make_tensordict_primer(self, height: int, width: int):
        """A torchrl ``TensorDictPrimer`` for ``keys.PUSHNET_STATE`` (zeros: no history), so that
        rollouts and collectors carry the state from ``("next", key)`` to the root."""
        from torchrl.data import Binary, Composite, Unbounded
        from torchrl.envs import TensorDictPrimer

        hidden = self.model.config.hidden
        spec = Composite(h=Unbounded(shape=(hidden,)), c=Unbounded(shape=(hidden,)),
                         mask=Binary(n=width, shape=(height, width), dtype=torch.bool),
                         action=Unbounded(shape=(A.ACTION_VECTOR_DIM,)),
                         pending=Binary(n=1, shape=(1,), dtype=torch.bool))
        return TensorDictPrimer({keys.PUSHNET_STATE: spec}, expand_specs=True)

    def _history(self, td: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor]:
        n = td.shape[0]
        hidden = self.model.config.hidden
        mask = td.get(keys.SEGMENTATION) > 0
        h = c = torch.zeros(n, hidden)
        st = td.get(keys.PUSHNET_STATE, None)
        if st is None:
            return h, c
        fresh = td.get(keys.IS_INIT, torch.zeros(n, 1, dtype=torch.bool)).reshape(n)
        pending = st.get("pending").reshape(n) & ~fresh
        h, c = st.get("h").float(), st.get("c").float()
        if pending.any():
            e = self.model.embed_masks(st.get("mask")[pending], mask[pending])
            h2, c2 = self.model.advance(e, st.get("action")[pending], (h[pending], c[pending]))
            h, c = h.clone(), c.clone()
            h[pending], c[pending] = h2, c2
        keep = (~fresh).float()[:, None]
        return h * keep, c * keep

    def choose(self, td):
        self.target(td)
        h, _ = self._history(td)
        e = self.model.embed_masks(td.get(keys.SEGMENTATION) > 0, td.get(keys.GOAL_SEGMENTATION) > 0)
        idx = self.model.score_actions(h, e, self.candidate_vectors(td)).argmax(-1)
        return idx, torch.full((len(idx), 2), float("nan"))

    def advance(self, td):
        batch = td.batch_size
        flat = td.reshape(-1)
        h, c = self._history(flat)
        n = flat.shape[0]
        state = TensorDict({"h": h, "c": c, "mask": flat.get(keys.SEGMENTATION) > 0,
                            "action": flat.get(keys.ACTION_VECTOR).float(),
                            "pending": torch.ones(n, 1, dtype=torch.bool)}, batch_size=[n])
        td.set((keys.NEXT, keys.PUSHNET_STATE), state.reshape(batch))
        return td


class SimulatedPlanner(SlidePlanner):
    """A reference: every candidate simulated in SAPIEN from the current scene (module docs).

    Args:
        task: the env's :class:`~densephys.envs.DensePhysTask` (``env.task`` of a DensePhysEnv).
        properties: ``"true"`` (the object's own mass and friction) or ``"prior"`` (the training
            distribution's mean, :func:`prior_properties`).
        slot: the object to slide.
    """

    def __init__(self, task, properties: str = "true", slot: int = 0):
        super().__init__(task.cfg.max_objects, slot)
        if properties not in ("true", "prior"):
            raise ValueError(f"properties must be 'true' or 'prior', got {properties!r}")
        self.task = task
        self.properties = properties

    def simulated_ends(self) -> torch.Tensor:
        """``[64, 2]`` world xy where each candidate leaves the object, simulated."""
        props = prior_properties() if self.properties == "prior" else {"mass": None, "friction": None}
        return simulated_slide_ends(self.task, self.slot, **props)

    def choose(self, td):
        if td.shape[0] != 1:
            raise ValueError(f"SimulatedPlanner plans for its one in-process scene, got a batch of {td.shape[0]}")
        ends = self.simulated_ends()
        idx = (ends - self.target(td)[0]).norm(dim=-1).argmin()
        return idx.reshape(1), ends[idx].reshape(1, 2)


class ExploreThenPlan(TensorDictModuleBase):
    """The exploration policy for the first ``explore_steps`` interactions of a sequence (the
    planner's memory advanced on each of its actions), then the planner.

    The step count is read from ``keys.INTERACTION_COUNTS`` (the env's), so the policy holds no
    state of its own. Every element of a batch must be at the same step.
    """

    def __init__(self, explore: TensorDictModuleBase, planner: SlidePlanner, explore_steps: int):
        super().__init__()
        if isinstance(explore_steps, bool) or not isinstance(explore_steps, int) or explore_steps < 0:
            raise ValueError(f"explore_steps must be a non-negative integer, got {explore_steps!r}")
        self.explore, self.planner, self.explore_steps = explore, planner, explore_steps
        self.in_keys = sorted({*explore.in_keys, *planner.in_keys}, key=str)
        self.out_keys = planner.out_keys

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        done = tensordict.get(keys.INTERACTION_COUNTS).flatten(-2).sum(-1).reshape(-1)
        if not bool((done == done[0]).all()):
            raise ValueError(f"ExploreThenPlan needs every batch element at the same step, got counts {done.tolist()}")
        if int(done[0]) < self.explore_steps:
            self.explore(tensordict)
            tensordict.set(keys.PLANNED_POSITION, torch.full((*tensordict.batch_size, 2), float("nan")))
            with torch.no_grad():
                return self.planner.advance(tensordict)
        return self.planner(tensordict)


PLANNERS: dict = {}
"""Planner factories by model name: ``factory(model, camera, max_objects, slot) -> SlidePlanner``."""


def register_planner(model_name: str, factory, *, replace: bool = False) -> None:
    """Plan with ``factory(model, camera, max_objects, slot)`` for runs of model ``model_name``."""
    if model_name in PLANNERS and not replace:
        raise ValueError(f"a planner is already registered for model {model_name!r}; pass replace=True")
    PLANNERS[model_name] = factory


def make_planner(model_name: str, model, camera: Camera, max_objects: int, slot: int = 0) -> SlidePlanner:
    """The planner of a trained model of ``model_name`` (see :data:`PLANNERS`)."""
    if model_name not in PLANNERS:
        raise ValueError(f"no planner for model {model_name!r}; registered: {sorted(PLANNERS)} "
                         "(densephys.policies.planners.register_planner adds one)")
    return PLANNERS[model_name](model, camera, max_objects, slot)


register_planner("densephysnet", lambda m, cam, k, slot: FlowPlanner(m, cam, k, slot))
register_planner("forward", lambda m, cam, k, slot: FlowPlanner(m, cam, k, slot))
register_planner("inverse", lambda m, cam, k, slot: InversePlanner(m, k, slot))
register_planner("pushnet", lambda m, cam, k, slot: PushNetPlanner(m, k, slot))


class _step_mode:
    """Step mode for a model that has ``set_recurrent_mode`` (a no-op for one that has not)."""

    def __init__(self, model):
        self.ctx = model.set_recurrent_mode(False) if hasattr(model, "set_recurrent_mode") else None

    def __enter__(self):
        if self.ctx is not None:
            self.ctx.__enter__()

    def __exit__(self, *exc):
        if self.ctx is not None:
            return self.ctx.__exit__(*exc)
        return False
