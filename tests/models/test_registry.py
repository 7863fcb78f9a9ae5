"""The model registry (densephys.models.registry): every registered model builds and trains one
step through the common contract; bad names and keys fail naming them; a model of one's own
plugs in."""

import contextlib
import dataclasses

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModuleBase
from torch import nn

from densephys import keys
from densephys import actions as A
from densephys.models import (
    MODELS,
    BaselineConfig,
    DensePhysNet,
    DensePhysNetConfig,
    ForwardModel,
    InverseModel,
    PushNetModel,
    available_models,
    build_model,
    register_model,
)

B, T, H = 2, 3, 16
SMALL = {
    "densephysnet": dict(channels=4, num_res_blocks=1, action_hidden=[8], predictor_channels=[4], image_size=[H, H]),
    "forward": dict(channels=4, num_res_blocks=1, action_hidden=[8], predictor_channels=[4], image_size=[H, H]),
    "inverse": dict(channels=4, downsample=2),
    "pushnet": dict(channels=4, hidden=8, downsample=2),
}


@pytest.fixture(autouse=True)
def _one_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def _batch() -> TensorDict:
    """What ``Sequences.training_input`` gives a model: a [B, T] batch with the next frame and flow."""
    g = torch.Generator().manual_seed(0)
    depth = 0.7 - 0.04 * torch.rand(B, T, 1, H, H, generator=g)
    seg = (torch.rand(B, T, H, H, generator=g) > 0.7).to(torch.uint8)
    act = torch.zeros(B, T, A.ACTION_VECTOR_DIM)
    act[..., 0] = 1  # type 0 with direction 0, speed 0, side 0
    act[..., A.NUM_TYPES] = 1
    is_init = torch.zeros(B, T, 1, dtype=torch.bool)
    is_init[:, 0] = True
    return TensorDict({
        keys.DEPTH: depth, keys.SEGMENTATION: seg, keys.ACTION_VECTOR: act, keys.IS_INIT: is_init,
        keys.NEXT: {keys.DEPTH: depth.roll(-1, 1), keys.SEGMENTATION: seg.roll(-1, 1),
                    keys.FLOW: torch.randn(B, T, 2, H, H, generator=g)},
    }, [B, T])


def test_registered_models_and_their_classes():
    assert available_models()[:4] == ["densephysnet", "forward", "inverse", "pushnet"]
    expected = {"densephysnet": (DensePhysNet, DensePhysNetConfig, True),
                "forward": (ForwardModel, DensePhysNetConfig, True),
                "inverse": (InverseModel, BaselineConfig, False),
                "pushnet": (PushNetModel, BaselineConfig, False)}
    for name, (model_cls, config_cls, flow) in expected.items():
        assert (MODELS[name].model_cls, MODELS[name].config_cls) == (model_cls, config_cls)
        assert model_cls.predicts_flow is flow


@pytest.mark.parametrize("name", ["densephysnet", "forward", "inverse", "pushnet"])
def test_build_each_model_and_train_a_step(name):
    torch.manual_seed(0)
    model, cfg = build_model(name, {"name": name, **SMALL[name]})
    assert isinstance(model, MODELS[name].model_cls) and isinstance(cfg, MODELS[name].config_cls)
    assert cfg.channels == 4 and model.config == cfg
    loss, stats = model.training_loss(_batch())
    assert loss.ndim == 0 and torch.isfinite(loss) and "loss" in stats
    loss.backward()
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in model.parameters())
    td = _batch().exclude((keys.NEXT, keys.FLOW))  # what evaluation gives: no flow
    with torch.no_grad(), model.eval().set_recurrent_mode(True):
        out = model(td)
    assert out.get(keys.R_P).shape[:2] == (B, T)
    assert (keys.PRED_FLOW in out.keys()) is model.predicts_flow
    # a config instance is taken as it is; None gives the defaults
    assert build_model(name, cfg)[1] is cfg
    assert build_model(name, None)[1] == MODELS[name].config_cls()


def test_unknown_model_name_fails_listing_the_available_ones():
    with pytest.raises(ValueError, match=r"unknown model 'resnet'.*densephysnet.*pushnet"):
        build_model("resnet", {})


def test_unknown_and_bad_config_keys_fail_naming_them():
    with pytest.raises(ValueError, match=r"model\.chanels.*accepts.*channels"):
        build_model("inverse", {"chanels": 4})
    with pytest.raises(ValueError, match=r"model\.num_res_blocks"):  # a DensePhysNet key on a baseline
        build_model("pushnet", {"num_res_blocks": 4})
    with pytest.raises(ValueError, match=r"hidden.*-1"):
        build_model("pushnet", {"hidden": -1})
    with pytest.raises(ValueError, match=r"model\.name 'inverse'.*'pushnet'"):
        build_model("pushnet", {"name": "inverse"})


@dataclasses.dataclass(frozen=True)
class ToyConfig:
    width: int = 3


class ToyModel(TensorDictModuleBase):
    """Mean depth -> a [width] vector R_p per step; loss: predict the next frame's mean depth."""

    predicts_flow = False
    in_keys = [keys.DEPTH]
    out_keys = [keys.R_P]

    def __init__(self, config: ToyConfig):
        super().__init__()
        self.config = config
        self.lin = nn.Linear(1, config.width)
        self.head = nn.Linear(config.width, 1)

    @contextlib.contextmanager
    def set_recurrent_mode(self, mode: bool = True):
        yield self

    def forward(self, td):
        td.set(keys.R_P, self.lin(td.get(keys.DEPTH).mean((-1, -2, -3))[..., None]))
        return td

    def training_loss(self, td):
        pred = self.head(self(td).get(keys.R_P)).squeeze(-1)
        loss = (pred - td.get((keys.NEXT, keys.DEPTH)).mean((-1, -2, -3))).square().mean()
        return loss, {"loss": loss.detach()}


def test_register_a_model_of_ones_own():
    try:
        register_model("toy", ToyModel, ToyConfig)
        assert "toy" in available_models()
        model, cfg = build_model("toy", {"width": 5})
        assert cfg == ToyConfig(5) and isinstance(model, ToyModel)
        loss, _ = model.training_loss(_batch())
        loss.backward()
        assert model(_batch()).get(keys.R_P).shape == (B, T, 5)
        with pytest.raises(ValueError, match=r"model\.depth"):
            build_model("toy", {"depth": 1})
        with pytest.raises(ValueError, match="already registered"):
            register_model("toy", ToyModel, ToyConfig)
        register_model("toy", ToyModel, ToyConfig, replace=True)
    finally:
        MODELS.pop("toy", None)


def test_register_model_checks_the_contract():
    class NoLoss(nn.Module):
        predicts_flow = False

        def set_recurrent_mode(self, mode=True):
            return contextlib.nullcontext(self)

    with pytest.raises(TypeError, match="training_loss"):
        register_model("bad", NoLoss, ToyConfig)
    with pytest.raises(TypeError, match="dataclass"):
        register_model("bad", ToyModel, dict)
    assert "bad" not in MODELS
