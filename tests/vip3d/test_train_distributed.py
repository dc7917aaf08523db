"""`vip3d train` under torchrun: two gloo processes train as one process on the same global batch,
and a run killed under torchrun resumes the same, under torchrun or in one process (slow)."""
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

torch.set_num_threads(1)

sys.path.insert(0, str(Path(__file__).resolve().parent))  # fake_nuscenes

from fake_nuscenes import make_fake_nuscenes  # noqa: E402

from vip3d import distributed  # noqa: E402
from vip3d.config import CPU_TINY, load_config  # noqa: E402
from vip3d.errors import UserError  # noqa: E402
from vip3d.train import TrainRun, train  # noqa: E402

REPO = Path(__file__).resolve().parents[2]
STEPS = 6
# global batch 2: one clip per rank; no track erasing (its draws depend on how the batch is split)
CONFIG = {"data": {"image_hw": [56, 100], "max_agents": 8, "max_polylines": 8},
          "train": {"batch_size": 2, "checkpoint_every": 2, "warmup_steps": 2, "val_every": 0}}


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    """Fake dataset (4 training clips: 2 global batches per epoch), the config, a one-process run."""
    root = tmp_path_factory.mktemp("ddp")
    make_fake_nuscenes(root / "ds")
    (root / "ddp.json").write_text(json.dumps(CONFIG))
    train(TrainRun(root / "ds", load_config(root / "ddp.json", CPU_TINY), root / "one", seed=1, max_steps=STEPS))
    return root


def _torchrun(root: Path, out: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", "2",
            "-m", "vip3d.cli", "train", "--data", str(root / "ds"), "--preset", "cpu-tiny",
            "--config", str(root / "ddp.json"), "--out", str(out), "--seed", "1", "--max-steps", str(STEPS),
            "--threads", "1", *extra]


def _rows(run: Path) -> list[dict]:
    return [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]


def _assert_same_run(run: Path, reference: Path) -> None:
    """Same losses per step, and parameters equal within float tolerance."""
    rows, ref = _rows(run), _rows(reference)
    assert [r["step"] for r in rows] == list(range(1, STEPS + 1))
    for a, b in zip(rows, ref):
        for key in ("loss", "cls", "box", "traj_reg", "lr", "num_matched"):
            assert a[key] == pytest.approx(b[key], rel=1e-5), (a["step"], key)
    a = torch.load(run / "checkpoint.pt", weights_only=False)["model"]
    b = torch.load(reference / "checkpoint.pt", weights_only=False)["model"]
    diff = torch.cat([(a[k].float() - b[k].float()).abs().flatten() for k in b])
    # Attention key biases have a zero gradient (a softmax ignores a shift of its scores), so AdamW
    # turns the float noise of their gradients into steps of up to lr: all within lr 4e-4, and all
    # but those within 1e-6 (0.1% of the weights).
    assert diff.max() < 2e-4 and (diff > 1e-6).float().mean() < 1e-3


def test_two_gloo_processes_train_as_one_process(data, tmp_path):
    done = subprocess.run(_torchrun(data, tmp_path / "two"), cwd=REPO, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.count("vip3d train: 6 steps") == 1  # rank 0 alone reports
    _assert_same_run(tmp_path / "two", data / "one")
    assert len(torch.load(tmp_path / "two" / "checkpoint.pt", weights_only=False)["rank_rng"]) == 2


@pytest.mark.slow
def test_a_run_killed_under_torchrun_resumes_the_same_there_and_in_one_process(data, tmp_path):
    killed = tmp_path / "killed"
    proc = subprocess.Popen(_torchrun(data, killed), cwd=REPO, start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 600
    metrics = killed / "metrics.jsonl"
    while time.monotonic() < deadline and proc.poll() is None:
        if metrics.exists() and len(metrics.read_text().splitlines()) >= 3:
            break
        time.sleep(0.02)
    os.killpg(proc.pid, signal.SIGKILL)  # the launcher and both ranks
    proc.wait()
    assert 3 <= len(_rows(killed)) < STEPS  # past the step-2 checkpoint, before the end
    ckpt = torch.load(killed / "checkpoint.pt", weights_only=False)
    assert len(ckpt["rank_rng"]) == 2  # both ranks' RNG states, for a resume on two processes
    # the same run resumed in one process (another number of processes) ...
    shutil.copytree(killed, tmp_path / "one-process")
    train(TrainRun(data / "ds", CPU_TINY, tmp_path / "one-process", resume=True, max_steps=STEPS))
    _assert_same_run(tmp_path / "one-process", data / "one")
    # ... and under torchrun again: only rank 0 wrote (one row per step, no duplicates)
    done = subprocess.run(_torchrun(data, killed, "--resume"), cwd=REPO, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.count("vip3d train: 6 steps") == 1
    _assert_same_run(killed, data / "one")


def test_a_global_batch_that_does_not_split_is_one_line():
    ranks = distributed.Ranks(rank=0, world=2)
    with pytest.raises(UserError, match="batch_size 3 .* does not split over 2 processes"):
        distributed.check_batch(3, 10, ranks)
    with pytest.raises(UserError, match="4 clips, fewer than one global batch of 6"):
        distributed.check_batch(6, 4, ranks)
    assert ranks.share([10, 11, 12, 13]) == [10, 11] and distributed.Ranks(1, 2).share([10, 11, 12, 13]) == [12, 13]
