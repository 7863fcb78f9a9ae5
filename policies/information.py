"""Information-seeking exploration: the next interaction is the one whose outcome, simulated under
samples of the current belief, best tells the hypotheses apart (beyond the paper).

At every call the policy

1. updates the belief with the motion just observed (the object's pose now against the pose the
   state kept before the last action, plus the observer's camera noise), using the motions each
   hypothesis gave under that action, simulated from the same pre-interaction state;
2. draws ``num_samples`` (friction, mass) hypotheses from the belief and simulates, for each of
   ``num_candidates`` candidate interactions (collisions and a random subset of the slides that
   keep the object inside the workspace, by :class:`BalancedRandomPolicy`'s guard), the motion
   each sample gives;
3. picks the candidate of the largest :func:`~densephys.analysis.observer.expected_information_gain`
   (the first on ties) and simulates that action under every hypothesis of the grid for the next
   update.

Two beliefs. By default the :class:`~densephys.analysis.observer.IdealObserver`'s (the limit of
active exploration). With ``learned`` (a :class:`~densephys.analysis.learned_belief.LearnedBelief`),
the trained model's: at every call the 30-way decoders' posterior read from R_p at the current
step replaces step 1 (nothing is updated by Bayes' rule, and step 3 simulates nothing: the next
belief is read from the next frame), the samples are drawn from it and simulated as in step 2, and
the model's memory is advanced on the chosen action (``("next", keys.MODEL_STATE)``; add
``learned.make_tensordict_primer(h, w)`` to the env too).
Its state lives in the tensordict (``keys.OBSERVER_STATE``, read at the root and written to
``("next", keys.OBSERVER_STATE)``); :meth:`InformationSeekingPolicy.make_tensordict_primer` adds
it to an env so that ``env.rollout`` and collectors carry it; a fresh sequence (``is_init``, or no
state) starts from the uniform belief. The policy simulates in its one in-process scene
(``env.task``), so it acts on a batch of one.
"""

from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase

from densephys import keys
from densephys import actions as A
from densephys.envs.properties import NUM_BINS
from densephys.analysis.learned_belief import LearnedBelief
from densephys.analysis.observer import Belief, IdealObserver, ObserverConfig, most_informative, motion_of, task_simulator
from densephys.policies.exploration import BalancedRandomPolicy

__all__ = ["InformationSeekingPolicy", "write_action"]


def write_action(tensordict: TensorDictBase, action: dict, max_objects: int) -> TensorDictBase:
    """Write the action dict ``action`` as the env's action (``("action", field)``) and its
    ``keys.ACTION_VECTOR`` into ``tensordict`` (any batch shape: the same action everywhere)."""
    for name in A.FIELD_NAMES:
        tensordict.set((keys.ACTION, name), torch.tensor(action[name]).reshape(tensordict.shape))
    tensordict.set(keys.ACTION_VECTOR, A.encode_action(tensordict.get(keys.ACTION), tensordict.get(keys.SEGMENTATION),
                                                       max_objects))
    return tensordict


class InformationSeekingPolicy(TensorDictModuleBase):
    """Information-seeking exploration of the object in ``slot`` (module docs).

    Args:
        task: the env's :class:`~densephys.envs.DensePhysTask` (``env.task`` of a DensePhysEnv).
        config: the observer's noise model and simulation stride.
        num_candidates: interactions scored per step (>= 1; collisions always among them).
        num_samples: belief samples simulated per candidate (>= 1).
        slot: the object explored.
        seed: the generator of the candidate subset, the belief samples and the observation noise.
        learned: read the belief from this trained model's decoders instead of the ideal observer's.
    """

    def __init__(self, task, config: ObserverConfig | None = None, num_candidates: int = 16, num_samples: int = 16,
                 slot: int = 0, seed: int = 0, learned: LearnedBelief | None = None):
        super().__init__()
        for name, v in (("num_candidates", num_candidates), ("num_samples", num_samples)):
            if not (isinstance(v, int) and v >= 1):
                raise ValueError(f"{name} must be an integer >= 1, got {v!r}")
        self.task, self.slot, self.learned = task, slot, learned
        self.num_candidates, self.num_samples = num_candidates, num_samples
        self.rng = np.random.default_rng(seed)
        self.observer = IdealObserver(task_simulator(task, slot), config, rng=self.rng)
        self.guard = BalancedRandomPolicy(task.cfg)
        self.types = [A.INTERACTIONS.index(n) for n in task.cfg.interactions]
        self.in_keys = [keys.SEGMENTATION, keys.OBJECT_POSE, keys.IS_INIT, keys.OBSERVER_STATE]
        self.out_keys = [keys.ACTION_TYPE, keys.ACTION_OBJECT, keys.ACTION_DIRECTION, keys.ACTION_SPEED,
                         keys.ACTION_SIDE, keys.ACTION_VECTOR, (keys.NEXT, keys.OBSERVER_STATE)]
        if learned is not None:
            self.in_keys = [*self.in_keys, keys.DEPTH, keys.MODEL_STATE, keys.FLOW]
            self.out_keys = [*self.out_keys, (keys.NEXT, keys.MODEL_STATE)]
        self.last_gains: list[float] = []

    def set_seed(self, seed: int) -> None:
        self.rng = np.random.default_rng(int(seed))
        self.observer.rng = self.rng

    @staticmethod
    def make_tensordict_primer():
        """A torchrl ``TensorDictPrimer`` for ``keys.OBSERVER_STATE`` (zeros: the uniform belief,
        nothing pending)."""
        from torchrl.data import Binary, Composite, Unbounded
        from torchrl.envs import TensorDictPrimer

        spec = Composite(log_belief=Unbounded(shape=(NUM_BINS, NUM_BINS), dtype=torch.float64),
                         predicted=Unbounded(shape=(NUM_BINS, NUM_BINS, 3), dtype=torch.float64),
                         pose=Unbounded(shape=(7,), dtype=torch.float64),
                         pending=Binary(n=1, shape=(1,), dtype=torch.bool),
                         steps=Unbounded(shape=(1,), dtype=torch.int64))
        return TensorDictPrimer({keys.OBSERVER_STATE: spec}, expand_specs=True)

    # ------------------------------------------------------------------ the belief
    def belief_of(self, td: TensorDictBase) -> tuple[Belief, int]:
        """The belief after the motion the (un-batched) ``td`` shows, and the interactions seen."""
        state = td.get(keys.OBSERVER_STATE, None)
        fresh = bool(td.get(keys.IS_INIT, torch.zeros(1, dtype=torch.bool)).reshape(-1)[0])
        steps = 0 if (state is None or fresh) else int(state.get("steps").reshape(-1)[0])
        pending = not (state is None or fresh) and bool(state.get("pending").reshape(-1)[0])
        if self.learned is not None:
            steps += int(pending)
            return self.learned.read(td, steps), steps
        if state is None or fresh:
            return Belief(), 0
        belief = Belief(state.get("log_belief").numpy())
        if pending:
            moved = motion_of(state.get("pose").numpy(), td.get(keys.OBJECT_POSE)[self.slot].double().numpy())
            belief.update(self.observer.log_likelihood(state.get("predicted").numpy(), self.observer.observe(moved)))
            steps += 1
        return belief, steps

    # ------------------------------------------------------------------ the candidates
    def candidates(self, pose_xy: torch.Tensor) -> list[dict]:
        """The collisions and up to ``num_candidates`` minus their number of the in-workspace
        slides (drawn without replacement), as action dicts."""
        dir_ok, side_ok = self.guard._valid_parameters(pose_xy.double().reshape(1, 1, 2))
        dir_ok, side_ok = dir_ok[0, 0], side_ok[0, 0]
        base = dict(type=0, object=self.slot, direction=0, speed=0, side=0)
        collide = [dict(base, type=A.COLLIDE, side=s) for s in range(A.NUM_SIDES)
                   if A.COLLIDE in self.types and bool(side_ok[s])]
        slides = [dict(base, type=A.SLIDE, direction=d, speed=s) for s in range(A.NUM_SPEEDS)
                  for d in range(A.NUM_DIRECTIONS) if A.SLIDE in self.types and bool(dir_ok[1 + s, d])]
        room = max(self.num_candidates - len(collide), 0)
        if len(slides) > room:
            slides = [slides[i] for i in sorted(self.rng.choice(len(slides), room, replace=False))]
        out = collide[:self.num_candidates] + slides
        if not out:
            raise RuntimeError(f"no interaction keeps object {self.slot} inside the workspace at {pose_xy.tolist()}")
        return out

    def choose(self, belief: Belief, cands: list[dict]) -> int:
        """The index of the candidate of the largest expected information gain (first on ties)."""
        best, self.last_gains = most_informative(belief, cands, self.observer.simulate, self.observer.config.scale,
                                                 self.rng, self.num_samples)
        return best

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        if tensordict.batch_dims > 1 or (tensordict.batch_dims == 1 and tensordict.shape[0] != 1):
            raise ValueError("InformationSeekingPolicy acts in its one in-process scene: a batch of one, got "
                             f"{tuple(tensordict.shape)}")
        td = tensordict.reshape(-1)[0] if tensordict.batch_dims else tensordict
        belief, steps = self.belief_of(td)
        pose = td.get(keys.OBJECT_POSE)[self.slot]
        cands = self.candidates(pose[:2])
        action = cands[self.choose(belief, cands)]
        # the ideal observer's update needs every hypothesis' motion; the learned belief reads the next frame
        predicted = self.observer.predict(action) if self.learned is None else np.zeros((NUM_BINS, NUM_BINS, 3))
        write_action(tensordict, action, self.task.cfg.max_objects)
        state = TensorDict({"log_belief": torch.from_numpy(belief.log_p), "predicted": torch.from_numpy(predicted),
                            "pose": pose.double(), "pending": torch.ones(1, dtype=torch.bool),
                            "steps": torch.tensor([steps])}, batch_size=[])
        tensordict.set((keys.NEXT, keys.OBSERVER_STATE), state.expand(tensordict.shape) if tensordict.batch_dims else state)
        if self.learned is not None:
            self.learned.advance(tensordict)
        return tensordict
