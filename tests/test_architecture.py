"""The layering of docs/architecture.md, enforced: imports point down, the flight tier needs no torch, and no file
outside hypergnc/tasks/ names a task."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PKG = ROOT / "hypergnc"

# layer of each module (longest matching prefix wins); docs/architecture.md draws the same table
LAYERS = {
    "hypergnc": 0, "hypergnc._lazy": 0, "hypergnc.spec": 0, "hypergnc.rotation": 0, "hypergnc.bundle": 0,
    "hypergnc.randomization": 0, "hypergnc.robots": 0, "hypergnc.tasks": 0, "hypergnc.runtime": 0,
    "hypergnc.links": 0, "hypergnc.progress": 0, "hypergnc.plant": 0,
    "hypergnc.tasks.geometry": 1, "hypergnc.tasks.scripted": 1, "hypergnc.sim": 1, "hypergnc.envs": 1,
    "hypergnc.train": 1, "hypergnc.export": 1,
    "hypergnc.twin": 2, "hypergnc.hil": 2,
    "hypergnc.cli": 3, "hypergnc.demo": 3, "hypergnc.bench": 3, "hypergnc.logplot": 3,
}
LAYER_NAMES = {0: "flight (numpy)", 1: "training (torch)", 2: "twin and HIL rig", 3: "commands"}


def _modules() -> dict[str, Path]:
    out = {}
    for p in sorted(PKG.rglob("*.py")):
        parts = list(p.relative_to(ROOT).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = p
    return out


def layer(module: str) -> int:
    best = max((k for k in LAYERS if module == k or module.startswith(k + ".")), key=len)
    return LAYERS[best]


def _imports(path: Path, module: str) -> list[tuple[int, str]]:
    """(line, imported hypergnc module) for every import in the file, at any depth, except under TYPE_CHECKING."""
    tree = ast.parse(path.read_text())
    skip: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            skip.update(id(n) for n in ast.walk(node))
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    out = []
    for node in ast.walk(tree):
        if id(node) in skip:
            continue
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names if a.name.split(".")[0] == "hypergnc"]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")
                base = ".".join(parts[: len(parts) - node.level + 1] + ([base] if base else []))
            if base.split(".")[0] != "hypergnc":
                continue
            for a in node.names:  # "from hypergnc.x import y": y may be a module
                sub = f"{base}.{a.name}"
                out.append((node.lineno, sub if sub in _modules() else base))
    return out


def test_imports_point_down_the_layers():
    modules = _modules()
    bad = []
    for name, path in modules.items():
        mine = layer(name)
        for line, imported in _imports(path, name):
            if layer(imported) > mine:
                bad.append(f"{path.relative_to(ROOT)}:{line} ({LAYER_NAMES[mine]}) imports {imported} "
                           f"({LAYER_NAMES[layer(imported)]})")
    assert not bad, "upward imports:\n" + "\n".join(bad)


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one node (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_no_import_cycle_between_modules_or_packages():
    """No two modules import each other (also through others, also inside functions), and no two packages do
    (hil and the twin leaned on each other through the twin's plant; train.precision and train.hypernet)."""
    modules = _modules()
    graph = {n: {i for _, i in _imports(p, n) if i in modules and i != n} for n, p in modules.items()}
    assert not _cycles(graph), f"module import cycles: {_cycles(graph)}"
    top = {n: ".".join(n.split(".")[:2]) for n in modules}
    packages: dict[str, set[str]] = {}
    for n, deps in graph.items():
        packages.setdefault(top[n], set()).update(top[d] for d in deps if top[d] != top[n])
    assert not _cycles(packages), f"package import cycles: {_cycles(packages)}"
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]  # the checker can fail


def test_every_module_has_a_layer_and_the_checker_sees_imports():
    modules = _modules()
    assert all(isinstance(layer(m), int) for m in modules)
    # the checker must see function-level imports (the daemon's runner) and relative ones
    found = {m for _, m in _imports(PKG / "demo.py", "hypergnc.demo")}
    assert "hypergnc.runtime.mission" in found and "hypergnc.sim.plant" in found


FLIGHT = [m for m in _modules() if layer(m) == 0]


def test_the_flight_tier_imports_with_torch_blocked():
    """Every tier-0 module (the runtime, the links, the task descriptions, the spec, the bundle) on a machine
    without torch: a meta-path finder refuses torch (and the training stack), then each module is imported."""
    code = (
        "import sys\n"
        "class Block:\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name.split('.')[0] in ('torch', 'rsl_rl', 'tensordict', 'mujoco', 'onnx'):\n"
        "            raise ImportError(f'blocked: {name}')\n"
        "sys.meta_path.insert(0, Block())\n"
        "import importlib\n"
        f"for m in {FLIGHT!r}:\n"
        "    importlib.import_module(m)\n"
        "import hypergnc.tasks as t\n"
        "assert all(i.task_cls.__name__ for i in t.TASKS.values())  # the torch classes exist, torch not loaded\n"
        "assert 'torch' not in sys.modules\n"
        "print('ok', len(sys.modules))\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert r.returncode == 0 and r.stdout.startswith("ok"), r.stderr[-3000:]


def test_no_file_outside_tasks_names_a_task():
    """A task's name appears as a string only in its own file (and the registry): everything else reads TASKS."""
    from hypergnc.tasks import TASKS

    names = set(TASKS)
    bad = []
    for name, path in _modules().items():
        if name.startswith("hypergnc.tasks"):
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Constant) and isinstance(node.value, str) and node.value in names:
                bad.append(f"{path.relative_to(ROOT)}:{node.lineno} {node.value!r}")
    assert not bad, "task names outside hypergnc/tasks/:\n" + "\n".join(bad)


@pytest.mark.parametrize("name", ["docking", "stabilization"])
def test_a_task_description_is_complete(name):
    """What the flight side needs of a task, from its description alone."""
    from hypergnc.tasks import TASKS

    info = TASKS[name]
    lo, hi = info.embedding_range()
    assert len(lo) == len(hi) == 5 and all(a <= b for a, b in zip(lo, hi))
    assert info.slots and info.metrics and info.validation and set(info.example_phase) == {3, 6}
    assert info.task_cls.info is info and info.task_cls.name == name


def test_a_new_task_is_one_description(monkeypatch):
    """A task registered with nothing but its file's content (a TaskInfo bound to a torch Task) is flown by the
    mission parser, the runner and the observation builder, and trains in the multitask env: no other file knows
    task names."""
    import numpy as np
    import torch

    from hypergnc.envs import EnvCfg, MultiTaskEnv
    from hypergnc.envs.config import build_spec
    from hypergnc.runtime.mission import MissionRunner, parse_phases
    from hypergnc.runtime.observation import RobotState
    from hypergnc.sim import SimCfg
    from hypergnc.tasks import TASKS
    from hypergnc.tasks.docking import Docking, DockingCfg
    from hypergnc.tasks.info import FINAL, HIGH, TaskInfo

    info = TaskInfo(name="park", summary="docking, gently", trained=True,
                    embedding={"pos": HIGH, "att": HIGH, "brake": (0.9, 1.0)},
                    slots=("vel", "goal_pos", "goal_att", "prev_actions"), metrics={"e_p": FINAL, "e_o": FINAL},
                    validation=(("e_p", "max", 0.05),), phase_tolerance={"e_p": 0.2},
                    example_phase={3: {"task": "park", "goal": [0.5, 0.0], "goal_att": 0.0, "duration_s": 1}})

    @info.implemented_by(DockingCfg)
    class Park(Docking):
        pass

    monkeypatch.setitem(TASKS, "park", info)
    env = MultiTaskEnv(EnvCfg(robot="floating_platform", tasks=("park",), envs_per_task=2,
                              sim=SimCfg(compile=False)))
    obs, reward, *_ = env.step(torch.zeros(2, env.num_actions))
    assert torch.isfinite(reward).all() and env.spec.task("park").embedding_low[3] == 0.9
    spec = build_spec(EnvCfg(robot="floating_platform"))
    phases = parse_phases([info.example_phase[3]], spec, allow_unvalidated=True)
    runner = MissionRunner(spec, phases)
    state = RobotState(np.array([0.4, 0.0]), 0.0, np.zeros(2), np.zeros(1))
    o, _ = runner.observe(state, np.zeros(8))
    assert o[spec.slot("goal_pos").offset] == pytest.approx(0.1)  # distance to the goal, 3-DOF encoding
    assert runner.result((state.pos_w, state.att, state.lin_vel_w, state.ang_vel_b))["ok"]
