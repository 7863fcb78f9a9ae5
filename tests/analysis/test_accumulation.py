"""densephys.analysis.accumulation: the evidence memory's update re-run on its own evidence."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from densephys.analysis.accumulation import ACCUMULATION_LINES, _features, evidence_accumulation
from densephys.models import DensePhysNet
from tests.analysis.test_diagnostics import CFG, T, _moving_square, _sequences, _still_uniform_net


def _evidence_net(**changes) -> DensePhysNet:
    torch.manual_seed(0)
    return DensePhysNet(dataclasses.replace(CFG, memory="evidence", push_input=True, **changes)).eval()


@pytest.mark.parametrize("changes", [{}, {"evidence_by_kind": True}, {"flow_head": "subpixel"}])
def test_the_model_line_re_runs_the_memory_exactly(changes):
    """Recorded evidence, confidences and predicted motion, put through the update again, give the
    model's own R_p at every step (the line every other is compared with is the model's)."""
    _, worst = _features(_evidence_net(**changes), _moving_square(), batch_size=2)
    assert worst < 1e-5


def test_observed_motion_is_the_model_line_when_the_model_moves_by_it():
    net = _evidence_net(memory_motion="observed")
    feats, worst = _features(net, _moving_square(), batch_size=2)
    assert worst < 1e-5
    assert feats["observed"] == pytest.approx(feats["model"], abs=1e-5)
    # one step in: the memory is that step's evidence, whatever the line
    for line in ACCUMULATION_LINES:
        assert feats[line][:, 0] == pytest.approx(feats["model"][:, 0], abs=1e-5)


def test_uniform_weights_change_nothing_for_a_memory_that_weighs_steps_alike():
    net = _still_uniform_net(memory_motion="observed")
    feats, _ = _features(net, _moving_square(), batch_size=2)
    assert feats["observed_uniform"] == pytest.approx(feats["model"], abs=1e-5)
    assert feats["uniform"] == pytest.approx(feats["model"], abs=1e-5)


def test_evidence_accumulation_reports_every_line_per_step_and_refuses_other_memories():
    out = evidence_accumulation(_evidence_net(), _sequences(0), _sequences(1), batch_size=2)
    assert out["lines"] == list(ACCUMULATION_LINES) and out["reproduced"] < 1e-5
    for prop in ("friction", "mass"):
        assert set(out[prop]) == set(ACCUMULATION_LINES)
        assert all(len(v) == T for v in out[prop].values())
    with pytest.raises(ValueError, match="memory=.evidence.*warp_mean"):
        evidence_accumulation(DensePhysNet(CFG).eval(), _sequences(0), _sequences(1))


def test_kept_evidence_writes_the_line_as_r_p_beside_the_models_own():
    from densephys import keys
    from densephys.analysis.accumulation import KeptEvidence

    data = _moving_square()
    net = _evidence_net(memory_motion="observed")
    td = KeptEvidence(net, "observed")(data.model_input(torch.arange(len(data))))
    assert td[keys.R_P].shape == td[keys.R_V].shape and td[keys.R_P].shape[1] == T
    assert torch.allclose(td[keys.R_P], td[keys.R_V], atol=1e-5)  # the model moves by what was seen already
    other = KeptEvidence(_evidence_net(), "observed_uniform")(data.model_input(torch.arange(len(data))))
    assert not torch.allclose(other[keys.R_P], other[keys.R_V], atol=1e-3)
    assert other[keys.PRED_FLOW].shape == (len(data), T, 2, *data.resolution)
    with pytest.raises(ValueError, match="line must be one of"):
        KeptEvidence(net, "evidence")


def test_diagnose_says_why_it_cannot_re_run_a_memory_that_is_not_the_evidence_one():
    from densephys.diagnose import _cannot_accumulate

    assert "memory='warp_mean'" in _cannot_accumulate(DensePhysNet(CFG).eval())
    assert _cannot_accumulate(_evidence_net()) is None
