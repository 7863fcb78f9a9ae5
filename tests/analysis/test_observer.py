"""densephys.analysis.observer and the information-seeking policy: exact posteriors on a stub simulator,
the information gain, the real scene restored, bad input."""

import math

import numpy as np
import pytest
import torch

from densephys import keys
from densephys.envs.properties import FRICTION_GRID, MASS_GRID, NUM_BINS
from densephys.analysis.observer import (Belief, IdealObserver, ObserverConfig, expected_information_gain, most_informative,
                                motion_of, task_simulator, yaw_of)

SCALE = ObserverConfig().scale


def _stub(action, friction, mass):
    """A deterministic simulator linear in the properties: action "a" moves x with friction,
    "b" moves y with mass, "c" does the same whatever the properties."""
    if action["name"] == "a":
        return np.array([0.5 - friction * 0.5, 0.0, 0.0])
    if action["name"] == "b":
        return np.array([0.0, 0.4 - mass, 0.1])
    return np.array([0.02, 0.01, 0.0])


@pytest.mark.parametrize("stride", [1, 2, 3])
def test_the_belief_update_is_the_exact_posterior_of_a_stub_simulator(stride):
    obs = IdealObserver(_stub, ObserverConfig(stride=stride))
    f, m = np.meshgrid(FRICTION_GRID, MASS_GRID, indexing="ij")
    log_p = np.zeros((NUM_BINS, NUM_BINS))
    for name, observed in (("a", [0.23, 0.0, 0.0]), ("b", [0.0, 0.25, 0.1]), ("a", [0.22, 0.0, 0.01])):
        pred = obs.predict({"name": name})  # linear in the grid values: the interpolation is exact
        np.testing.assert_allclose(pred, np.stack(np.broadcast_arrays(*[np.vectorize(
            lambda ff, mm, c=c: _stub({"name": name}, ff, mm)[c])(f, m) for c in range(3)]), -1), atol=1e-12)
        obs.update(pred, observed)
        d = pred - np.array(observed)
        log_p += -0.5 * ((d / SCALE) ** 2).sum(-1)
    expected = np.exp(log_p - log_p.max())
    expected /= expected.sum()
    np.testing.assert_allclose(obs.belief.p, expected, rtol=1e-9, atol=1e-15)
    # friction 0.5 - 0.5 f = 0.225 -> f = 0.55 (bin 14.5); mass 0.4 - m = 0.25 -> m = 0.15 (bin 12.9)
    assert obs.belief.mode() in ((14, 13), (15, 13))


def test_d_err_and_median_of_a_certain_belief():
    log_p = np.full((NUM_BINS, NUM_BINS), -np.inf)
    log_p[7, 21] = 0.0
    b = Belief(log_p)
    assert b.d_err(7, 21) == (0.0, 0.0) and b.median_error(7, 21) == (0.0, 0.0)
    assert b.d_err(10, 20) == (3.0, 1.0) and b.mode() == (7, 21)
    u = Belief()
    assert u.d_err(0, 0) == pytest.approx((14.5, 14.5))  # uniform: the mean distance to bin 0


def test_information_gain_is_zero_for_equal_outcomes_and_log_s_for_separated_ones():
    assert expected_information_gain(np.zeros((8, 3)), SCALE) == 0.0
    far = np.zeros((8, 3))
    far[:, 0] = np.arange(8) * 1.0  # 1 m apart: told apart for sure
    assert expected_information_gain(far, SCALE) == pytest.approx(math.log(8))


def test_the_most_informative_candidate_separates_the_hypotheses():
    rng = np.random.default_rng(0)
    cands = [{"name": "c"}, {"name": "a"}, {"name": "b"}]
    best, gains = most_informative(Belief(), cands, _stub, SCALE, rng, num_samples=12)
    assert gains[0] == 0.0  # every hypothesis moves the same way under "c": ignored
    # "a" spreads 0.15 m over friction, "b" 0.09 m over mass: "a" tells more apart
    assert best == 1 and gains[1] > gains[2] > 0


@pytest.mark.parametrize("field, kwargs, message", [
    ("sigma_xy", dict(sigma_xy=0.0), r"observer\.sigma_xy must be a positive number, got 0\.0"),
    ("sigma_yaw_deg", dict(sigma_yaw_deg=-1), r"observer\.sigma_yaw_deg must be a positive number, got -1"),
    ("stride", dict(stride=0), r"observer\.stride must be an integer in \[1, 29\], got 0"),
])
def test_bad_noise_or_stride_is_refused_naming_the_field(field, kwargs, message):
    with pytest.raises(ValueError, match=message):
        ObserverConfig(**kwargs)


def test_no_candidates_or_no_samples_are_refused():
    with pytest.raises(ValueError, match="candidates must hold at least one action"):
        most_informative(Belief(), [], _stub, SCALE, np.random.default_rng(0), 4)
    with pytest.raises(ValueError, match="belief samples must be >= 1, got 0"):
        most_informative(Belief(), [{"name": "a"}], _stub, SCALE, np.random.default_rng(0), 0)


def test_motion_of_reads_the_yaw_change_across_the_seam():
    q = lambda yaw: [math.cos(yaw / 2), 0, 0, math.sin(yaw / 2)]  # noqa: E731
    p0, p1 = np.array([0.1, 0.2, 0.0, *q(3.1)]), np.array([0.13, 0.16, 0.0, *q(-3.1)])
    np.testing.assert_allclose(motion_of(p0, p1), [0.03, -0.04, 2 * math.pi - 6.2], atol=1e-9)
    assert yaw_of(np.array(q(0.5))) == pytest.approx(0.5)


# ---------------------------------------------------------------------- the real scene

@pytest.fixture(scope="module")
def task():
    from densephys.envs import load_env_config
    from densephys.envs.task import DensePhysTask

    from ..conftest import SMALL

    t = DensePhysTask(task_config=load_env_config("slide_collide", **SMALL), obs_mode="none")
    yield t
    t.close()


def test_the_interpolated_motions_match_direct_simulation(task):
    """stride 2 against 60 hypotheses simulated directly, a fast slide and a collision: the
    displacement is off by a few hundredths of the noise on average, under half of it at worst."""
    task.reset(seed=1)
    sim = task_simulator(task)
    obs = IdealObserver(sim, ObserverConfig(stride=2))
    rng = np.random.default_rng(0)
    for action in (dict(type=0, object=0, direction=4, speed=3, side=0), dict(type=1, object=0, direction=0, speed=0, side=1)):
        pred = obs.predict(action)
        pts = rng.integers(0, NUM_BINS, (30, 2))
        err = np.array([np.abs(pred[f, m, :2] - sim(action, FRICTION_GRID[f], MASS_GRID[m])[:2]).max() for f, m in pts])
        assert err.mean() < 0.05 * SCALE[0] and err.max() < 0.5 * SCALE[0], (action, err.mean(), err.max())


@pytest.mark.parametrize("sigma_xy, sigma_yaw_deg", [(2e-4, 0.2), (ObserverConfig.sigma_xy, ObserverConfig.sigma_yaw_deg)])
def test_the_posterior_mode_reaches_grid_properties_within_a_few_interactions(task, sigma_xy, sigma_yaw_deg):
    """Three slides and three collisions, on a fixed seed: a near-exact camera finds both bins;
    the default one-pixel camera leaves friction within 1 bin and learns mass slowly (a collision
    moves the object ~24 mm, ~0.5 mm per mass bin, against a 6 mm noise)."""
    task.reset(seed=3)
    truth = (20, 8)  # friction bin, mass bin (both on the stride-2 sub-grid)
    task.set_properties(0, friction=float(FRICTION_GRID[truth[0]]), mass=float(MASS_GRID[truth[1]]))
    obs = IdealObserver(task_simulator(task), ObserverConfig(sigma_xy=sigma_xy, sigma_yaw_deg=sigma_yaw_deg),
                        rng=np.random.default_rng(0))
    actions = [dict(type=0, object=0, direction=d, speed=s, side=0) for d, s in ((0, 3), (8, 2), (4, 1))]
    actions += [dict(type=1, object=0, direction=0, speed=0, side=side) for side in (0, 1, 0)]
    for a in actions:
        pred = obs.predict(a)
        before = task.object_poses()[0].copy()
        task.run_interaction(task.parse_action(a))
        obs.update(pred, obs.observe(motion_of(before, task.object_poses()[0])))
    mode = obs.belief.mode()
    if sigma_xy < 1e-3:
        assert mode == truth and obs.belief.d_err(*truth)[0] < 0.5
    else:
        prior = Belief().d_err(*truth)  # 9.3 / 8.9
        d_f, d_m = obs.belief.d_err(*truth)
        assert abs(mode[0] - truth[0]) <= 1 and d_f < 3.0 and d_m < prior[1] - 2


def test_a_rollout_with_the_policy_equals_a_replay_of_its_actions(env):
    """The scene is restored after every what-if: the chosen actions replayed from the same reset
    give exactly the same poses, and the belief was updated at every step."""
    from torchrl.envs import TransformedEnv

    from densephys.policies import InformationSeekingPolicy

    policy = InformationSeekingPolicy(env.task, num_candidates=4, num_samples=4, seed=0)
    tenv = TransformedEnv(env, policy.make_tensordict_primer())
    env.set_seed(5)
    roll = tenv.rollout(3, policy, break_when_any_done=False)
    assert roll[keys.NEXT, keys.OBSERVER_STATE, "steps"].reshape(-1).tolist() == [0, 1, 2]
    assert roll[keys.NEXT, keys.OBSERVER_STATE, "log_belief"][1].exp().sum() == pytest.approx(1.0)
    assert not torch.equal(roll[keys.NEXT, keys.OBSERVER_STATE, "log_belief"][2],
                           roll[keys.NEXT, keys.OBSERVER_STATE, "log_belief"][1])
    env.set_seed(5)
    td = env.reset()
    for t in range(3):
        td.set(keys.ACTION, roll[t][keys.ACTION].clone())
        td = env.step(td)
        replay, rolled = td[keys.NEXT, keys.OBJECT_POSE][0].numpy(), roll[t][keys.NEXT, keys.OBJECT_POSE][0].numpy()
        np.testing.assert_array_equal(replay, rolled)
        td = td[keys.NEXT].clone()


def test_the_policy_refuses_bad_counts(env):
    from densephys.policies import InformationSeekingPolicy

    for kw, name in ((dict(num_candidates=0), "num_candidates"), (dict(num_samples=0), "num_samples")):
        with pytest.raises(ValueError, match=f"{name} must be an integer >= 1, got 0"):
            InformationSeekingPolicy(env.task, **kw)


# ---------------------------------------------------------------------- the learned belief

class _FixedRp(torch.nn.Module):
    """A stand-in model in step mode: R_p is a fixed map, the memory a count of the steps."""

    def __init__(self, rp):
        super().__init__()
        self.rp = rp

    def set_recurrent_mode(self, mode=True):
        import contextlib

        return contextlib.nullcontext(self)

    def forward(self, td):
        td.set(keys.R_P, self.rp.clone())
        state = td.get(keys.MODEL_STATE, torch.zeros(1))
        td.set((keys.NEXT, keys.MODEL_STATE), state + 1)
        return td


class _KnownDecoder:
    def __init__(self, p):
        self.p, self.seen = np.asarray(p, np.float64), []

    def predict_proba(self, x):
        self.seen.append(np.asarray(x))
        return self.p[None]


def test_the_learned_belief_is_the_product_of_the_decoders_probabilities():
    from tensordict import TensorDict

    from densephys.analysis.learned_belief import LearnedBelief
    from densephys.analysis.probes import bbox_features

    rng = np.random.default_rng(0)
    pf, pm = rng.dirichlet(np.ones(NUM_BINS)), rng.dirichlet(np.ones(NUM_BINS))
    pm[[3, 7]] = 0.0  # classes a decoder never saw: probability 0, log-probability -inf
    pm /= pm.sum()
    late = {"friction": _KnownDecoder(np.eye(NUM_BINS)[4]), "mass": _KnownDecoder(np.eye(NUM_BINS)[9])}
    decoders = {0: {"friction": _KnownDecoder(pf), "mass": _KnownDecoder(pm)}, 2: late}
    rp = torch.arange(2 * 8 * 8, dtype=torch.float32).reshape(2, 8, 8)
    seg = torch.zeros(32, 32, dtype=torch.uint8)
    seg[4:12, 20:28] = 1
    reader = LearnedBelief(_FixedRp(rp), decoders, pool=2, action_dim=5)
    td = TensorDict({keys.DEPTH: torch.zeros(1, 32, 32), keys.SEGMENTATION: seg, keys.IS_INIT: torch.ones(1, dtype=torch.bool)}, [])
    for step in (0, 1):  # step 1 has no decoders of its own: step 0's read it
        b = reader.read(td, step)  # the joint p_f(f) p_m(m), to the rounding of the log-space Belief
        np.testing.assert_allclose(b.p, np.outer(pf, pm), rtol=1e-12, atol=0)
        np.testing.assert_allclose(b.marginals()[0], pf, rtol=1e-12)
        assert np.isneginf(b.log_p[:, [3, 7]]).all()
    # the decoders got the probe's bounding-box features of R_p, and the reader wrote no action into td
    np.testing.assert_array_equal(decoders[0]["friction"].seen[0], bbox_features(rp[None], seg[None], slot=0, pool=2))
    assert keys.ACTION_VECTOR not in td.keys() and keys.R_P not in td.keys()
    assert reader.read(td, 5).mode() == (4, 9) and reader.decoder_step(5) == 2
    np.testing.assert_allclose(Belief.from_marginals(3 * pf, pm).p, np.outer(pf, pm), rtol=1e-12, atol=0)  # normalised
    td.set(keys.ACTION_VECTOR, torch.zeros(5))
    assert reader.advance(td).get((keys.NEXT, keys.MODEL_STATE)).item() == 1.0


@pytest.mark.parametrize("p_f, message", [(np.ones(29), r"p_friction must be 30 .*got shape \(29,\)"),
                                          (-np.ones(30), "p_friction must be 30 non-negative"),
                                          (np.zeros(30), "with a positive sum, got shape \\(30,\\), sum 0")])
def test_bad_marginals_are_refused_naming_them(p_f, message):
    with pytest.raises(ValueError, match=message):
        Belief.from_marginals(p_f, np.ones(30))


def test_a_learned_belief_needs_decoders():
    from densephys.analysis.learned_belief import LearnedBelief

    with pytest.raises(ValueError, match="decoders must hold the decoders of at least one step"):
        LearnedBelief(_FixedRp(torch.zeros(2, 4, 4)), {}, pool=2, action_dim=5)
    with pytest.raises(ValueError, match=r"decoders\[0\] must have \['friction', 'mass'\]"):
        LearnedBelief(_FixedRp(torch.zeros(2, 4, 4)), {0: {"friction": None}}, pool=2, action_dim=5)


def test_the_step_by_step_read_equals_the_probe_features_of_the_whole_sequence(env):
    """The reader runs the model step by step with its memory in the tensordict; its features at
    every step equal the ones the decoders are fit on (sequence mode over the rollout)."""
    from torchrl.envs.utils import step_mdp

    from densephys.analysis.learned_belief import LearnedBelief
    from densephys.data.sequences import Sequences
    from densephys.models import DensePhysNet
    from densephys.policies import BalancedRandomPolicy
    from densephys.training.validation import extract_representations

    torch.manual_seed(0)
    model = DensePhysNet(channels=8, num_res_blocks=2, image_size=(32, 32), memory="warp_mean", observed_flow=True)
    reader = LearnedBelief(model, {0: {"friction": None, "mass": None}}, pool=2, action_dim=model.config.action_dim)
    env.set_seed(11)
    td, policy, state, feats, steps = env.reset(), BalancedRandomPolicy(env.config, seed=11), None, [], []
    for _ in range(3):
        td = policy(td)
        if state is not None:
            td.set(keys.MODEL_STATE, state)
        feats.append(reader.features(td))
        state = reader.advance(td).get((keys.NEXT, keys.MODEL_STATE))
        td = env.step(td)
        steps.append(td.exclude(keys.MODEL_STATE, (keys.NEXT, keys.MODEL_STATE)).clone())
        td = step_mdp(td)
    seq = Sequences.from_tensordict(torch.stack(steps)[None])
    whole = extract_representations(model, seq, pool=2)["R_p"][0]
    np.testing.assert_allclose(np.concatenate(feats), whole, rtol=1e-5, atol=1e-6)
