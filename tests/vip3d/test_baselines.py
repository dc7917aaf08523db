"""Box trackers, agent-frame inputs and the trajectory-only predictor, on hand-built cases."""
import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

sys.path.insert(0, str(Path(__file__).parent))

from vip3d.baselines.inputs import build_agent_batch, to_agent, to_global  # noqa: E402
from vip3d.baselines.predictor import (AgentBatch, PredictorConfig, PredictorTrainConfig,  # noqa: E402
                                       load_predictor, save_predictor, train_predictor)
from vip3d.baselines.trackers import CenterPointTracker, Detections, KalmanTracker, TrackerConfig  # noqa: E402


def D(xs, labels=None, scores=None, vel=None):
    """Detections on the x axis."""
    n = len(xs)
    return Detections(np.array([[x, 0.0, 0.5] for x in xs]).reshape(-1, 3), np.ones((n, 3)), np.zeros(n),
                      np.array(vel if vel is not None else [[2.0, 0.0]] * n, float).reshape(-1, 2),
                      np.array(labels if labels is not None else [0] * n), np.array(scores or [0.9] * n))


def test_kalman_follows_constant_velocity_and_survives_a_miss():
    kf = KalmanTracker()
    ids = []
    for k, x in enumerate([0.0, 1.0, None, 3.0, 4.0]):  # 2 m/s at 2 Hz, missed at frame 2
        out = kf.step(D([] if x is None else [x]), 0.5 * k)
        ids.append([t.track_id for t in out])
        if x is not None:
            assert out[0].xyz[0] == pytest.approx(x)
    assert ids == [[0], [0], [], [0], [0]]
    hist = kf.tracks[0].history
    assert np.isnan(hist[-2]).all() and hist[-1] == pytest.approx([3.0, 0.0])  # frame 2 missed, frame 3 seen


def test_kalman_gain_by_hand():
    # prior P = diag(r^2, r^2, 4, 4), r = 0.5, q = 2, dt = 0.5:
    # P'_xx = 0.25 + dt^2 * 4 + q^2 dt^4 / 4 = 1.3125; gain = 1.3125 / (1.3125 + 0.25) = 0.84
    kf = KalmanTracker()
    kf.step(D([0.0]), 0.0)
    out = kf.step(D([2.0]), 0.5)  # predicted at 1.0, measured at 2.0
    assert out[0].xyz[0] == pytest.approx(1.0 + 0.84)


def test_birth_min_score_death_and_class_gating():
    cfg = TrackerConfig(max_misses=2)
    kf = KalmanTracker(cfg)
    assert kf.step(D([0.0], scores=[0.3]), 0.0) == []  # below min_score: ignored
    assert kf.step(D([0.0], scores=[0.38]), 0.5) == []  # above min_score, below birth: no track
    assert [t.track_id for t in kf.step(D([0.0]), 1.0)] == [0]
    out = kf.step(D([1.0], labels=[1]), 1.5)  # a pedestrian where the car should be: new track
    assert [t.track_id for t in out] == [1]
    kf.step(D([]), 2.0)
    assert [t.track_id for t in kf.tracks] == [1]  # the car missed twice (max_misses 2): gone
    kf.step(D([]), 2.5)
    assert kf.tracks == []  # now the pedestrian too


def test_centerpoint_moves_detections_back_by_their_velocity():
    cp = CenterPointTracker()
    cp.step(D([0.0], vel=[[8.0, 0.0]]), 0.0)
    out = cp.step(D([5.0], vel=[[8.0, 0.0]]), 0.5)  # 5 - 8 * 0.5 = 1 m from the track: matched
    assert [t.track_id for t in out] == [0]
    out = cp.step(D([15.0], vel=[[0.0, 0.0]]), 1.0)  # 10 m away and not moving back: a new track
    assert [t.track_id for t in out] == [1]


def test_centerpoint_greedy_by_score():
    cp = CenterPointTracker()
    cp.step(D([0.0], vel=[[0.0, 0.0]]), 0.0)
    out = cp.step(D([0.5, 0.2], scores=[0.95, 0.38], vel=[[0.0, 0.0]] * 2), 0.5)
    by_id = {t.track_id: t.xyz[0] for t in out}
    assert by_id[0] == pytest.approx(0.5)  # the higher score takes the track though farther away
    assert set(by_id) == {0}  # 0.38 < birth_score: the other detection starts nothing


def test_agent_frame_round_trip():
    xy, yaw = np.array([10.0, 5.0]), math.pi / 2
    assert to_agent(np.array([10.0, 7.0]), xy, yaw) == pytest.approx([2.0, 0.0])
    back = to_global(np.array([[[[2.0, 0.0]]]]), xy[None], np.array([yaw]))
    assert back[0, 0, 0] == pytest.approx([10.0, 7.0])


def test_build_agent_batch_past_and_future_in_agent_frame():
    cfg = PredictorConfig(past_steps=3, future_steps=2)
    past = np.array([[[np.nan, np.nan], [10.0, 4.0], [10.0, 4.5]]])  # heading +y: 1 m and 0.5 m behind
    b = build_agent_batch(cfg, None, np.array([[10.0, 5.0]]), np.array([math.pi / 2]), np.array([0]),
                          np.array([[2.0, 4.0, 1.5]]), np.array([[0.0, 3.0]]), past,
                          future_xy=np.array([[[10.0, 6.0], [10.0, 7.0]]]), future_valid=np.array([[True, True]]))
    assert b.past_valid.tolist() == [[False, True, True]]
    np.testing.assert_allclose(b.past[0, 1:].numpy(), [[-1.0, 0.0], [-0.5, 0.0]], atol=1e-6)
    assert b.attrs[0].tolist() == pytest.approx([1.0, 0.0, 2.0, 4.0, 3.0, 0.0])
    np.testing.assert_allclose(b.future[0].numpy(), [[1.0, 0.0], [2.0, 0.0]], atol=1e-6)


def test_motion_yaws_follow_the_track_or_keep_the_box_yaw():
    from vip3d.baselines.inputs import motion_yaws

    nan = [np.nan, np.nan]
    past = np.array([[[0.0, 0.0], [0.0, 1.0], [0.0, 2.0]],   # 1 m per 0.5 s step to +y: 2 m/s
                     [nan, [-3.0, 0.0], [-1.5, 0.0]],         # oldest known 2 steps back, 3 m to +x
                     [[0.0, 0.0], nan, nan],                   # 3 steps, 0.6 m: 0.4 m/s < 0.5, box yaw
                     [nan, nan, nan]])                         # no past: box yaw
    xy = np.array([[0.0, 3.0], [0.0, 0.0], [0.6, 0.0], [5.0, 5.0]])
    box = np.array([1.0, 2.0, 3.0, -1.0])
    out = motion_yaws(xy, past, box, step_s=0.5)
    assert out == pytest.approx([math.pi / 2, 0.0, 3.0, -1.0])
    # the speed threshold scales with the time the displacement took: 0.6 m in 1.5 s passes at 0.3 m/s
    assert motion_yaws(xy[2:3], past[2:3], box[2:3], 0.5, min_speed_mps=0.3) == pytest.approx([0.0])
    assert motion_yaws(np.zeros((0, 2)), np.zeros((0, 3, 2)), np.zeros(0), 0.5).shape == (0,)


def _straight_agents(n=64, seed=0):
    rng = np.random.default_rng(seed)
    v = rng.uniform(0.0, 10.0, n)
    t_past = np.arange(-4, 0) * 0.5
    t_fut = np.arange(1, 13) * 0.5
    past = np.stack([v[:, None] * t_past, np.zeros((n, 4))], -1)
    fut = np.stack([v[:, None] * t_fut, np.zeros((n, 12))], -1)
    f32 = lambda x: torch.tensor(x, dtype=torch.float32)  # noqa: E731
    attrs = np.stack([np.ones(n), np.zeros(n), np.full(n, 2.0), np.full(n, 4.5), v, np.zeros(n)], -1)
    return AgentBatch(f32(past), torch.ones(n, 4, dtype=torch.bool), f32(attrs), torch.zeros(n, 4, 10, 8),
                      torch.zeros(n, 4, 10, dtype=torch.bool), None, f32(fut), torch.ones(n, 12, dtype=torch.bool))


def test_predictor_learns_constant_velocity(tmp_path):
    torch.set_num_threads(1)
    data = _straight_agents()
    cfg = PredictorConfig(hidden_dim=32, num_modes=2, map_polylines=4)
    model, info = train_predictor(data, cfg, PredictorTrainConfig(steps=300, batch_size=64, lr=3e-3))
    with torch.no_grad():
        traj, _ = model(data)
    min_ade = torch.linalg.norm(traj - data.future[:, None], dim=-1).mean(-1).min(-1).values.mean()
    # standing still would be off by v * 3.25 s on average ~ 16 m; a learned constant velocity is close
    assert float(min_ade) < 1.5
    save_predictor(tmp_path / "p.pt", model, info)
    again = load_predictor(tmp_path / "p.pt")
    with torch.no_grad():
        assert torch.allclose(again(data)[0], traj)


@pytest.fixture(scope="module")
def baseline_setup(tmp_path_factory):
    """Tiny untrained ViP3D (every query born) + GT-trained and track-trained predictors on the fake dataset."""
    from dataclasses import replace

    from fake_nuscenes import make_fake_nuscenes

    from vip3d.baselines.inputs import gt_training_batch
    from vip3d.baselines.pipelines import tracked_training_batch
    from vip3d.config import CPU_TINY, to_dict
    from vip3d.data.ground_truth import GroundTruth
    from vip3d.model import build_model

    tmp = tmp_path_factory.mktemp("baselines")
    root = make_fake_nuscenes(tmp / "ds")
    cfg = replace(CPU_TINY, model=replace(CPU_TINY.model, track_rules=replace(CPU_TINY.model.track_rules, birth_score=0.0,
                                                                           miss_score=0.0)))
    torch.manual_seed(0)
    model = build_model(cfg.model)
    ckpt = tmp / "checkpoint.pt"
    torch.save({"model": model.state_dict(), "config": to_dict(cfg)}, ckpt)
    gt = GroundTruth(root)
    pcfg = PredictorConfig(hidden_dim=16, num_modes=2)
    data = gt_training_batch(gt, "train", pcfg)
    pred, _ = train_predictor(data, pcfg, PredictorTrainConfig(steps=5, batch_size=8))
    save_predictor(tmp / "traditional.pt", pred)
    qcfg = PredictorConfig(hidden_dim=16, num_modes=2, query_dim=cfg.model.head.hidden_dim)
    # an untrained model tracks nothing within 2 m of an agent: match generously to get data
    qdata = tracked_training_batch(model.eval(), cfg, gt.reader, gt, "train", qcfg, use_queries=True,
                                   match_threshold_m=60.0)
    qpred, _ = train_predictor(qdata, qcfg, PredictorTrainConfig(steps=5, batch_size=8))
    save_predictor(tmp / "queries.pt", qpred)
    return root, ckpt, tmp, data, qdata


def test_gt_training_batch_counts(baseline_setup):
    _, _, _, data, qdata = baseline_setup
    # train split = scene 0, 6 samples: every vehicle/pedestrian annotation with a next one
    # (car_ahead 5, ped 5, parked 5, truck_late 2, car_gap 4: it skips sample 2, still has a future at 1)
    assert len(data) == 21
    assert qdata.query is not None and qdata.query.shape[1] == 32 and len(qdata) > 0


def test_tracks_without_queries_are_the_tracks_with_queries_less_the_queries(baseline_setup):
    """`vip3d experiments` trains both Table 2 predictors on one run over the train split."""
    from vip3d.baselines.pipelines import tracked_training_batch
    from vip3d.checkpoint import load_checkpoint
    from vip3d.data.ground_truth import GroundTruth

    root, ckpt, _, _, qdata = baseline_setup
    model, cfg = load_checkpoint(ckpt)
    gt = GroundTruth(root)
    data = tracked_training_batch(model.eval(), cfg, gt.reader, gt, "train", PredictorConfig(hidden_dim=16, num_modes=2),
                                  use_queries=False, match_threshold_m=60.0)
    assert data.query is None and len(data) == len(qdata) > 0
    for field in ("past", "past_valid", "attrs", "map", "map_valid", "future", "future_valid"):
        assert torch.equal(getattr(data, field), getattr(qdata, field)), field


def test_traditional_pipelines_sharing_detections_run_the_detector_once_per_frame(baseline_setup, monkeypatch):
    """`vip3d experiments` runs 5 traditional evaluations on one checkpoint; with a shared dict its
    detector runs once per frame, and every pipeline's results are those it gives on its own."""
    import vip3d.baselines.pipelines as pipelines
    from vip3d.predict import PredictRun, predict

    root, ckpt, tmp, _, _ = baseline_setup
    calls = []
    real = pipelines.detect
    monkeypatch.setattr(pipelines, "detect", lambda *a, **k: calls.append(a[1].sample_token[0]) or real(*a, **k))
    memo = {}
    for method in ("traditional-kf", "traditional-centerpoint"):
        alone, shared = tmp / f"{method}-alone.json", tmp / f"{method}-shared.json"
        for out, dets in ((alone, None), (shared, memo)):
            predict(PredictRun(ckpt, root, out, method=method, predictor=tmp / "traditional.pt", progress=False,
                               detections=dets))
        assert json.loads(alone.read_text())["results"] == json.loads(shared.read_text())["results"]
    # alone twice (6 val frames each), shared once: the second shared run read every frame from the dict
    assert len(calls) == 18 and sorted(memo) == sorted(set(calls)) and len(memo) == 6


@pytest.mark.parametrize("method,predictor", [("traditional-kf", "traditional.pt"),
                                              ("traditional-centerpoint", "traditional.pt"),
                                              ("trajectories+queries", "queries.pt")])
def test_baseline_methods_run_through_predict_and_eval(baseline_setup, method, predictor):
    from vip3d.cli import main

    root, ckpt, tmp, _, _ = baseline_setup
    out = tmp / f"{method}.json"
    assert main(["predict", "--checkpoint", str(ckpt), "--data", str(root), "--out", str(out), "--method", method,
                 "--predictor", str(tmp / predictor), "--no-progress"]) == 0
    data = json.loads(out.read_text())
    assert data["meta"]["method"] == method and len(data["results"]) == 6
    boxes = [b for recs in data["results"].values() for b in recs]
    assert boxes and all(np.array(b["trajectories"]).shape == (2, 12, 2) for b in boxes)
    metrics = tmp / f"{method}-metrics.json"
    assert main(["eval", "--results", str(out), "--data", str(root), "--future-steps", "2", "--no-progress",
                 "--out", str(metrics)]) == 0
    m = json.loads(metrics.read_text())
    # the evaluation of these results: the val scene's 6 samples, 4 with a 2-step horizon, its 10 vehicles /
    # 4 pedestrians with a full future; every box of the file counted once at those 4 samples or not at all
    assert (m["meta"]["num_samples"], m["meta"]["num_samples_prediction"]) == (6, 4)
    counts = {c: m["per_class"][c]["counts"] for c in ("vehicle", "pedestrian")}
    assert (counts["vehicle"]["num_gt"], counts["pedestrian"]["num_gt"]) == (10, 4)
    assert 0 < sum(k["num_pred"] for k in counts.values()) <= len(boxes)
    for c, k in counts.items():  # EPA from its own counts, as the paper defines it
        epa = k["num_hit"] / k["num_gt"] - 0.5 * k["num_fp"] / k["num_gt_all"]
        assert m["per_class"][c]["EPA"] == pytest.approx(epa) and k["num_fp"] <= k["num_pred"]


def test_query_predictor_with_the_wrong_method_is_a_user_error(baseline_setup, capsys):
    from vip3d.cli import main

    root, ckpt, tmp, _, _ = baseline_setup
    rc = main(["predict", "--checkpoint", str(ckpt), "--data", str(root), "--out", str(tmp / "x.json"),
               "--method", "trajectories", "--predictor", str(tmp / "queries.pt"), "--no-progress"])
    assert rc == 2
    assert capsys.readouterr().err.splitlines() == [
        f"vip3d predict: error: {tmp / 'queries.pt'}: method 'trajectories' needs a predictor without query inputs"]


def test_track_scores_set_the_traditional_trackers_thresholds(baseline_setup):
    """--track-scores BIRTH MIN reach the Kalman tracker (default: the checkpoint's birth / miss
    scores, 0 here: every query born); at 1.0 / 1.0 nothing is ever reported; bad values and
    other methods are user errors."""
    from vip3d.cli import main
    from vip3d.errors import UserError
    from vip3d.predict import PredictRun

    root, ckpt, tmp, _, _ = baseline_setup
    args = ["predict", "--checkpoint", str(ckpt), "--data", str(root), "--method", "traditional-kf",
            "--predictor", str(tmp / "traditional.pt"), "--no-progress"]
    counts = {}
    for scores in ([], ["1.0", "1.0"]):
        out = tmp / f"kf{len(scores)}.json"
        assert main(args + ["--out", str(out)] + (["--track-scores", *scores] if scores else [])) == 0
        counts[len(scores)] = sum(len(r) for r in json.loads(out.read_text())["results"].values())
    assert counts[0] > 0 and counts[2] == 0
    with pytest.raises(UserError, match="0 <= MIN <= BIRTH <= 1"):
        PredictRun(ckpt, root, tmp / "x.json", method="traditional-kf", predictor=tmp / "traditional.pt",
                   track_scores=(0.3, 0.5))
    with pytest.raises(UserError, match="not method 'vip3d'"):
        PredictRun(ckpt, root, tmp / "x.json", method="vip3d", track_scores=(0.5, 0.3))


def test_frame_heading_motion_turns_the_traditional_predictor_frame_only(baseline_setup):
    """--frame-heading motion: the same tracks and boxes (yaw included), other trajectories where a track
    moved; recorded in the results' meta; other methods and values are user errors."""
    from vip3d.cli import main
    from vip3d.errors import UserError
    from vip3d.predict import PredictRun

    root, ckpt, tmp, _, _ = baseline_setup
    args = ["predict", "--checkpoint", str(ckpt), "--data", str(root), "--method", "traditional-kf",
            "--predictor", str(tmp / "traditional.pt"), "--no-progress", "--split", "train"]
    runs = {}
    for heading in ("box", "motion"):
        out = tmp / f"heading-{heading}.json"
        assert main(args + ["--out", str(out), "--frame-heading", heading]) == 0
        runs[heading] = json.loads(out.read_text())
    assert runs["motion"]["meta"]["frame_heading"] == "motion" and "frame_heading" not in runs["box"]["meta"]
    pairs = [(a, b) for tok in runs["box"]["results"]
             for a, b in zip(runs["box"]["results"][tok], runs["motion"]["results"][tok], strict=True)]
    assert pairs
    for a, b in pairs:
        assert (a["tracking_id"], a["translation"], a["rotation"]) == (b["tracking_id"], b["translation"], b["rotation"])
    turned = [not np.allclose(a["trajectories"], b["trajectories"]) for a, b in pairs]
    assert any(turned) and not all(turned)  # tracks that moved (the untrained model's jump) and first frames
    with pytest.raises(UserError, match="not method 'trajectories'"):
        PredictRun(ckpt, root, tmp / "x.json", method="trajectories", predictor=tmp / "queries.pt",
                   frame_heading="motion")
    with pytest.raises(UserError, match="box or motion"):
        PredictRun(ckpt, root, tmp / "x.json", method="traditional-kf", predictor=tmp / "traditional.pt",
                   frame_heading="velocity")
