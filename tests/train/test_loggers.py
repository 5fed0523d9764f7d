"""Training loggers through rsl_rl's writers: TensorBoard by default, W&B offline (no network), clear errors."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import pytest
from conftest import require

from hypergnc.train.config import preset
from hypergnc.train.runner import Runner, TrainError

RSL_RL_TAGS = {"Loss/value", "Loss/surrogate", "Loss/entropy", "Loss/learning_rate", "Perf/total_fps",
               "Perf/collection_time", "Perf/learning_time"}


def tiny(**kw):
    cfg = preset("hypergnc", "floating_platform")
    cfg.env.envs_per_task = 4
    cfg.num_steps_per_env = 4
    cfg.ppo.num_mini_batches = 2
    cfg.ppo.num_learning_epochs = 1
    for k, v in kw.items():
        setattr(cfg, k, v)
    return cfg


def _tensorboard_tags(run: Path) -> set[str]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(run / "tensorboard"), size_guidance={"scalars": 0})
    acc.Reload()
    return set(acc.Tags()["scalars"])


def _wandb_records(path: Path) -> list[bytes]:
    """The records of an offline W&B run file (its LevelDB-style log: 32 KiB blocks, 7-byte record headers)."""
    data = path.read_bytes()
    assert data[:7] == b":W&B\xe1\xbe\x00", "not a W&B run file"
    pos, block, part, out = 7, 32768, b"", []
    while pos + 7 <= len(data):
        if block - pos % block < 7:  # a block's tail too short for a header is padding
            pos += block - pos % block
            continue
        _, n, kind = struct.unpack_from("<IHB", data, pos)
        chunk = data[pos + 7:pos + 7 + n]
        pos += 7 + n
        if kind == 1:  # full
            out.append(chunk)
        elif kind == 2:  # first
            part = chunk
        elif kind == 3:  # middle
            part += chunk
        elif kind == 4:  # last
            out.append(part + chunk)
        else:
            break
    return out


def test_tensorboard_tags_follow_rsl_rl(tmp_path):
    r = Runner(tiny(), tmp_path / "run", quiet=True)
    r.learn(2)
    r.close_writer()
    tags = _tensorboard_tags(tmp_path / "run")
    assert RSL_RL_TAGS <= tags, sorted(tags)
    assert not any(t.startswith(("loss/", "perf/", "train/")) for t in tags), sorted(tags)  # the old names


def test_wandb_offline_writes_the_run_with_the_same_scalars(tmp_path, monkeypatch):
    """`-o logger=wandb` with WANDB_MODE=offline: rsl_rl's WandbLogWriter writes a W&B run under the run folder
    (no network), named after it, holding every scalar the TensorBoard log holds, at the same steps."""
    require("wandb")
    from wandb.proto import wandb_internal_pb2

    monkeypatch.setenv("WANDB_MODE", "offline")
    monkeypatch.setenv("WANDB_SILENT", "true")
    monkeypatch.delenv("WANDB_DIR", raising=False)
    monkeypatch.delenv("WANDB_API_KEY", raising=False)
    run = tmp_path / "dock_s0"
    r = Runner(tiny(logger="wandb", logger_project="hgnc-test"), run, quiet=True)
    r.learn(3)
    r.close_writer()
    (path,) = run.glob("wandb/offline-run-*/run-*.wandb")
    history, names, config = [], [], set()
    for data in _wandb_records(path):
        rec = wandb_internal_pb2.Record()
        rec.ParseFromString(data)
        kind = rec.WhichOneof("record_type")
        if kind == "history":
            history.append({(i.key or "/".join(i.nested_key)): json.loads(i.value_json) for i in rec.history.item})
        elif kind == "run":
            names.append((rec.run.project, rec.run.display_name))
        elif kind == "config":
            config |= {i.key for i in rec.config.update}
    assert ("hgnc-test", "dock_s0") in names and {"train_cfg", "env_cfg"} <= config
    assert [h["_step"] for h in history] == [1, 2, 3]
    logged = {k for h in history for k in h if not k.startswith("_")}
    assert RSL_RL_TAGS <= logged and logged == _tensorboard_tags(run)
    assert [h["Loss/learning_rate"] for h in history] == pytest.approx([x["learning_rate"] for x in r.history])


def test_bad_logger_options_are_clear_errors(tmp_path, monkeypatch):
    with pytest.raises(TrainError, match="logger must be one of tensorboard, wandb, neptune; got 'mlflow'"):
        Runner(tiny(logger="mlflow"), tmp_path / "a", quiet=True)
    import builtins

    real = builtins.__import__

    def no_neptune(name, *args, **kw):
        if name == "neptune":
            raise ImportError("No module named 'neptune'")
        return real(name, *args, **kw)

    monkeypatch.setattr(builtins, "__import__", no_neptune)
    with pytest.raises(TrainError, match=r"needs the neptune package: pip install 'hypergnc\[neptune\]'"):
        Runner(tiny(logger="neptune"), tmp_path / "b", quiet=True)
