"""The README is a user's guide whose examples work: its "Extending" examples (fenced as
```python readme-test / ```yaml readme-test path=...) run here, its environment examples
(```python readme-env, slow: they build camera envs) too, every relative link of README.md and
docs/*.md points to a file (and heading) that exists, and the README stays short."""

from __future__ import annotations

import re
import shutil
import sys
import types
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
MAX_README_LINES = 220

_FENCE = re.compile(r"^```(\w+)([^\n]*)\n(.*?)^```$", re.S | re.M)


def blocks(tag: str) -> list[tuple[str, dict, str]]:
    """``(language, {key: value} of the info string, code)`` of every README block tagged ``tag``."""
    out = []
    for lang, info, code in _FENCE.findall(README.read_text()):
        words = info.split()
        if tag in words:
            opts = dict(w.split("=", 1) for w in words if "=" in w)
            out.append((lang, opts, code))
    return out


# ---- the "Extending" examples ------------------------------------------------------------------

@pytest.fixture
def conf_copy(tmp_path, monkeypatch):
    """A copy of conf/ with the README's yaml files written into it; the env configs are read from
    the copy (``env_config_dir``), so the repository's conf/ is never written."""
    import densephys.conf
    import densephys.envs.torchrl_env as torchrl_env

    conf = tmp_path / "conf"
    shutil.copytree(Path(densephys.conf.__file__).parent, conf,
                    ignore=shutil.ignore_patterns("__pycache__", "__init__.py"))
    written = []
    for _, opts, code in blocks("readme-test"):
        if "path" in opts:
            assert opts["path"].startswith("conf/"), opts
            path = conf / opts["path"].removeprefix("conf/")
            path.write_text(code)
            written.append(path)
    monkeypatch.setattr(torchrl_env, "env_config_dir", lambda: conf / "env")
    return conf, written


@pytest.fixture
def clean_registries():
    """Remove what the examples register (models, planners, experiments) afterwards."""
    from densephys import experiments
    from densephys.models import MODELS
    from densephys.policies.planners import PLANNERS

    experiments.available_experiments()  # the built-ins loaded first, so that the snapshot holds them
    before = (dict(MODELS), dict(PLANNERS), dict(experiments._REGISTRY))
    yield
    for registry, old in zip((MODELS, PLANNERS, experiments._REGISTRY), before):
        registry.clear()
        registry.update(old)


def _exec(codes: list[str]) -> dict:
    """Execute ``codes`` in order in one fresh module's namespace (as a user's script would run)."""
    module = types.ModuleType("readme_example")
    sys.modules[module.__name__] = module
    try:
        for code in codes:
            exec(compile(code, str(README), "exec", dont_inherit=True), module.__dict__)
    finally:
        del sys.modules[module.__name__]
    return module.__dict__


def _run_examples() -> dict:
    """Execute every python readme-test block in order, in one namespace."""
    python = [code for lang, _, code in blocks("readme-test") if lang == "python"]
    assert len(python) >= 4, "the README's Extending section lost its examples"
    return _exec(python)


def test_the_extending_examples_run_and_plug_in(conf_copy, clean_registries):
    import math

    import numpy as np
    import torch
    from omegaconf import OmegaConf
    from tensordict import TensorDict

    from densephys import keys
    from densephys.camera import Camera
    from densephys.experiments import RunResult, get_experiment
    from densephys.models import MODELS
    from densephys.policies.planners import make_planner

    conf, written = conf_copy
    assert {p.name for p in written} == {"slide_heavy.yaml", "flow_error.yaml"}
    ns = _run_examples()

    # the env config composes as the apps compose it (hydra, the schema of its task node)
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    GlobalHydra.instance().clear()
    try:
        with initialize_config_dir(str(conf), version_base="1.3"):
            cfg = compose("config", ["env=slide_heavy", "scale=smoke"])
            exp = compose("evaluate", ["experiment=flow_error"]).experiment
    finally:
        GlobalHydra.instance().clear()
    assert cfg.env.name == "slide_heavy" and cfg.env.task.striker_mass == 0.1
    assert cfg.env.task.resolution == 32  # the smoke scale's, over the schema's default
    assert exp.name == "flow_error" and list(exp.seeds) == [0, 1, 2] and exp.runs[0].model == "densephysnet"

    # the model: registered, builds, trains a step and writes a per-pixel R_p
    assert MODELS["depthnet"].model_cls is ns["DepthNet"]
    model = ns["model"]
    b, t, h = 2, 3, 8
    depth = 0.7 - 0.05 * torch.rand(b, t, 1, h, h)
    td = TensorDict({keys.DEPTH: depth, keys.NEXT: {keys.DEPTH: depth.roll(-1, 1)}}, [b, t])
    loss, stats = model.training_loss(td)
    loss.backward()
    assert torch.isfinite(loss) and model.scale.grad is not None and "loss" in stats
    with model.set_recurrent_mode(True):
        assert model(td.clone()).get(keys.R_P).shape == (b, t, 4, h, h)

    # the planner: made through the registry, slides the object straight at the target
    fx, z_cam, size = 40.0, 0.7, 32
    camera = Camera(np.array([[fx, 0, size / 2], [0, fx, size / 2], [0, 0, 1]]),
                    np.array([[1.0, 0, 0, 0], [0, -1, 0, 0], [0, 0, -1, z_cam]]))
    planner = make_planner("depthnet", model, camera, 4)
    d = torch.full((1, 1, size, size), z_cam)
    seg = torch.zeros(1, size, size, dtype=torch.uint8)
    d[0, 0, 14:18, 14:18], seg[0, 14:18, 14:18] = 0.67, 1  # the object at the image centre
    for angle_deg, direction in ((0, 0), (90, 4), (180, 8), (-45, 14)):
        a = math.radians(angle_deg)
        obs = TensorDict({keys.DEPTH: d, keys.SEGMENTATION: seg,
                          keys.TARGET: torch.tensor([[0.05 * math.cos(a), 0.05 * math.sin(a)]])}, [1])
        out = planner(obs)
        assert int(out["action", "direction"]) == direction and int(out["action", "speed"]) == 3

    # the experiment: registered, and its analysis reads run metrics (a committed run record's)
    import json

    record = ROOT / "results/cpu/runs/slide_collide-cpu/densephysnet-e7-s0.json"
    metrics = json.loads(record.read_text())["metrics"]
    result = RunResult("slide_collide", "densephysnet", 0, record.parent, metrics, OmegaConf.create({}), 0.0, True)
    analysis = get_experiment("flow_error")(exp, [result], conf, [0])
    assert analysis.tables["epe"] == [metrics["val"]["epe"]] and "val EPE" in analysis.lines[0]


def test_the_examples_leave_the_registries_as_they_were():
    from densephys import experiments
    from densephys.models import MODELS
    from densephys.policies.planners import PLANNERS

    assert "depthnet" not in MODELS and "depthnet" not in PLANNERS
    assert "flow_error" not in experiments._REGISTRY


@pytest.mark.slow
def test_the_environment_examples_run():
    """The "Using the environments" examples (each builds a camera env and closes it)."""
    codes = [code for lang, _, code in blocks("readme-env") if lang == "python"]
    assert len(codes) == 2
    for code in codes:
        _exec([code])


# ---- links and length --------------------------------------------------------------------------

_LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)\)")


def _slug(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation dropped, spaces to hyphens."""
    text = re.sub(r"[`*_]|\[([^\]]*)\]\([^)]*\)", lambda m: m.group(1) or "", heading.strip().lower())
    return re.sub(r"[^\w\- ]", "", text).replace(" ", "-")


def _anchors(path: Path) -> set[str]:
    seen: dict[str, int] = {}
    out = set()
    in_code = False
    for line in path.read_text().splitlines():
        if line.startswith("```"):
            in_code = not in_code
        if in_code or not re.match(r"#{1,6} ", line):
            continue
        slug = _slug(line.lstrip("#"))
        n = seen.get(slug, 0)
        seen[slug] = n + 1
        out.add(slug if n == 0 else f"{slug}-{n}")
    return out


def _pages() -> list[Path]:
    return [README, *sorted((ROOT / "docs").glob("*.md"))]


@pytest.mark.parametrize("page", _pages(), ids=lambda p: p.relative_to(ROOT).as_posix())
def test_every_relative_link_points_to_a_file_that_exists(page):
    text = re.sub(r"^```.*?^```$", "", page.read_text(), flags=re.S | re.M)  # not inside code blocks
    broken = []
    for target in _LINK.findall(text):
        if re.match(r"[a-z]+:", target):  # http:, https:, mailto:
            continue
        file, _, anchor = target.partition("#")
        path = (page.parent / file).resolve() if file else page
        if not path.exists():
            broken.append(target)
        elif anchor and path.suffix == ".md" and anchor not in _anchors(path):
            broken.append(f"{target} (no such heading)")
    assert not broken, f"{page.name}: broken links {broken}"


def test_the_readme_is_short():
    n = len(README.read_text().splitlines())
    assert n <= MAX_README_LINES, f"README.md has {n} lines (at most {MAX_README_LINES})"


def test_the_readme_is_not_a_diary():
    """No dated lines and no issue numbers: those belong to docs/notebook.md and docs/results.md."""
    text = README.read_text()
    assert not re.search(r"\b20\d\d-\d\d-\d\d\b", text), "a dated line in README.md"
    assert not re.search(r"\bissue\s*#?\d+", text, re.I), "an issue number in README.md"
    assert "DESIGN.md" not in text


# ---- the import rules docs/design.md states ----------------------------------------------------

APPS = ("train", "collect", "evaluate", "oracle", "bench", "diagnose", "sim2real")


def _imports(path: Path) -> set[str]:
    import ast

    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
            names.update(f"{node.module}.{a.name}" for a in node.names)
    return names


def _library_files() -> list[Path]:
    files = [*(ROOT / "src/densephys").rglob("*.py"), *(ROOT / "envs").rglob("*.py"), *(ROOT / "policies").rglob("*.py")]
    return [f for f in files if not (f.parent == ROOT / "src/densephys" and f.stem in APPS)]


def test_the_library_never_imports_an_app():
    apps = {f"densephys.{a}" for a in APPS}
    offenders = {f.relative_to(ROOT).as_posix(): sorted(_imports(f) & apps) for f in _library_files()}
    assert not {k: v for k, v in offenders.items() if v}


def test_models_import_neither_envs_nor_data():
    bad = {}
    for f in (ROOT / "src/densephys/models").glob("*.py"):
        hits = sorted(n for n in _imports(f) if n.startswith(("densephys.envs", "densephys.data")))
        if hits:
            bad[f.name] = hits
    assert not bad


def test_no_function_in_the_package_is_over_60_lines():
    import ast

    long = {}
    for f in [*(ROOT / "src/densephys").rglob("*.py"), *(ROOT / "envs").rglob("*.py"), *(ROOT / "policies").rglob("*.py")]:
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and node.end_lineno - node.lineno + 1 > 60:
                long[f"{f.relative_to(ROOT).as_posix()}:{node.name}"] = node.end_lineno - node.lineno + 1
    assert not long
