"""The importer: a simulated sequence exported and imported back, and bad folders refused."""

import json
import shutil

import numpy as np
import pytest
import torch

from densephys import keys
from densephys.data import collect, load_dataset
from densephys.data.depth_noise import NOISE_MODELS, DepthNoise
from densephys.data.export import export_folder
from densephys.data.importer import FolderError, import_folder
from densephys.envs import TaskConfig

from ..conftest import SMALL

CFG = TaskConfig(**dict(SMALL, resolution=64))
N, T = 3, 3


@pytest.fixture(scope="module")
def simulated(tmp_path_factory, env):  # `env` keeps a scene alive (no shader recompiles)
    path = tmp_path_factory.mktemp("sim") / "ds"
    collect(path, CFG, steps=T, num_sequences=N, seed=3, workers=1, progress=False, chunk_size=2)
    return path


@pytest.fixture(scope="module")
def exported(simulated, tmp_path_factory):
    return export_folder(simulated, tmp_path_factory.mktemp("exp") / "npy", fmt="npy")


@pytest.fixture(scope="module")
def imported(exported, tmp_path_factory):
    return import_folder(exported, tmp_path_factory.mktemp("imp") / "ds")


def _epe(a, b, seg):
    m = seg > 0
    return float((a.float() - b.float()).norm(dim=2)[m].mean())


def test_round_trip_gives_the_same_layout_depth_actions_and_silhouettes(simulated, imported):
    sim, imp = load_dataset(simulated), load_dataset(imported, verify=True)  # checksums written and whole
    assert set(sim.keys(True, True)) == set(imp.keys(True, True))
    for k in sim.keys(True, True):
        assert sim[k].shape == imp[k].shape and sim[k].dtype == imp[k].dtype, k
    assert torch.equal(sim[keys.DEPTH], imp[keys.DEPTH]) and torch.equal(sim[keys.NEXT_DEPTH], imp[keys.NEXT_DEPTH])
    for f in ("type", "object", "direction", "speed", "side"):
        assert torch.equal(sim[keys.ACTION, f], imp[keys.ACTION, f]), f
    assert (sim[keys.SEGMENTATION] == imp[keys.SEGMENTATION]).float().mean() > 0.995
    assert torch.equal(sim[keys.PHYSICS, keys.MASS_BIN], imp[keys.PHYSICS, keys.MASS_BIN])
    torch.testing.assert_close(sim[keys.ACTION_VECTOR], imp[keys.ACTION_VECTOR], atol=0.05, rtol=0)


def test_round_trip_flow_is_within_the_target_and_observed_one_step_later(simulated, imported):
    sim, imp = load_dataset(simulated), load_dataset(imported)
    epe = _epe(imp[keys.NEXT_FLOW], sim[keys.NEXT_FLOW], sim[keys.SEGMENTATION])
    zero = float(sim[keys.NEXT_FLOW].float().norm(dim=2)[sim[keys.SEGMENTATION] > 0].mean())
    assert epe <= 1.0 < zero
    torch.testing.assert_close(imp[keys.FLOW][:, 1:], imp[keys.NEXT_FLOW][:, :-1])  # the observed-flow input
    assert imp[keys.FLOW][:, 0].abs().max() == 0


def test_millimetre_png_round_trip_within_quantisation(simulated, tmp_path):
    folder = export_folder(simulated, tmp_path / "png", fmt="png")
    sim, imp = load_dataset(simulated), load_dataset(import_folder(folder, tmp_path / "ds"))
    err = (sim[keys.DEPTH].float() - imp[keys.DEPTH].float()).abs().max()
    assert err <= 0.0005 + 0.0005  # half a millimetre, plus float16's half step at 0.7 m


def test_noisy_export_is_imported_within_the_noisy_target(simulated, tmp_path):
    folder = export_folder(simulated, tmp_path / "noisy", noise=NOISE_MODELS["kinect"], fmt="png")
    sim, imp = load_dataset(simulated), load_dataset(import_folder(folder, tmp_path / "ds"))
    assert not torch.equal(sim[keys.DEPTH], imp[keys.DEPTH])
    assert _epe(imp[keys.NEXT_FLOW], sim[keys.NEXT_FLOW], sim[keys.SEGMENTATION]) <= 1.5


def test_noise_model_matches_its_stated_parameters():
    noise = DepthNoise(quantum=0.0, edge_dropout=0.0)
    d = np.full((200, 200), 0.7, dtype=np.float32)
    out = noise.apply(d, np.random.default_rng(0))
    assert abs(out.std() - (0.0012 + 0.0019 * 0.3 ** 2)) < 5e-5
    q = DepthNoise(sigma_0=0.0, sigma_2=0.0, edge_dropout=0.0).apply(d + 0.0004, np.random.default_rng(0))
    assert np.allclose(q, 0.7, atol=1e-6)  # 1 mm steps
    step = np.where(np.arange(200)[None] < 100, 0.65, 0.7).repeat(200, 0).astype(np.float32)
    dropped = DepthNoise(sigma_0=0, sigma_2=0, quantum=0, edge_dropout=1.0).apply(step, np.random.default_rng(0))
    assert (dropped == 0).sum() == 2 * 200 and (dropped[:, 99:101] == 0).all()  # both sides of the edge


def _copy(exported, tmp_path):
    bad = tmp_path / "bad"
    shutil.copytree(exported, bad)
    return bad, sorted(bad.glob("seq_*"))[0]


def _refused(folder, tmp_path, *words):
    out = tmp_path / "out"
    with pytest.raises(FolderError) as e:
        import_folder(folder, out)
    for w in words:
        assert w in str(e.value), (w, str(e.value))
    assert not out.exists() and not list(tmp_path.glob(".out*"))  # nothing written
    return str(e.value)


def test_a_missing_frame_is_refused(exported, tmp_path):
    bad, seq = _copy(exported, tmp_path)
    (seq / "depth_001.npy").unlink()
    _refused(bad, tmp_path, "depth_001.npy", "missing")


def test_an_action_file_of_the_wrong_length_is_refused(exported, tmp_path):
    bad, seq = _copy(exported, tmp_path)
    acts = json.loads((seq / "actions.json").read_text())
    (seq / "actions.json").write_text(json.dumps(acts[:-1]))
    _refused(bad, tmp_path, "actions.json", f"{T - 1} actions", f"expected {T}")


def test_an_unknown_action_type_is_refused(exported, tmp_path):
    bad, seq = _copy(exported, tmp_path)
    acts = json.loads((seq / "actions.json").read_text())
    acts[1]["type"] = "poke"
    (seq / "actions.json").write_text(json.dumps(acts))
    _refused(bad, tmp_path, "actions.json", "action 1", "'type'", "poke", "slide")


def test_a_csv_action_file_is_read_and_its_fields_checked(exported, tmp_path):
    bad, seq = _copy(exported, tmp_path)
    acts = json.loads((seq / "actions.json").read_text())
    (seq / "actions.json").unlink()
    rows = ["type,object,direction,speed,side"] + [f"{a['type']},{a['object']},{a['direction']},{a['speed']},{a['side']}"
                                                   for a in acts]
    rows[1] = rows[1].split(",")[0] + ",0,16,0,0"
    (seq / "actions.csv").write_text("\n".join(rows) + "\n")
    _refused(bad, tmp_path, "actions.csv", "action 0", "'direction'", "0..15")


def test_frames_of_different_sizes_are_refused(exported, tmp_path):
    bad, seq = _copy(exported, tmp_path)
    np.save(seq / "depth_002.npy", np.full((48, 64), 0.7, np.float32))
    _refused(bad, tmp_path, "depth_002.npy", "64x48", "expected 64x64")


@pytest.mark.parametrize("scale, words", [(0.0, ("all zeros",)), (1000.0, ("over 10 m", "metres"))])
def test_depth_in_the_wrong_unit_is_refused(exported, tmp_path, scale, words):
    bad, seq = _copy(exported, tmp_path)
    np.save(seq / "depth_000.npy", np.load(seq / "depth_000.npy") * scale)
    _refused(bad, tmp_path, "depth_000.npy", *words)


def test_labels_are_optional_and_unknown_properties_allowed(exported, tmp_path):
    bad, seq = _copy(exported, tmp_path)
    for s in bad.glob("seq_*"):
        (s / "labels.json").unlink()
        (s / "objects.json").unlink()
    (bad / "camera.json").unlink()
    (bad / "source.json").unlink()
    td = load_dataset(import_folder(bad, tmp_path / "ds"))
    assert (td[keys.PHYSICS, keys.MASS_BIN] == -1).all() and td[keys.PHYSICS, keys.MASS].isnan().all()
    assert td[keys.PHYSICS, keys.PRESENT][:, :, 0].all()


def test_material_mass_and_friction_labels_survive_the_round_trip(env, tmp_path):
    """The materials experiment scores estimated-flow runs on the imported datasets' labels."""
    from densephys.data.sequences import load_sequences

    task = TaskConfig(**dict(SMALL, interactions=("slide", "collide"), property_sampler="materials", num_objects=1))
    sim = collect(tmp_path / "sim", task, steps=1, num_sequences=3, seed=5, workers=1, progress=False)
    imp = import_folder(export_folder(sim, tmp_path / "folder"), tmp_path / "imp")
    a, b = load_dataset(sim)[keys.PHYSICS], load_dataset(imp)[keys.PHYSICS]
    present = a[keys.PRESENT]
    assert torch.equal(present, b[keys.PRESENT]) and present[..., 0].all()
    assert (a[keys.MATERIAL][present] >= 0).all()  # the materials sampler labels every object
    for k in (keys.MATERIAL, keys.MASS_BIN, keys.FRICTION_BIN, keys.SHAPE_ID):
        assert torch.equal(a[k], b[k]), k  # absent slots: -1 on both sides
    for k in (keys.MASS, keys.FRICTION):
        assert torch.equal(a[k][present], b[k][present]), k
        assert b[k][~present].isnan().all(), k  # unknown in the import's convention (the simulator's 0)
    assert torch.equal(load_sequences(sim, 3).material, load_sequences(imp, 3).material)


def test_the_flow_is_estimated_on_the_slots_grown_into_the_holes_beside_them():
    from densephys.data.importer import grow_into_holes

    slots = np.zeros((1, 8, 8), np.int32)
    slots[0, 2:5, 2:5] = 1
    holes = np.zeros((1, 8, 8), bool)
    holes[0, 5, 3] = True  # beside the object: grown into
    holes[0, 7, 7] = True  # far from it: stays background
    holes[0, 3, 3] = True  # inside (already the object's): unchanged
    grown = grow_into_holes(slots, holes)
    expected = slots.copy()
    expected[0, 5, 3] = 1
    assert np.array_equal(grown, expected) and grown.dtype == slots.dtype
