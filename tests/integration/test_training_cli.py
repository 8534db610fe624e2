"""`uhmr synth` -> `uhmr train` -> `uhmr eval` as subprocesses, on a tiny dataset."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

TINY = """
model:
  image_size: 32
  backbone: {kind: resnet, resnet: {depth: 18, width: 8}}
  decoder: {dim: 32, depth: 1, heads: 2, dim_head: 16, mlp_dim: 32}
  position: {hidden_mult: 1}
  camera: {hidden_dim: 32, dropout: 0.1}
train:
  train_data: {data}
  val_data: {data}
  lr: 1.0e-3
  batch_size: 4
  max_views: 3
  max_steps: 4
  log_every: 2
  checkpoint_every: 2
  val_every: 2
  val_views: [1, 3]
  val_samples: 4
"""


def _uhmr(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    return subprocess.run([sys.executable, "-m", "model.cli", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=300)


@pytest.fixture(scope="module")
def tiny_data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("synth") / "data"
    done = _uhmr("synth", "--out", str(out), "--num-samples", "6", "--views", "3", "3",
                 "--crop-size", "32", "--no-progress", cwd=Path.cwd())
    assert done.returncode == 0, done.stderr
    return out


@pytest.mark.slow
def test_train_then_eval(tiny_data: Path, tmp_path: Path) -> None:
    config = tmp_path / "tiny.yaml"
    config.write_text(TINY.replace("{data}", str(tiny_data)))
    run = tmp_path / "run"
    done = _uhmr("train", "--config", str(config), "--out", str(run), "--no-progress",
                 "--set", "train.max_steps=4", cwd=Path.cwd())
    assert done.returncode == 0, done.stderr
    for name in ("state.pt", "best.safetensors", "final.safetensors", "experiment.json"):
        assert (run / name).is_file(), name
    lines = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    assert {r.get("split", "train") for r in lines} == {"train", "val"}
    assert max(r["step"] for r in lines) == 4

    again = _uhmr("train", "--config", str(config), "--out", str(run), "--no-progress",
                  cwd=Path.cwd())
    assert again.returncode == 1 and "--resume" in again.stderr

    report = tmp_path / "eval"
    done = _uhmr("eval", "--checkpoint", str(run / "final.safetensors"), "--data",
                 f"tiny={tiny_data}", "--views", "1", "2", "3", "--out", str(report),
                 "--no-progress", cwd=Path.cwd())
    assert done.returncode == 0, done.stderr
    metrics = json.loads((report / "metrics.json").read_text())
    assert sorted(metrics["results"]["tiny"]) == ["1", "2", "3"]
    assert "| 3 |" in (report / "report.md").read_text()
    assert (report / "views.png").stat().st_size > 1000


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("torchrun") is None and not (Path(sys.executable).parent /
                    "torchrun").exists(), reason="torchrun not installed")
def test_torchrun_two_processes(tiny_data: Path, tmp_path: Path) -> None:
    config = tmp_path / "tiny.yaml"
    config.write_text(TINY.replace("{data}", str(tiny_data)))
    torchrun = shutil.which("torchrun") or str(Path(sys.executable).parent / "torchrun")
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    done = subprocess.run(
        [torchrun, "--standalone", "--nproc_per_node", "2", "-m", "model.cli", "train",
         "--config", str(config), "--out", str(tmp_path / "run"), "--no-progress",
         "--device", "cpu"],
        cwd=Path.cwd(), env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "run" / "final.safetensors").is_file()
