"""The traditional predictor's cue input (PredictorConfig.cue_frames): GT cue vectors, the trackers'
averaging of the detector's cue probabilities, the predictor's use of them and the user errors."""
import json
import sys
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np
import pytest
import torch

sys.path.insert(0, str(Path(__file__).parent))

from fake_nuscenes import make_fake_nuscenes  # noqa: E402

from vip3d.baselines.inputs import gt_cue_vectors, gt_training_batch  # noqa: E402
from vip3d.baselines.pipelines import track_inputs  # noqa: E402
from vip3d.baselines.predictor import (AgentBatch, PredictorConfig, PredictorTrainConfig,  # noqa: E402
                                       TrajectoryPredictor, load_predictor, save_predictor, train_predictor)
from vip3d.baselines.trackers import CenterPointTracker, Detections, KalmanTracker, TrackerConfig  # noqa: E402
from vip3d.data.ground_truth import GroundTruth  # noqa: E402
from vip3d.errors import UserError  # noqa: E402

#: per-frame cue vectors (indicator 4 | brake 2 | head 3) of a vehicle
V = {0: [0.2, 0.8, 0, 0, 0.7, 0.3, 0, 0, 0], 1: [0.9, 0.1, 0, 0, 0.5, 0.5, 0, 0, 0],
     3: [0.4, 0.6, 0, 0, 0.1, 0.9, 0, 0, 0]}


@pytest.fixture(scope="module")
def gt(tmp_path_factory):
    return GroundTruth(make_fake_nuscenes(tmp_path_factory.mktemp("cues") / "ds"))


def test_gt_cue_vectors_average_the_last_k_keyframes(gt):
    """Scene 0 at sample 3: car_ahead signals left, lit at even keyframes (0 and 2 of 0..3);
    truck_late brakes, annotated from sample 1 (3 frames); car_gap skips sample 2; ped's head
    (yaw 1.0 against a body yaw of pi/2: 0.57 rad right, under 0.65) looks ahead."""
    agents = {a.instance_token.split("_", 2)[2]: a for a in gt.agents("sample_0_3")}
    names = ["car_ahead", "truck_late", "car_gap", "ped", "parked"]
    four = dict(zip(names, gt_cue_vectors(gt.reader, [agents[n] for n in names], 4), strict=True))
    np.testing.assert_allclose(four["car_ahead"], [0.5, 0.5, 0, 0, 1, 0, 0, 0, 0])
    np.testing.assert_allclose(four["truck_late"], [1, 0, 0, 0, 0, 1, 0, 0, 0])
    np.testing.assert_allclose(four["car_gap"], [1, 0, 0, 0, 1, 0, 0, 0, 0])
    np.testing.assert_allclose(four["ped"], [0, 0, 0, 0, 0, 0, 1, 0, 0])
    # one keyframe: the dark phase at sample 3, lit at sample 2
    np.testing.assert_allclose(gt_cue_vectors(gt.reader, [agents["car_ahead"]], 1)[0], [1, 0, 0, 0, 1, 0, 0, 0, 0])
    lit = [a for a in gt.agents("sample_0_2") if a.instance_token.endswith("car_ahead")]
    np.testing.assert_allclose(gt_cue_vectors(gt.reader, lit, 1)[0], [0, 1, 0, 0, 1, 0, 0, 0, 0])


def test_gt_training_batch_carries_cues_only_with_cue_frames(gt, tmp_path):
    off = gt_training_batch(gt, "train", PredictorConfig(hidden_dim=16, num_modes=2))
    on = gt_training_batch(gt, "train", PredictorConfig(hidden_dim=16, num_modes=2, cue_frames=4))
    assert off.cues is None and on.cues.shape == (21, 9)
    for field in ("past", "attrs", "future"):
        assert torch.equal(getattr(off, field), getattr(on, field))
    # each attribute that applies sums to 1: 16 vehicles (lamps, brake), 5 pedestrian boxes (head)
    sums = torch.stack([on.cues[:, :4].sum(1), on.cues[:, 4:6].sum(1), on.cues[:, 6:].sum(1)], 1)
    vehicle = on.attrs[:, 0] == 1
    assert torch.allclose(sums[vehicle], torch.tensor([1.0, 1.0, 0.0])) and int(vehicle.sum()) == 16
    assert torch.allclose(sums[~vehicle], torch.tensor([0.0, 0.0, 1.0]))
    bare = GroundTruth(make_fake_nuscenes(tmp_path / "bare", num_scenes=1, num_samples=3, cues=False))
    with pytest.raises(UserError, match=r"simscenes_cues\.json: not found; a predictor with cue_frames 4"):
        gt_training_batch(bare, "train", PredictorConfig(cue_frames=4))


def _cue_detection(x: float, cue) -> Detections:
    return Detections(np.array([[x, 0.0, 0.5]]), np.ones((1, 3)), np.zeros(1), np.array([[2.0, 0.0]]),
                      np.array([0]), np.array([0.9]), cues=np.array([cue], dtype=float))


@pytest.mark.parametrize("tracker_cls", [KalmanTracker, CenterPointTracker])
def test_trackers_average_the_last_k_cue_vectors_skipping_misses(tracker_cls):
    """Frames 0, 1, (missed), 3: the last 3 frames are 1, the miss and 3, whose mean skips the miss."""
    tracker = tracker_cls(TrackerConfig(cue_frames=3))
    for k, x in enumerate([0.0, 1.0, None, 3.0]):
        det = _cue_detection(x, V[k]) if x is not None else Detections(
            np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0), np.zeros((0, 2)), np.zeros(0, int), np.zeros(0))
        tracks = tracker.step(det, 0.5 * k)
    assert len(tracks) == 1 and len(tracks[0].cues) == 3
    np.testing.assert_allclose(track_inputs(tracks, 4, cue_frames=3).cues[0], [0.65, 0.35, 0, 0, 0.3, 0.7, 0, 0, 0])
    np.testing.assert_allclose(track_inputs(tracks, 4, cue_frames=1).cues[0], V[3])
    assert track_inputs(tracks, 4).cues is None
    assert tracker_cls(TrackerConfig()).step(_cue_detection(0.0, V[0]), 0.0)[0].cues == []  # cue_frames 0: none kept


def _agents(n: int = 4, cues: bool = True) -> AgentBatch:
    g = torch.Generator().manual_seed(0)
    return AgentBatch(torch.randn(n, 4, 2, generator=g), torch.ones(n, 4, dtype=torch.bool),
                      torch.randn(n, 6, generator=g),
                      torch.zeros(n, 4, 10, 8), torch.zeros(n, 4, 10, dtype=torch.bool), None,
                      torch.randn(n, 12, 2, generator=g), torch.ones(n, 12, dtype=torch.bool),
                      torch.tensor([V[0]] * n, dtype=torch.float32) if cues else None)


def test_the_predictor_reads_its_cue_input():
    torch.manual_seed(0)
    model = TrajectoryPredictor(PredictorConfig(hidden_dim=16, num_modes=2, map_polylines=4, cue_frames=2)).eval()
    b = _agents()
    with torch.no_grad():
        traj, logits = model(b)
        traj2, logits2 = model(replace(b, cues=torch.tensor([V[3]] * 4, dtype=torch.float32)))
    assert (traj - traj2).abs().max() > 1e-4 and (logits - logits2).abs().max() > 1e-5
    with pytest.raises(ValueError, match="AgentBatch.cues is None"):
        model(_agents(cues=False))
    with pytest.raises(UserError, match="cue_frames 2 needs training agents with cue vectors"):
        train_predictor(_agents(cues=False), model.cfg, PredictorTrainConfig(steps=1))


def test_a_predictor_saved_before_cue_frames_loads_and_predicts_as_before(tmp_path):
    """An old file: its config has no cue_frames key and its weights no cue MLP."""
    torch.manual_seed(0)
    old = TrajectoryPredictor(PredictorConfig(hidden_dim=16, num_modes=2, map_polylines=4)).eval()
    assert not any(k.startswith("cue_mlp") for k in old.state_dict())
    config = {k: v for k, v in asdict(old.cfg).items() if k != "cue_frames"}
    torch.save({"kind": "vip3d-trajectory-predictor", "config": config, "model": old.state_dict(), "info": {}},
               tmp_path / "old.pt")
    again = load_predictor(tmp_path / "old.pt")
    assert again.cfg.cue_frames == 0 and again.cue_mlp is None
    b = _agents(cues=False)
    with torch.no_grad():
        assert all(torch.equal(x, y) for x, y in zip(old(b), again(b), strict=True))
        assert all(torch.equal(x, y) for x, y in zip(old(b), again(replace(b, cues=b.past[:, 0, :1].repeat(1, 9))),
                                                     strict=True))  # cues given to a cue-less predictor: unread


@pytest.fixture(scope="module")
def cue_setup(gt, tmp_path_factory):
    """Tiny untrained ViP3D checkpoints with and without a cue head (every query born) and a cue predictor."""
    from vip3d.config import CPU_TINY, to_dict
    from vip3d.model import build_model

    tmp = tmp_path_factory.mktemp("cue-pipeline")
    rules = replace(CPU_TINY.model.track_rules, birth_score=0.0, miss_score=0.0)
    ckpts = {}
    for cue_head in (False, True):
        cfg = replace(CPU_TINY, model=replace(CPU_TINY.model, track_rules=rules,
                                              head=replace(CPU_TINY.model.head, cue_head=cue_head)))
        torch.manual_seed(0)
        ckpts[cue_head] = tmp / f"checkpoint-cues{int(cue_head)}.pt"
        torch.save({"model": build_model(cfg.model).state_dict(), "config": to_dict(cfg)}, ckpts[cue_head])
    pcfg = PredictorConfig(hidden_dim=16, num_modes=2, cue_frames=3)
    pred, _ = train_predictor(gt_training_batch(gt, "train", pcfg), pcfg, PredictorTrainConfig(steps=5, batch_size=8))
    save_predictor(tmp / "cues.pt", pred)
    return gt.reader.root, ckpts, tmp


def test_the_traditional_pipeline_feeds_tracked_cue_probabilities(cue_setup, monkeypatch):
    """traditional-kf on a cue-head checkpoint: each track's averaged cue-head probabilities reach the
    predictor (per vehicle lamps and brake sum to 1, no head; per pedestrian the head alone)."""
    import vip3d.baselines.pipelines as pipelines
    from vip3d.predict import PredictRun, predict

    root, ckpts, tmp = cue_setup
    seen, real = [], pipelines.predict_trajectories
    monkeypatch.setattr(pipelines, "predict_trajectories", lambda p, inputs, *a, **k: seen.append(inputs) or
                        real(p, inputs, *a, **k))
    predict(PredictRun(ckpts[True], root, tmp / "kf.json", method="traditional-kf", predictor=tmp / "cues.pt",
                       progress=False))
    assert len(json.loads((tmp / "kf.json").read_text())["results"]) == 6 and seen
    cues = np.concatenate([s.cues for s in seen])
    labels = np.concatenate([s.labels for s in seen])
    sums = np.stack([cues[:, :4].sum(1), cues[:, 4:6].sum(1), cues[:, 6:].sum(1)], 1)
    np.testing.assert_allclose(sums, np.where(labels[:, None] == 0, [1.0, 1.0, 0.0], [0.0, 0.0, 1.0]), atol=1e-9)


def test_cue_predictor_errors_name_the_files(cue_setup, capsys):
    from vip3d.cli import main

    root, ckpts, tmp = cue_setup
    args = ["predict", "--data", str(root), "--out", str(tmp / "x.json"), "--predictor", str(tmp / "cues.pt"),
            "--no-progress"]
    assert main(args + ["--checkpoint", str(ckpts[False]), "--method", "traditional-kf"]) == 2
    assert capsys.readouterr().err.splitlines() == [
        f"vip3d predict: error: {tmp / 'cues.pt'}: the predictor reads cues (cue_frames 3) but the head of "
        f"{ckpts[False]} has no cue head (HeadConfig.cue_head)"]
    assert main(args + ["--checkpoint", str(ckpts[True]), "--method", "trajectories"]) == 2
    assert "method 'trajectories' reads no cues" in capsys.readouterr().err
