"""Tests of the main job ``python -m densephys.train`` at ``scale=smoke`` (wandb disabled).

One true subprocess run of the whole command (collection included) is shared by the module
(``smoke_run``); the other tests reuse its datasets and run in-process through hydra's compose
API, or as subprocesses where the exit status matters.
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib.util
import math
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from densephys.training.folders import ConfigError, load_checkpoint, save_checkpoint
from densephys.training.pipeline import NonFiniteLossError, left_zero_flow_at, run

ROOT = Path(__file__).resolve().parents[1]
SMOKE = ["scale=smoke", "logger.mode=disabled", "train.progress=false"]


def _env() -> dict:
    env = dict(os.environ)
    env.setdefault("WANDB_SILENT", "true")
    env["HYDRA_FULL_ERROR"] = "0"
    return env


def _cli(args: list[str], cwd: Path, timeout: int = 240) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "densephys.train", *args], cwd=cwd, env=_env(),
                          capture_output=True, text=True, timeout=timeout)


def _compose(overrides: list[str]):
    from hydra import compose, initialize_config_module
    from hydra.core.global_hydra import GlobalHydra

    if GlobalHydra.instance().is_initialized():
        GlobalHydra.instance().clear()
    with initialize_config_module(config_module="densephys.conf", version_base="1.3"):
        return compose(config_name="config", overrides=overrides)


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory):
    """The whole command once, as a subprocess: collects the smoke datasets, trains, probes."""
    base = tmp_path_factory.mktemp("train")
    data_dir, run_dir = base / "data", base / "runs"
    proc = _cli([*SMOKE, f"data_dir={data_dir}", f"run_dir={run_dir}"], cwd=base)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return {"base": base, "data_dir": data_dir, "run_dir": run_dir,
            "folder": run_dir / "slide_collide-smoke" / "densephysnet-e1-s0", "proc": proc}


def _overrides(smoke_run, run_name: str, *extra: str) -> list[str]:
    return [*SMOKE, f"data_dir={smoke_run['data_dir']}", f"run_dir={smoke_run['run_dir']}",
            f"run_name={run_name}", *extra]


def test_smoke_run_leaves_checkpoint_metrics_report(smoke_run):
    folder = smoke_run["folder"]
    for name in ("checkpoint.pt", "metrics.json", "report.md", "history.json", "loss.png",
                 "flow_examples.png", "d_err.png", "d_err_per_step.png"):
        assert (folder / name).is_file(), name
    m = json.loads((folder / "metrics.json").read_text())
    assert m["epochs"] == 1 and m["global_step"] == 2  # 6 sequences, batch 4
    assert m["model"]["name"] == "densephysnet" and m["model"]["macs_per_frame"] > 0
    assert m["val"]["epe"] > 0 and m["val"]["zero_flow_epe"] > 0
    assert len(m["val"]["epe_per_step"]) == 3
    for rep in ("R_p", "R_v"):
        for prop in ("friction", "mass"):
            assert 0 <= m["probe"]["last_step"][rep][prop]["d_err"] <= 29
    assert len(m["probe"]["per_step"]["R_p"]["friction"]) == 3
    assert m["probe"]["random"] == pytest.approx(9.989, abs=1e-3)
    assert m["probe"]["middle"] == pytest.approx(7.5)
    for stage in ("collect", "load", "train", "probe"):
        assert stage in m["timings_s"]
    history = json.loads((folder / "history.json").read_text())
    assert [e["step"] for e in history["train"]] == [1, 2]  # log_every 1
    assert all(0 < e["flow_ratio"] < 10 for e in history["train"])
    assert m["zero_flow_plateau"] == {"ratio": 0.9, "left_at_step": left_zero_flow_at(history["train"])}
    report = (folder / "report.md").read_text()
    assert "D_err" in report and "zero flow" in report and "![loss](loss.png)" in report
    ckpt = load_checkpoint(folder / "checkpoint.pt")
    for key in ("model", "optimizer", "scheduler", "epoch", "global_step", "rng", "wandb_run_id"):
        assert key in ckpt
    assert ckpt["wandb_run_id"] == m["run_id"] and ckpt["model_name"] == "densephysnet"
    assert not list(folder.glob(".*tmp*")), "no temporary checkpoint left behind"


def test_resume_continues_the_curve(smoke_run):
    torch.set_num_threads(2)
    m1 = run(_compose(_overrides(smoke_run, "resume", "train.epochs=1")))
    folder = smoke_run["run_dir"] / "resume"
    c1 = load_checkpoint(folder / "checkpoint.pt")
    assert (c1["epoch"], c1["global_step"]) == (1, 2)
    m2 = run(_compose(_overrides(smoke_run, "resume", "train.epochs=2")))
    c2 = load_checkpoint(folder / "checkpoint.pt")
    assert (c2["epoch"], c2["global_step"]) == (2, 4)
    assert c2["wandb_run_id"] == c1["wandb_run_id"] == m1["run_id"] == m2["run_id"]
    assert m2["invocations"] == 2
    # epoch 1 is not redone: the curve holds each step once, continuing at step 3
    assert [h["step"] for h in c2["history"]["train"]] == [1, 2, 3, 4]
    assert [h["epoch"] for h in c2["history"]["val"]] == [1, 2]
    assert c2["history"]["train"][:2] == c1["history"]["train"]
    # and the resumed curve is the uninterrupted one
    run(_compose(_overrides(smoke_run, "straight", "train.epochs=2")))
    c3 = load_checkpoint(smoke_run["run_dir"] / "straight" / "checkpoint.pt")
    assert [h["loss"] for h in c3["history"]["train"]] == pytest.approx(
        [h["loss"] for h in c2["history"]["train"]], rel=1e-4)
    # a finished run rerun does no more training
    m4 = run(_compose(_overrides(smoke_run, "resume", "train.epochs=2")))
    assert m4["global_step"] == 4 and load_checkpoint(folder / "checkpoint.pt")["global_step"] == 4
    assert m4["config"]["train"]["epochs"] == 2 and m4["config"]["probe"]["C"] == 1.0
    # resuming with another training config is refused, naming the key; threads / bars may change
    with pytest.raises(ConfigError, match=r"train\.lr: 0\.001 there, 0\.01 asked"):
        run(_compose(_overrides(smoke_run, "resume", "train.epochs=3", "train.lr=0.01")))
    with pytest.raises(ConfigError, match=r"train\.batch_size"):
        run(_compose(_overrides(smoke_run, "resume", "train.epochs=3", "train.batch_size=2")))
    assert load_checkpoint(folder / "checkpoint.pt")["global_step"] == 4


def test_a_run_stopped_mid_epoch_resumes_where_it_stopped_and_equals_an_uninterrupted_one(smoke_run):
    torch.set_num_threads(1)
    over = ("train.epochs=2", "train.batch_size=2", "train.checkpoint_every=1")  # 3 steps per epoch
    with pytest.raises(NonFiniteLossError, match="global step 6"):  # a stop in epoch 2's last batch
        run(_compose(_overrides(smoke_run, "mid", *over, "train.debug_nan_at_step=6")))
    path = smoke_run["run_dir"] / "mid" / "checkpoint.pt"
    c = load_checkpoint(path)
    assert (c["epoch"], c["epoch_batches"], c["global_step"]) == (1, 2, 5)
    m = run(_compose(_overrides(smoke_run, "mid", *over)))
    assert m["global_step"] == 6 and m["invocations"] == 2
    resumed = load_checkpoint(path)
    assert (resumed["epoch"], resumed["epoch_batches"]) == (2, 0)
    run(_compose(_overrides(smoke_run, "mid-straight", *over)))
    straight = load_checkpoint(smoke_run["run_dir"] / "mid-straight" / "checkpoint.pt")
    assert [h["step"] for h in resumed["history"]["train"]] == [1, 2, 3, 4, 5, 6]
    assert [h["loss"] for h in resumed["history"]["train"]] == [h["loss"] for h in straight["history"]["train"]]
    for k, v in straight["model"].items():
        assert torch.equal(resumed["model"][k], v), k


def test_resume_accepts_a_checkpoint_older_than_a_model_field(smoke_run):
    """A checkpoint saved before a model field existed resumes (the field had its default then);
    one whose model config differs is refused, naming the field."""
    run(_compose(_overrides(smoke_run, "old-ckpt", "train.epochs=1")))
    path = smoke_run["run_dir"] / "old-ckpt" / "checkpoint.pt"
    ckpt = load_checkpoint(path)
    del ckpt["model_config"]["object_weight"]  # as saved before the field was added
    save_checkpoint(path, ckpt)
    m = run(_compose(_overrides(smoke_run, "old-ckpt", "train.epochs=2")))
    assert m["global_step"] == 4
    ckpt = load_checkpoint(path)
    ckpt["model_config"]["kernel_size"] = 3
    save_checkpoint(path, ckpt)
    with pytest.raises(ConfigError, match=r"kernel_size: 3 there, \d+ asked"):
        run(_compose(_overrides(smoke_run, "old-ckpt", "train.epochs=3")))


def test_streamed_data_trains_and_probes_exactly_as_in_ram(smoke_run):
    torch.set_num_threads(1)
    ram = run(_compose(_overrides(smoke_run, "in-ram", "train.epochs=2")))
    streamed = run(_compose(_overrides(smoke_run, "streamed", "train.epochs=2", "train.stream_data=true")))
    a = load_checkpoint(smoke_run["run_dir"] / "in-ram" / "checkpoint.pt")["history"]
    b = load_checkpoint(smoke_run["run_dir"] / "streamed" / "checkpoint.pt")["history"]
    assert [h["loss"] for h in a["train"]] == [h["loss"] for h in b["train"]]
    assert ram["val"]["epe"] == streamed["val"]["epe"]
    assert ram["probe"]["last_step"] == streamed["probe"]["last_step"]


def test_left_zero_flow_at_is_the_first_step_below_the_ratio():
    h = [{"step": 10, "flow_ratio": 1.2}, {"step": 20, "flow_ratio": 0.95}, {"step": 30, "flow_ratio": 0.89},
         {"step": 40, "flow_ratio": 0.5}]
    assert left_zero_flow_at(h) == 30
    assert left_zero_flow_at(h, ratio=0.6) == 40
    assert left_zero_flow_at(h, ratio=0.4) is None
    assert left_zero_flow_at([{"step": 10, "loss": 0.1}]) is None  # no flow MSE recorded


def test_config_differences_skip_non_semantic_and_unshared_keys():
    from densephys.training.folders import config_differences

    a = {"train": {"lr": 1e-3, "num_threads": 1, "epochs": 7}, "probe": {"pool": 4}, "run_dir": "/x", "old": 1}
    b = {"train": {"lr": 1e-3, "num_threads": 2, "epochs": 14}, "probe": {"pool": 2}, "run_dir": "y", "new": 2}
    assert config_differences(a, b) == [("probe.pool", 4, 2), ("train.epochs", 7, 14)]
    assert config_differences(a, b, ignore=("train.epochs", "probe")) == []


def test_nan_loss_stops_nonzero_and_keeps_checkpoint(smoke_run):
    torch.set_num_threads(2)
    run(_compose(_overrides(smoke_run, "nan", "train.epochs=1")))
    ckpt = smoke_run["run_dir"] / "nan" / "checkpoint.pt"
    before = hashlib.sha256(ckpt.read_bytes()).hexdigest()
    proc = _cli(_overrides(smoke_run, "nan", "train.epochs=2", "train.debug_nan_at_step=3"),
                cwd=smoke_run["base"])
    assert proc.returncode != 0
    err = proc.stderr
    assert "non-finite training loss" in err and "global step 3" in err, err[-2000:]
    assert "left untouched" in err
    assert hashlib.sha256(ckpt.read_bytes()).hexdigest() == before
    assert load_checkpoint(ckpt)["global_step"] == 2


def test_typo_override_fails_naming_the_key(smoke_run, tmp_path):
    proc = _cli([*SMOKE, f"data_dir={tmp_path}", f"run_dir={tmp_path}", "train.epochz=3"], cwd=tmp_path)
    assert proc.returncode != 0
    assert "epochz" in proc.stdout + proc.stderr
    assert not (tmp_path / "slide_collide-smoke").exists()
    # hydra's struct mode catches plain typos at composition ...
    from hydra.errors import ConfigCompositionException

    with pytest.raises(ConfigCompositionException, match="chanels"):
        _compose([*SMOKE, "model.chanels=4"])
    # ... and the dataclass check catches added keys, naming them
    for key, node in (("+model.chanels=4", "model.chanels"), ("+train.epochz=3", "train.epochz"),
                      ("+probe.pol=2", "probe.pol")):
        with pytest.raises(ConfigError, match=node.replace(".", r"\.")):
            run(_compose(_overrides(smoke_run, "typo", key)))
    with pytest.raises(ConfigError, match="train.device"):
        run(_compose(_overrides(smoke_run, "typo", "train.device=tpu")))


def test_overfits_a_batch_of_real_sequences(smoke_run):
    from densephys import keys
    from densephys.data.splits import dataset_path
    from densephys.data.sequences import load_sequences
    from densephys.models import DensePhysNet
    from densephys.config import model_config_from

    cfg = _compose(_overrides(smoke_run, "overfit"))
    data = load_sequences(dataset_path(cfg, "train"))
    torch.manual_seed(0)
    net = DensePhysNet(model_config_from(cfg.model))
    opt = torch.optim.Adam(net.parameters(), lr=3e-3, betas=(0.9, 0.95))
    idx = torch.arange(4)
    # the reference: predicting no motion (the zero-flow plateau every run starts on)
    zero_flow = float(torch.nn.functional.mse_loss(torch.zeros_like(data.flow[idx]), data.flow[idx]))
    losses = []
    for _ in range(60):
        with net.set_recurrent_mode(True):
            td = net(data.model_input(idx))
        loss = torch.nn.functional.mse_loss(td.get(keys.PRED_FLOW), data.flow[idx])
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    assert losses[-1] < 0.5 * zero_flow, (zero_flow, losses[::10])


def test_extract_representations_shapes(smoke_run):
    from densephys.data.splits import dataset_path
    from densephys.data.sequences import load_sequences
    from densephys.training.validation import extract_representations
    from densephys.models import DensePhysNet
    from densephys.config import model_config_from

    cfg = _compose(_overrides(smoke_run, "extract"))
    data = load_sequences(dataset_path(cfg, "test"))
    net = DensePhysNet(model_config_from(cfg.model))
    net.train()
    out = extract_representations(net, data, batch_size=3, pool=2, keep_predictions=2)
    assert net.training  # mode restored
    n, t = len(data), data.steps
    assert out["R_p"].shape == (n, t, 8 * 4) and out["R_v"].shape == (n, t, 8 * 4) and out["R_m"].shape == (n, t, 8 * 4)
    assert out["mass_bin"].shape == (n,) and (out["mass_bin"] >= 0).all()
    assert np.array_equal(out["mass_bin"], data.mass_bin[:, 0].numpy())  # slot 0's labels
    assert np.array_equal(out["friction_bin"], data.friction_bin[:, 0].numpy())
    assert out["material"].shape == (n,) and out["feature_kind"] == {"R_p": "bbox", "R_v": "bbox", "R_m": "bbox"}
    td = data.training_input(torch.arange(2))
    assert td.get(("next", "flow")).shape == (2, t, 2, *data.resolution)
    assert ("next", "flow") not in data.model_input(torch.arange(2)).keys(include_nested=True)
    assert data.next_depth.shape == data.depth.shape and data.next_segmentation.dtype == torch.uint8
    assert out["pred_flow"].shape == (2, t, 2, *data.resolution)
    # zero flow's EPE: the mean true flow magnitude over the object pixels of every sequence and step
    on_object = data.segmentation.reshape(n, t, *data.resolution) > 0
    speed = torch.linalg.vector_norm(data.flow.double(), dim=2)
    assert out["flow"]["zero_flow_epe"] == pytest.approx(float(speed[on_object].mean()), rel=1e-5)


@pytest.mark.parametrize("scale", ["smoke", "cpu", "cpu_long", "paper"])
def test_scales_compose_to_valid_configs(scale):
    from densephys.models import DensePhysNetConfig
    from densephys.config import model_config_from, probe_config_from, train_config_from

    cfg = _compose([f"scale={scale}"])
    mcfg = model_config_from(cfg.model)
    tcfg = train_config_from(cfg.train)
    probe_config_from(cfg.probe)
    res = int(cfg.env.task.resolution)
    assert mcfg.image_size == (res, res)
    assert tcfg.betas == (0.9, 0.95) and tcfg.lr == 1e-3 and tcfg.lr_decay == 0.9
    if scale in ("cpu", "smoke"):  # the cpu default's memory and inputs, which the smoke model shares
        assert (mcfg.memory, mcfg.observed_flow, mcfg.push_input) == ("evidence", True, True)
    if scale == "cpu":
        assert tcfg.batch_size == 8
    if scale == "cpu_long":  # scale=cpu's model and training at the paper's frames
        cpu = _compose(["scale=cpu"])
        assert cfg.model == cpu.model and cfg.probe == cpu.probe
        assert (tcfg.epochs, cfg.scale.train_sequences) == (40, 8000)
        assert dataclasses.replace(tcfg, epochs=7) == train_config_from(cpu.train)
    if scale == "paper":  # the paper's model and schedule
        paper = DensePhysNetConfig()
        assert (mcfg.num_res_blocks, mcfg.channels, mcfg.downsample, mcfg.norm) == (50, 32, 1, "batch")
        assert mcfg.encoder_kernels == paper.encoder_kernels and mcfg.action_hidden == paper.action_hidden
        assert (tcfg.epochs, tcfg.batch_size, res) == (40, 32, 160)


def test_group_norm_model_is_the_same_in_train_and_eval_mode():
    from densephys import keys
    from densephys.models import DensePhysNet, DensePhysNetConfig

    torch.manual_seed(0)
    net = DensePhysNet(DensePhysNetConfig(channels=8, num_res_blocks=2, action_hidden=(16,),
                                          predictor_channels=(8, 8), norm="group", norm_groups=4,
                                          image_size=(16, 16)))
    for m in net.modules():  # non-trivial affine parameters
        if isinstance(m, torch.nn.GroupNorm):
            m.weight.data.uniform_(0.5, 1.5)
    from tensordict import TensorDict

    td = TensorDict({keys.DEPTH: 0.7 - 0.05 * torch.rand(3, 2, 1, 16, 16),
                     keys.ACTION_VECTOR: torch.rand(3, 2, 27),
                     keys.IS_INIT: torch.zeros(3, 2, 1, dtype=torch.bool)}, [3, 2])
    with torch.no_grad(), net.set_recurrent_mode(True):
        a = net.train()(td.clone())[keys.PRED_FLOW]
        b = net.eval()(td.clone())[keys.PRED_FLOW]
        c = net.eval()(td[:1].clone())[keys.PRED_FLOW]  # per-sample: independent of the batch
    torch.testing.assert_close(a, b)
    torch.testing.assert_close(b[:1], c, atol=1e-5, rtol=1e-4)
    with pytest.raises(ValueError, match="norm_groups"):
        DensePhysNetConfig(channels=8, norm="group", norm_groups=3)


@pytest.mark.parametrize("scale", ["smoke", "cpu", "cpu_long", "paper"])
@pytest.mark.parametrize("model", ["forward", "inverse", "pushnet"])
def test_every_model_composes_at_every_scale(model, scale):
    from densephys.models import MODELS
    from densephys.config import model_config_from, model_name_from

    cfg = _compose([f"model={model}", f"scale={scale}"])
    assert model_name_from(cfg.model) == model
    assert isinstance(model_config_from(cfg.model), MODELS[model].config_cls)
    assert cfg.run_name == f"slide_collide-{scale}/{model}-e{cfg.train.epochs}-s0"


def test_cli_model_override_wins_over_the_scale_file():
    from densephys.config import model_config_from

    assert model_config_from(_compose(["scale=smoke"]).model).channels == 8  # model_scale/densephysnet_smoke
    for model in ("densephysnet", "inverse"):
        cfg = _compose([f"model={model}", "scale=smoke", "model.channels=4"])
        assert model_config_from(cfg.model).channels == 4


def test_main_job_trains_the_baselines(smoke_run):
    """model=forward|inverse|pushnet through the whole job (in-process, on the smoke datasets)."""
    torch.set_num_threads(2)
    for model in ("forward", "inverse", "pushnet"):
        run(_compose(_overrides(smoke_run, f"baseline-{model}", f"model={model}")))
        folder = smoke_run["run_dir"] / f"baseline-{model}"
        m = json.loads((folder / "metrics.json").read_text())
        assert m["model"]["name"] == model and m["epochs"] == 1
        for prop in ("friction", "mass"):
            assert 0 <= m["probe"]["last_step"]["R_p"][prop]["d_err"] <= 29
        assert len(m["probe"]["per_step"]["R_p"]["friction"]) == 3
        assert (folder / "report.md").is_file() and (folder / "d_err.png").is_file()
        assert load_checkpoint(folder / "checkpoint.pt")["model_name"] == model
        val = m["val_history"][-1]
        if model == "forward":  # predicts flow: validated by its EPE, with R_v and DensePhysNet's MACs
            assert m["model"]["predicts_flow"] and val["epe"] > 0 and m["val"]["epe"] > 0
            assert "R_v" in m["probe"]["last_step"] and m["model"]["macs_per_frame"] > 0
        else:  # no flow: validated by the loss; no R_v
            assert not m["model"]["predicts_flow"] and val["epe"] is None and val["loss"] > 0
            assert m["val"]["epe"] is None and m["val"]["loss"] > 0
            assert "R_v" not in m["probe"]["last_step"] and m["model"]["macs_per_frame"] is None
            assert not (folder / "flow_examples.png").exists()
            assert "val loss" in (folder / "report.md").read_text()
    assert m["probe"]["feature_dim"] == 16  # Push-Net's R_p: the hidden vector as it is
    # a run folder holds one model: another one there fails, naming both
    with pytest.raises(ConfigError, match=r"model 'pushnet'.*model.name='inverse'"):
        run(_compose(_overrides(smoke_run, "baseline-pushnet", "model=inverse")))


def test_a_run_folder_in_use_is_refused(smoke_run):
    import fcntl

    from densephys.training.folders import LOCK, RunInUseError

    folder = smoke_run["run_dir"] / "locked"
    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / LOCK, "a+") as held:  # another process's lock (flock is per open file)
        fcntl.flock(held, fcntl.LOCK_EX | fcntl.LOCK_NB)
        held.write("12345")
        held.flush()
        with pytest.raises(RunInUseError, match=r"in use by another process \(pid 12345\)"):
            run(_compose(_overrides(smoke_run, "locked", "train.epochs=1")))
        assert not (folder / "checkpoint.pt").exists()
    # released: the run goes ahead
    assert run(_compose(_overrides(smoke_run, "locked", "train.epochs=1")))["epochs"] == 1


def test_bf16_on_the_cpu_trains_or_is_refused_naming_the_field(smoke_run, monkeypatch):
    from densephys.training.pipeline import check_amp

    if torch.ops.mkldnn._is_mkldnn_bf16_supported():
        torch.set_num_threads(1)
        m = run(_compose(_overrides(smoke_run, "bf16", "train.epochs=1", "train.amp=bf16")))
        hist = load_checkpoint(smoke_run["run_dir"] / "bf16" / "checkpoint.pt")["history"]
        assert all(math.isfinite(h["loss"]) for h in hist["train"]) and math.isfinite(m["val"]["epe"])
    monkeypatch.setattr(torch.ops.mkldnn, "_is_mkldnn_bf16_supported", lambda: False)
    with pytest.raises(ConfigError, match=r"train\.amp=bf16: this CPU has no bfloat16"):
        check_amp("bf16", torch.device("cpu"))
    check_amp("off", torch.device("cpu"))  # float32 is always allowed


def test_probe_c_sweep_reproduces_the_runs_probe(smoke_run):
    """scripts/probe_c_sweep.py at the run's own C gives the run's D_err: the same protocol."""
    spec = importlib.util.spec_from_file_location("probe_c_sweep", ROOT / "scripts" / "probe_c_sweep.py")
    sweep = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(sweep)
    table = sweep.main([str(smoke_run["folder"]), "--C", "1.0", "0.01", "--threads", "1"])
    m = json.loads((smoke_run["folder"] / "metrics.json").read_text())
    for rep in ("R_p", "R_v"):
        for prop in ("friction", "mass"):
            assert table[(rep, prop)][1.0] == pytest.approx(m["probe"]["last_step"][rep][prop]["d_err"], abs=1e-3)  # lbfgs stops at max_iter: not bit-exact
    assert (smoke_run["folder"] / "probe_features.npz").is_file()
    assert sweep.main([str(smoke_run["folder"]), "--C", "1.0"]) == {k: {1.0: v[1.0]} for k, v in table.items()}
    # the cross-validated and the tree read-outs run on the cached features and leave the table alone
    assert sweep.main([str(smoke_run["folder"]), "--C", "1.0", "--cv", "2", "--trees"]) == {
        k: {1.0: v[1.0]} for k, v in table.items()}
    # and they read what is there: a feature that is the bin decodes to ~0, one of pure noise to ~random
    rng = np.random.default_rng(0)
    y = rng.integers(0, 30, 600)
    onehot = np.eye(30, dtype=np.float32)[y] * 5
    assert sweep.cross_validated_d_err(onehot, y, 10.0, 3, 2000) < 0.3
    assert sweep.cross_validated_d_err(rng.normal(size=(600, 8)).astype(np.float32), y, 1e-4, 3, 2000) > 9.0
    assert sweep.trees_bin_error(y[:, None].astype(np.float32), y, y[:, None].astype(np.float32), y) == 0.0
    # the steps-averaged D_err at the run's C is the run's own (the probe's steps_mean_d_err)
    table = sweep.main([str(smoke_run["folder"]), "--C", "1.0", "--steps-mean", "--by-kind"])
    for prop in ("friction", "mass"):
        assert table[("R_p", prop, "steps_mean")][1.0] == pytest.approx(
            m["probe"]["last_step"]["R_p"][prop]["steps_mean_d_err"], abs=1e-3)


def test_probe_c_sweep_motion_length_reads_how_far_the_object_moved(smoke_run):
    """--motion-length: the lengths are the centroid motions in pixels of the view, and a feature that
    is the length of the motion before its frame reads it back exactly, one of noise no better than its sd."""
    from omegaconf import OmegaConf
    from tensordict import TensorDict

    from densephys import keys
    from densephys.data.splits import dataset_path

    spec = importlib.util.spec_from_file_location("probe_c_sweep", ROOT / "scripts" / "probe_c_sweep.py")
    sweep = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(sweep)
    table = sweep.main([str(smoke_run["folder"]), "--C", "1.0", "--motion-length"])
    assert table[("R_v", "motion_length")]["mae"] >= 0 and ("R_p", "motion_length") in table
    cfg = OmegaConf.create(json.loads((smoke_run["folder"] / "metrics.json").read_text())["config"])
    lengths, types = sweep.motion_lengths(cfg, "test", 4)
    td = TensorDict.load_memmap(dataset_path(cfg, "test"))[:4]
    moved = (td.get(("next", keys.OBJECT_POSE))[:, :, 0, :2] - td.get(keys.OBJECT_POSE)[:, :, 0, :2]).norm(dim=-1)
    np.testing.assert_allclose(lengths, moved.numpy() * cfg.env.task.resolution / (2 * 0.195), rtol=1e-5)
    assert types.shape == lengths.shape
    n, t = 40, 5  # features at step s hold the length of interaction s-1 (and noise)
    rng = np.random.default_rng(0)
    train_len, test_len = rng.uniform(1, 20, (n, t)), rng.uniform(1, 20, (n, t))
    sweep.motion_lengths = lambda c, split, k: ((train_len if split == "train" else test_len)[:k],
                                                np.zeros((k, t), dtype=np.int64))
    feats = {split: np.concatenate([np.zeros((n, 1, 2)), np.stack([l[:, :-1], rng.normal(size=(n, t - 1))], -1)], 1)
             for split, l in (("train", train_len), ("test", test_len))}
    got = sweep.motion_length_table(cfg, {"R_p": feats["train"]}, {"R_p": feats["test"]})[("R_p", "motion_length")]
    assert got["mae"] < 0.05 and got["slide"] == got["mae"] and math.isnan(got["collide"])  # no collision here
    noise = {split: rng.normal(size=(n, t, 3)) for split in ("train", "test")}
    assert sweep.motion_length_table(cfg, {"R_p": noise["train"]}, {"R_p": noise["test"]})[("R_p", "motion_length")]["mae"] > 3.0


def test_probe_c_sweep_reads_the_memory_mean_of_the_last_step(smoke_run):
    """--memory-mean reads A_T as the model keeps it: the features equal those of the running
    mean computed step by step (step mode, the state carried by hand) at the last step."""
    from omegaconf import OmegaConf

    from densephys import keys
    from densephys.data.sequences import load_sequences
    from densephys.data.splits import dataset_path
    from densephys.analysis.probes import bbox_features
    from densephys.training.folders import load_trained_model

    spec = importlib.util.spec_from_file_location("probe_c_sweep", ROOT / "scripts" / "probe_c_sweep.py")
    sweep = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(sweep)
    torch.set_num_threads(2)
    run(_compose(_overrides(smoke_run, "warp-mean", "model.memory=warp_mean", "model.push_input=false",
                            "model.evidence_by_kind=false")))
    folder = smoke_run["run_dir"] / "warp-mean"  # the previous default's memory, which --memory-mean reads
    cfg = OmegaConf.create(json.loads((folder / "metrics.json").read_text())["config"])
    model = load_trained_model(folder)
    assert model.config.memory == "warp_mean"
    data = load_sequences(dataset_path(cfg, "test"), 3)
    got = sweep.memory_mean_features(model, data, pool=int(cfg.probe.pool), batch_size=2)["A_T"]
    td = data.model_input(slice(0, 3))
    state = None
    with torch.no_grad():
        for t in range(data.steps):
            out = model.step(td[keys.DEPTH][:, t], td[keys.ACTION_VECTOR][:, t], state, is_init=td[keys.IS_INIT][:, t],
                             observed_flow=td[keys.FLOW][:, t])
            if t == data.steps - 1:
                mean, _ = model.running_mean(state[:, : model.memory_channels], out.r_p)
            state = out.next_state
    expected = bbox_features(mean, data.segmentation[:3, -1], slot=0, pool=int(cfg.probe.pool), on_empty="full")
    np.testing.assert_allclose(got, expected, rtol=1e-4, atol=1e-5)
    # warped by the true flow: where nothing moves, the mean of R_p over the steps
    data.flow.zero_()
    got = sweep.memory_mean_features(model, data, pool=int(cfg.probe.pool), batch_size=2)["A_T_true_flow"]
    with torch.no_grad(), model.set_recurrent_mode(True):
        r_p = model(data.model_input(slice(0, 3)))[keys.R_P].float()
    expected = bbox_features(r_p.mean(1), data.segmentation[:3, -1], slot=0, pool=int(cfg.probe.pool), on_empty="full")
    np.testing.assert_allclose(got, expected, rtol=1e-4, atol=1e-5)
    table = sweep.main([str(folder), "--C", "1.0", "--memory-mean", "--threads", "1"])
    assert (folder / "memory_mean_features.npz").is_file()
    for name in ("A_T", "[R_p, A_T]", "A_T, warped by the true flow"):
        for prop in ("friction", "mass"):
            assert 0.0 <= table[(name, prop)][1.0] <= 29.0


def test_probe_by_kind_finds_the_interaction_that_carries_the_property():
    """R_p holds the bin after collisions and noise after slides: the read-out after collisions is
    near 0, after slides near predict-the-middle's."""
    spec = importlib.util.spec_from_file_location("probe_c_sweep", ROOT / "scripts" / "probe_c_sweep.py")
    sweep = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(sweep)
    rng = np.random.default_rng(0)

    def split(n, steps=9):  # 8 interactions: nearly every sequence has a collision
        types = rng.integers(0, 2, (n, steps))  # 0 slide, 1 collide
        bins = {p: rng.integers(0, 30, n) for p in ("friction", "mass")}
        rp = rng.normal(size=(n, steps, 2)).astype(np.float32) * 10
        for t in range(1, steps):
            hit = types[:, t - 1] == 1
            rp[hit, t, 0], rp[hit, t, 1] = bins["friction"][hit], bins["mass"][hit]
        return {"R_p": rp, "friction_bin": bins["friction"], "mass_bin": bins["mass"]}, types

    (tr, ttr), (te, tte) = split(800), split(300)
    out = sweep.by_kind(tr, te, {"train": ttr, "test": tte})
    for prop in ("friction", "mass"):
        assert out[prop]["mean_after"]["collide"] < 1.0, out[prop]
        assert out[prop]["mean_after"]["slide"] > 6.0, out[prop]
        assert np.nanmax(out[prop]["after"]["collide"]) < np.nanmin(out[prop]["after"]["slide"]), out[prop]


def test_the_last_per_epoch_probe_equals_the_final_probe(smoke_run):
    """probe.curve: every epoch's validation entry holds a probe record; with the final probe's
    fit and score sets (all train sequences, all test sequences) the last one is the final probe."""
    torch.set_num_threads(2)
    metrics = run(_compose(_overrides(smoke_run, "curve", "train.epochs=2", "probe.curve=true",
                                      "probe.curve_train_sequences=null", "probe.per_step_reps=[R_p,R_m]")))
    folder = smoke_run["run_dir"] / "curve"
    history = json.loads((folder / "history.json").read_text())
    assert [h["epoch"] for h in history["val"]] == [1, 2]
    assert all("probe" in h for h in history["val"]) and metrics["val_history"] == history["val"]
    assert history["val"][1]["train_seconds"] > history["val"][0]["train_seconds"] > 0
    last, final = history["val"][-1]["probe"], metrics["probe"]
    for rep in ("R_p", "R_m"):
        for prop in ("friction", "mass"):
            got, ref = last[rep][prop], final["last_step"][rep][prop]
            assert got["d_err"] == ref["d_err"]
            assert got["ridge"] == ref["ridge_abs_bin_error"]
            assert got["steps_mean_d_err"] == ref["steps_mean_d_err"]
            assert got["steps_mean_ridge"] == ref["ridge_steps_mean_abs_bin_error"]
            assert got["per_step_d_err"] == final["per_step"][rep][prop]
            assert got["per_step_ridge"] == final["per_step_ridge"][rep][prop]
    assert last["middle"]["friction"] == final["last_step"]["R_p"]["friction"]["middle"]
    assert (folder / "learning_curve.png").is_file()
    assert "Learning curve of the representation" in (folder / "report.md").read_text()


@pytest.mark.parametrize("reps", ["[]", "[R_x]"])
def test_a_bad_curve_representation_is_refused_naming_the_field(reps):
    from densephys.config import probe_config_from

    with pytest.raises(ConfigError, match="probe.curve_reps"):
        probe_config_from(_compose([*SMOKE, f"probe.curve_reps={reps}"]).probe)


def test_a_diverging_run_stops_at_the_guard_naming_the_step(smoke_run):
    """train.lr=1e9: the weights blow up; the first non-finite loss or gradient stops the run with
    the guard's error (not an index error in the warp), naming the step and the checkpoint's state."""
    proc = _cli(_overrides(smoke_run, "diverge", "train.epochs=3", "train.lr=1e9"), cwd=smoke_run["base"])
    assert proc.returncode == 1, proc.stderr[-2000:]
    assert "ERROR: non-finite" in proc.stderr and "at global step" in proc.stderr, proc.stderr[-2000:]
    assert "Traceback" not in proc.stderr and "out of bounds" not in proc.stderr
    ckpt = smoke_run["run_dir"] / "diverge" / "checkpoint.pt"
    assert ("left untouched" in proc.stderr) == ckpt.exists()
    assert ckpt.exists() or "does not exist (no epoch finished)" in proc.stderr


def test_forward_splat_of_a_non_finite_flow_keeps_indices_valid():
    from densephys.models.densephysnet import forward_splat

    feats = torch.ones(1, 3, 8, 8)
    flow = torch.zeros(1, 2, 8, 8)
    flow[0, 0, 0, 0], flow[0, 1, 1, 1], flow[0, 0, 2, 2] = float("nan"), float("inf"), 1e30
    out = forward_splat(feats, flow)  # no index error
    assert out.shape == feats.shape and torch.isfinite(out).all()
    assert out[0, 0, 0, 0] == 1.0  # the NaN pixel stays where it is


def test_a_damaged_checkpoint_is_refused_naming_the_file_and_the_previous_one(smoke_run):
    from densephys.training.folders import CheckpointError, previous_checkpoint

    torch.set_num_threads(2)
    run(_compose(_overrides(smoke_run, "damaged", "train.epochs=2")))
    ckpt = smoke_run["run_dir"] / "damaged" / "checkpoint.pt"
    prev = previous_checkpoint(ckpt)
    assert prev.is_file() and load_checkpoint(prev)["epoch"] < load_checkpoint(ckpt)["epoch"] == 2
    ckpt.write_bytes(ckpt.read_bytes()[:1000])  # truncated
    with pytest.raises(CheckpointError, match="checkpoint.pt") as e:
        load_checkpoint(ckpt)
    assert str(prev) in str(e.value)
    proc = _cli(_overrides(smoke_run, "damaged", "train.epochs=3"), cwd=smoke_run["base"])
    assert proc.returncode == 1 and "cannot read checkpoint" in proc.stderr and str(prev) in proc.stderr
    assert "Traceback" not in proc.stderr


def test_what_if_supervision_trains_and_k0_is_the_papers_loss(smoke_run):
    """A dataset collected with what-if actions holds the same executed sequences as one without
    (every what-if is restored): with ``train.what_if=0`` it trains exactly as the plain data; with
    the default (all stored) the loss adds the K what-ifs; asking for more than stored is refused."""
    from densephys.data.collect import DatasetMismatchError

    torch.set_num_threads(1)
    wi_data = smoke_run["base"] / "wi-data"
    wi = [f"data_dir={wi_data}", "env.task.what_if_actions=2"]
    plain = run(_compose(_overrides(smoke_run, "wi-plain")))
    off = run(_compose(_overrides(smoke_run, "wi-off", *wi, "train.what_if=0")))
    on = run(_compose(_overrides(smoke_run, "wi-on", *wi)))
    hist = {n: load_checkpoint(smoke_run["run_dir"] / n / "checkpoint.pt")["history"]["train"]
            for n in ("wi-plain", "wi-off", "wi-on")}
    assert [h["loss"] for h in hist["wi-off"]] == [h["loss"] for h in hist["wi-plain"]]
    assert off["val"]["epe"] == plain["val"]["epe"]
    assert hist["wi-on"][0]["loss"] > 2 * hist["wi-plain"][0]["loss"]  # 1 + 2 flows' losses at the same start
    assert math.isfinite(on["val"]["epe"])
    with pytest.raises(DatasetMismatchError, match=r"train.what_if=3: .* holds 2 what-if action"):
        run(_compose(_overrides(smoke_run, "wi-three", *wi, "train.what_if=3")))
    assert not (smoke_run["run_dir"] / "wi-three" / "checkpoint.pt").exists()
    with pytest.raises(DatasetMismatchError, match=r"task.what_if_actions: 2 -> 0"):
        run(_compose(_overrides(smoke_run, "wi-mismatch", f"data_dir={wi_data}")))


def test_a_run_scored_on_its_own_datasets_gives_its_own_probe(smoke_run, tmp_path):
    """``sim2real score=``: the same model, data and probe config give the run's own numbers."""
    from densephys.sim2real import main as sim2real

    torch.set_num_threads(1)
    data = smoke_run["data_dir"] / "slide_collide-smoke"
    run(_compose(_overrides(smoke_run, "scored", "train.num_threads=1")))
    folder = smoke_run["run_dir"] / "scored"
    out = tmp_path / "score"
    assert sim2real([f"score={folder}", f"train={data / 'train'}", f"test={data / 'test'}", f"results={out}"]) == 0
    got = json.loads(out.with_suffix(".json").read_text())
    own = json.loads((folder / "metrics.json").read_text())
    assert got["val"]["epe"] == pytest.approx(own["val"]["epe"], rel=1e-6)
    for prop in ("friction", "mass"):
        assert got["probe"]["last_step"]["R_p"][prop]["d_err"] == pytest.approx(
            own["probe"]["last_step"]["R_p"][prop]["d_err"], rel=1e-6)
    assert sim2real([f"score={folder}", f"train={data / 'train'}"]) == 2  # test= missing


def test_the_supervised_upper_bound_trains_on_labels_only_when_asked(smoke_run):
    """``model.property_head_weight > 0`` is the one run that reads labels: the batches carry them,
    the loss adds the cross-entropy; the default never gets them."""
    from densephys.data.sequences import load_sequences
    from densephys.data.splits import dataset_path

    torch.set_num_threads(1)
    cfg = _compose(_overrides(smoke_run, "supervised", "model.property_head_weight=1.0"))
    data = load_sequences(dataset_path(cfg, "train"))
    td = data.training_input(torch.arange(2), labels=True)
    assert td.get(("physics", "friction_bin")).shape == (2, data.steps, data.friction_bin.shape[1])
    assert torch.equal(td.get(("physics", "mass_bin"))[:, -1], data.mass_bin[:2])
    assert "physics" not in data.training_input(torch.arange(2)).keys()
    sup = run(cfg)
    hist = load_checkpoint(smoke_run["run_dir"] / "supervised" / "checkpoint.pt")["history"]["train"]
    assert math.isfinite(sup["val"]["epe"]) and hist
    # the two 30-way cross-entropies are in the loss: ~2 ln 30 = 6.8 at the start, against a flow MSE
    # of about zero flow's (~1 at smoke scale)
    assert hist[0]["loss"] > 0.8 * 2 * math.log(30)
    # the history keeps the cross-entropy itself beside the total (log_every 1: one step's)
    assert all(e["property_ce"] == pytest.approx(2 * math.log(30), abs=1.0) for e in hist)
    assert all(e["loss"] > e["property_ce"] for e in hist)


def test_the_per_epoch_probe_changes_nothing_the_run_trains(smoke_run):
    """probe.curve only reads the model after each epoch: the same run with and without it ends
    with the same weights and loss history, so its keys are not semantic (a run is resumed or reused
    whatever they are)."""
    from densephys.training.folders import config_differences

    torch.set_num_threads(1)
    over = ("train.epochs=2", "train.batch_size=2")
    run(_compose(_overrides(smoke_run, "curve-on", *over, "probe.curve=true", "probe.curve_train_sequences=2")))
    run(_compose(_overrides(smoke_run, "curve-off", *over, "probe.curve=false")))
    on, off = (load_checkpoint(smoke_run["run_dir"] / name / "checkpoint.pt") for name in ("curve-on", "curve-off"))
    assert [h["loss"] for h in on["history"]["train"]] == [h["loss"] for h in off["history"]["train"]]
    for k, v in off["model"].items():
        assert torch.equal(on["model"][k], v), k
    assert "probe" in on["history"]["val"][-1] and "probe" not in off["history"]["val"][-1]
    assert config_differences(on["config"], off["config"]) == []


def test_diagnose_runs_on_the_smoke_run_with_the_accumulation_lines(smoke_run, capsys):
    """The diagnose app end to end on a trained run (the smoke default's evidence memory), with the
    accumulation lines, which re-run the memory exactly."""
    from densephys.diagnose import main as diagnose

    folder = smoke_run["folder"]
    assert diagnose([f"run={folder}", "sequences=2", "fit_sequences=2", "threads=1", "accumulation=true"]) == 0
    out = capsys.readouterr().out
    assert "re-run on its own evidence" in out and "observed_pooled" in out
    res = json.loads((folder / "diagnostics.json").read_text())
    assert res["accumulation"]["reproduced"] < 1e-4
    assert len(res["accumulation"]["friction"]["model"]) == 3
