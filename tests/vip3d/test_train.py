"""`vip3d train` on the fake dataset: metrics and checkpoints, exact resume after a kill, NaN stop."""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

torch.set_num_threads(1)  # shared 2-core machine: one thread is faster than two spinning

sys.path.insert(0, str(Path(__file__).resolve().parent))  # fake_nuscenes

from fake_nuscenes import make_fake_nuscenes  # noqa: E402

from vip3d.checkpoint import load_checkpoint  # noqa: E402
from vip3d.cli import main  # noqa: E402
from vip3d.config import CPU_TINY, load_config  # noqa: E402
from vip3d.errors import UserError  # noqa: E402
from vip3d.train import TrainRun, train  # noqa: E402

REPO = Path(__file__).resolve().parents[2]
FAST = {"data": {"image_hw": [56, 100], "max_agents": 8, "max_polylines": 8},
        # track erasing draws from torch's RNG in every step: the resume test checks it is restored
        "train": {"checkpoint_every": 2, "warmup_steps": 2, "val_every": 3, "val_clips": 1, "track_erase": 0.3}}


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    """Fake dataset (train: 1 scene -> 4 clips of 3; val: 1 scene) and the fast config file."""
    root = tmp_path_factory.mktemp("train")
    make_fake_nuscenes(root / "ds")
    (root / "fast.json").write_text(json.dumps(FAST))
    return root / "ds", root / "fast.json"


def _rows(run: Path) -> list[dict]:
    return [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]


def test_train_writes_metrics_and_a_loadable_checkpoint(data, tmp_path, capsys):
    ds, cfg_file = data
    assert main(["train", "--data", str(ds), "--preset", "cpu-tiny", "--config", str(cfg_file),
                 "--out", str(tmp_path / "run"), "--max-steps", "4"]) == 0
    assert "vip3d train: 4 steps, loss" in capsys.readouterr().out
    rows = _rows(tmp_path / "run")
    assert [r["step"] for r in rows] == [1, 2, 3, 4]
    # linear warm-up over 2 steps, then cosine from 4e-4 towards 5% of it, half-way at the 4th step
    assert [r["lr"] for r in rows] == pytest.approx([2e-4, 4e-4, 4e-4, (0.05 + 0.95 * 0.5) * 4e-4])
    assert "val_loss" in rows[2] and all(r["loss"] > 0 for r in rows)
    model, cfg = load_checkpoint(tmp_path / "run" / "checkpoint.pt")
    expected = load_config(cfg_file, CPU_TINY)
    assert (cfg.model, cfg.data, cfg.train.max_steps) == (expected.model, expected.data, 4)
    payload = torch.load(tmp_path / "run" / "checkpoint.pt", weights_only=False)
    assert payload["step"] == 4 and (payload["epoch"], payload["batch"]) == (0, 4)
    assert torch.equal(model.backbone.first_conv.weight, payload["model"]["backbone.stem.0.weight"])
    # weights that do not fit the model (a checkpoint of an older version): a clear error, no traceback
    stale = dict(payload, model={k: v for k, v in payload["model"].items() if not k.startswith("image_aux.")})
    torch.save(stale, tmp_path / "stale.pt")
    with pytest.raises(UserError, match="stale.pt: its weights do not fit this version's model.*image_aux"):
        load_checkpoint(tmp_path / "stale.pt")
    # a second run into the same directory must not overwrite it
    assert main(["train", "--data", str(ds), "--preset", "cpu-tiny", "--out", str(tmp_path / "run")]) == 2
    assert "already holds a checkpoint" in capsys.readouterr().err


def test_resume_after_kill_gives_the_uninterrupted_losses(data, tmp_path):
    ds, cfg_file = data
    cfg = load_config(cfg_file, CPU_TINY)
    train(TrainRun(ds, cfg, tmp_path / "straight", seed=3, max_steps=6))
    straight = _rows(tmp_path / "straight")
    killed = tmp_path / "killed"
    proc = subprocess.Popen([sys.executable, "-m", "vip3d.cli", "train", "--data", str(ds), "--preset", "cpu-tiny",
                             "--config", str(cfg_file), "--out", str(killed), "--seed", "3", "--max-steps", "6",
                             "--threads", "1"],
                            cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 600  # generous: a loaded machine takes minutes to import and step
    while time.monotonic() < deadline:
        metrics = killed / "metrics.jsonl"
        if metrics.exists() and len(metrics.read_text().splitlines()) >= 3:
            break
        time.sleep(0.02)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    partial = _rows(killed)
    assert 3 <= len(partial) < 6  # killed mid-run, past the step-2 checkpoint
    train(TrainRun(ds, cfg, killed, resume=True, max_steps=6))
    resumed = _rows(killed)
    assert [r["step"] for r in resumed] == [1, 2, 3, 4, 5, 6]
    for a, b in zip(straight, resumed):
        for key in ("loss", "cls", "box", "traj_reg", "traj_mode", "lr", "val_loss"):
            if key in a:
                assert b[key] == pytest.approx(a[key], rel=1e-4, abs=1e-6), (a["step"], key)
    assert resumed[4]["epoch"] == 1  # 4 clips per epoch: step 5 is the first of epoch 1
    # resuming the finished run trains nothing and reports its last step's loss terms
    again = train(TrainRun(ds, cfg, killed, resume=True, max_steps=6))
    assert again["step"] == 6 and _rows(killed) == resumed
    # its time is the runs' before it, as the checkpoint counts them, not the moment this call took
    counted = torch.load(killed / "checkpoint.pt", weights_only=False)["elapsed_s"]
    assert counted > 0 and again["elapsed_s"] >= counted
    assert {k: again["last"][k] for k in ("loss", "cls", "box", "traj_reg")} == {
        k: resumed[-1][k] for k in ("loss", "cls", "box", "traj_reg")}
    assert not {"step", "lr", "grad_norm", "step_s"} & again["last"].keys()
    assert not any(k.startswith("val_") for k in again["last"])


def test_max_minutes_counts_the_time_before_a_resume(data, tmp_path):
    ds, cfg_file = data
    cfg = load_config(cfg_file, CPU_TINY)
    run = tmp_path / "run"
    train(TrainRun(ds, cfg, run, max_steps=2, max_minutes=10))
    payload = torch.load(run / "checkpoint.pt", weights_only=False)
    assert 0 < payload["elapsed_s"] < 600  # the time the two steps took
    payload["elapsed_s"] = 60 * 60.0  # as if it had been killed with its 60 minutes used up
    torch.save(payload, run / "checkpoint.pt")
    summary = train(TrainRun(ds, cfg, run, resume=True, max_steps=8, max_minutes=60))
    assert summary["step"] == 3  # one step, then out of time; a fresh clock would have run to 8
    assert torch.load(run / "checkpoint.pt", weights_only=False)["elapsed_s"] > 60 * 60.0


def test_non_finite_input_stops_and_keeps_the_last_good_checkpoint(data, tmp_path, capsys):
    ds, cfg_file = data
    broken = tmp_path / "ds"
    import shutil
    shutil.copytree(ds, broken)
    run = tmp_path / "run"
    args = ["train", "--data", str(broken), "--preset", "cpu-tiny", "--config", str(cfg_file), "--out", str(run)]
    assert main(args + ["--max-steps", "2"]) == 0
    table = broken / "v1.0-fake" / "calibrated_sensor.json"
    records = json.loads(table.read_text())
    for r in records:
        if r.get("camera_intrinsic"):
            r["camera_intrinsic"][0][0] = float("nan")
    table.write_text(json.dumps(records))
    capsys.readouterr()
    assert main(args + ["--resume", "--max-steps", "4"]) == 2
    [err] = [line for line in capsys.readouterr().err.splitlines() if line.startswith("vip3d train: error:")]
    assert "non-finite input 'ego_to_image' in frame 0 of sample" in err
    assert torch.load(run / "checkpoint.pt", weights_only=False)["step"] == 2
    assert [r["step"] for r in _rows(run)] == [1, 2]


def _error_lines(err: str) -> list[str]:
    """stderr without the progress bar's lines."""
    return [line for line in err.splitlines() if line.startswith("vip3d train:")]


@pytest.fixture(scope="module")
def two_steps(data, tmp_path_factory):
    """A finished 2-step run of the fast config (copy it before changing it)."""
    ds, cfg_file = data
    run = tmp_path_factory.mktemp("two_steps") / "run"
    train(TrainRun(ds, load_config(cfg_file, CPU_TINY), run, max_steps=2))
    return run


def test_divergence_stops_with_one_line_and_keeps_the_last_good_checkpoint(data, tmp_path, capsys):
    ds, _ = data
    diverging = tmp_path / "diverging.json"  # lr 1e6: the weights blow up after the first step
    diverging.write_text(json.dumps({**FAST, "train": {**FAST["train"], "lr": 1e6, "warmup_steps": 0,
                                                       "checkpoint_every": 1, "val_every": 0}}))
    run = tmp_path / "run"
    assert main(["train", "--data", str(ds), "--preset", "cpu-tiny", "--config", str(diverging),
                 "--out", str(run), "--max-steps", "6"]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    [line] = _error_lines(err)
    assert line.startswith("vip3d train: error: non-finite matching cost (the model's outputs are NaN / inf) "
                           "at step 2 (samples ['sample_0_")
    assert line.endswith(f": training diverged, lower train.lr; last good checkpoint {run / 'checkpoint.pt'} kept")
    payload = torch.load(run / "checkpoint.pt", weights_only=False)
    assert payload["step"] == 1 and [r["step"] for r in _rows(run)] == [1]
    model, _ = load_checkpoint(run / "checkpoint.pt")
    assert all(torch.isfinite(p).all() for p in model.parameters())


@pytest.mark.parametrize("kind, message", [
    ("random", "not a vip3d checkpoint: torch cannot read it ("),
    ("truncated", "not a vip3d checkpoint: torch cannot read it (PytorchStreamReader failed reading zip archive"),
    ("list", "not a vip3d checkpoint: it holds a list, not a checkpoint's dict"),
    ("no optimiser", "not a vip3d checkpoint: it lacks 'optimizer', 'scheduler', 'rng'"),
    ("code", "refused, not loaded: a vip3d checkpoint holds only tensors and plain data, this file asks for "
             "exec; nothing in it was run"),
])
def test_damaged_checkpoint_on_resume_is_one_line(data, two_steps, tmp_path, capsys, kind, message):
    import shutil

    ds, cfg_file = data
    run = tmp_path / "run"
    shutil.copytree(two_steps, run)
    ckpt = run / "checkpoint.pt"
    marker = tmp_path / "code-ran"
    if kind == "code":
        from hostile_files import write_code_running_checkpoint
        write_code_running_checkpoint(ckpt, marker)
    elif kind == "random":
        ckpt.write_bytes(np.random.default_rng(0).bytes(4000).replace(b"P", b"Q"))  # not a zip's 'PK' magic
    elif kind == "truncated":
        ckpt.write_bytes(ckpt.read_bytes()[:3000])
    elif kind == "list":
        torch.save([1, 2, 3], ckpt)
    else:
        payload = torch.load(ckpt, weights_only=False)
        torch.save({k: payload[k] for k in ("model", "config", "step", "epoch", "batch", "seed")}, ckpt)
    metrics = (run / "metrics.jsonl").read_bytes()
    assert main(["train", "--data", str(ds), "--preset", "cpu-tiny", "--config", str(cfg_file), "--out", str(run),
                 "--resume", "--max-steps", "3"]) == 2
    [line] = capsys.readouterr().err.splitlines()
    assert line.startswith(f"vip3d train: error: {ckpt}: {message}")
    assert (run / "metrics.jsonl").read_bytes() == metrics and not marker.exists()


def test_a_full_disk_while_checkpointing_keeps_the_last_checkpoint(data, two_steps, tmp_path, capsys, monkeypatch):
    """torch.save on a full disk fails with a RuntimeError and no errno (seen on a 1 MB tmpfs): one line,
    the last checkpoint byte for byte, no half temp file; with space back --resume goes on."""
    import shutil

    ds, cfg_file = data
    run = tmp_path / "run"
    shutil.copytree(two_steps, run)
    ckpt = run / "checkpoint.pt"
    before = ckpt.read_bytes()
    real_save = torch.save

    def full_disk(obj, f, *args, **kwargs):
        Path(f).write_bytes(before[:500])  # part of the zip is written before the write fails
        raise RuntimeError("[enforce fail at inline_container.cc:672] . unexpected pos 576 vs 534")

    monkeypatch.setattr(torch, "save", full_disk)
    args = ["train", "--data", str(ds), "--preset", "cpu-tiny", "--config", str(cfg_file), "--out", str(run),
            "--resume", "--max-steps", "4"]
    assert main(args) == 2
    assert capsys.readouterr().err.splitlines()[-1:] == [
        f"vip3d train: error: cannot write the checkpoint {run}/.checkpoint.pt.tmp{os.getpid()} ([enforce fail at "
        f"inline_container.cc:672]: is the disk full?); {ckpt} is kept as it was: free some space and rerun with --resume"]
    assert ckpt.read_bytes() == before and not list(run.glob(".checkpoint.pt.tmp*"))
    monkeypatch.setattr(torch, "save", real_save)
    assert main(args) == 0
    assert torch.load(ckpt, weights_only=False)["step"] == 4 and [r["step"] for r in _rows(run)] == [1, 2, 3, 4]


def test_half_written_metrics_line_is_dropped_on_resume(data, two_steps, tmp_path, capsys):
    import shutil

    ds, cfg_file = data
    run = tmp_path / "run"
    shutil.copytree(two_steps, run)
    with (run / "metrics.jsonl").open("a") as f:
        f.write('{"step": 3, "epoch": 0, "lr": 0.0004, "lo')  # killed while logging step 3
    args = ["train", "--data", str(ds), "--preset", "cpu-tiny", "--config", str(cfg_file), "--out", str(run),
            "--resume"]
    assert main(args + ["--max-steps", "3"]) == 0
    assert [r["step"] for r in _rows(run)] == [1, 2, 3]  # every line whole JSON again
    # a broken line that is not the last is no kill's doing: named, nothing changed
    lines = (run / "metrics.jsonl").read_text().splitlines()
    (run / "metrics.jsonl").write_text("\n".join([lines[0], "garbage", *lines[1:]]) + "\n")
    capsys.readouterr()
    assert main(args + ["--max-steps", "4"]) == 2
    assert _error_lines(capsys.readouterr().err) == [
        f"vip3d train: error: {run / 'metrics.jsonl'}: line 2 is not a metrics row (JSON with a 'step'): "
        "'garbage'; delete that line to resume"]
    assert torch.load(run / "checkpoint.pt", weights_only=False)["step"] == 3


def test_out_under_a_file_is_one_line(data, tmp_path, capsys):
    ds, cfg_file = data
    (tmp_path / "afile").write_text("")
    out = tmp_path / "afile" / "run"
    assert main(["train", "--data", str(ds), "--preset", "cpu-tiny", "--config", str(cfg_file),
                 "--out", str(out)]) == 2
    assert capsys.readouterr().err.splitlines() == [
        f"vip3d train: error: --out {out}: {tmp_path / 'afile'} is a file, not a folder"]


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into a read-only folder")
def test_read_only_out_is_one_line(data, tmp_path, capsys):
    ds, cfg_file = data
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o555)
    try:
        assert main(["train", "--data", str(ds), "--preset", "cpu-tiny", "--config", str(cfg_file),
                     "--out", str(locked / "run")]) == 2
        [line] = capsys.readouterr().err.splitlines()
        assert line.startswith(f"vip3d train: error: --out {locked / 'run'}: cannot create the folder")
    finally:
        locked.chmod(0o755)


@pytest.mark.parametrize("flag, bar", [([], True), (["--no-progress"], False)])
def test_no_progress_silences_the_bar_only(data, tmp_path, capsys, flag, bar):
    ds, cfg_file = data
    assert main(["train", "--data", str(ds), "--preset", "cpu-tiny", "--config", str(cfg_file),
                 "--out", str(tmp_path / "run"), "--max-steps", "1", *flag]) == 0
    out = capsys.readouterr()
    assert ("train cpu-tiny" in out.err) is bar  # tqdm's bar, on stderr
    assert "vip3d train: 1 steps, loss" in out.out
