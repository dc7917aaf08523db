"""`simscenes generate` end to end on the real world and renderer: devkit, validity, projection,
determinism, resume after a kill, config mismatch, no overlapping boxes."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import numpy as np
import pytest
import shapely

from simscenes.errors import UserError
from simscenes.generate import GenerateConfig, generate_dataset, keyframe_override, scene_name
from simscenes.validate import validate_dataset

SCENES, KEYFRAMES, SEED, SCALE = 2, 3, 11, 0.25
CLI = ["--scenes", str(SCENES), "--seed", str(SEED), "--preset", "mini", "--keyframes", str(KEYFRAMES),
       "--camera-scale", str(SCALE), "--no-progress"]


def _config(out: Path) -> GenerateConfig:
    return GenerateConfig(out_dir=out, scenes=SCENES, seed=SEED, preset="mini", rig_scale=SCALE,
                          world_overrides=keyframe_override("mini", KEYFRAMES), progress=False)


def _tree(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("gen") / "ds"
    summary = generate_dataset(_config(root))
    return root, summary


def test_generated_dataset_is_valid(dataset):
    root, summary = dataset
    assert summary["generated"] == [0, 1] and summary["counts"]["scene"] == 2
    assert summary["counts"]["sample"] == SCENES * KEYFRAMES
    assert validate_dataset(root).problems == []
    assert not (root / ".simscenes" / "staging").exists() or not any((root / ".simscenes" / "staging").iterdir())
    gen = json.loads((root / "v1.0-mini" / "simscenes_generator.json").read_text())
    assert gen["preset"] == "mini" and gen["seed"] == SEED and gen["hide_cues"] is False
    assert gen["config"]["world"]["num_keyframes"] == KEYFRAMES
    splits = json.loads((root / "v1.0-mini" / "simscenes_splits.json").read_text())
    assert sorted(splits["train"] + splits["val"]) == ["scene-0000", "scene-0001"]


def test_devkit_opens_and_boxes_cover_instance_pixels(dataset):
    """Every instance mask seen in a camera lies inside its annotation's projected box."""
    from nuscenes.nuscenes import NuScenes
    from nuscenes.utils.geometry_utils import view_points

    from simscenes.generate import _renderer, _town_for_scene, scene_seed, world_config
    from simscenes.scene import simulate_scene
    from simscenes.writer.tokens import make_token

    root, _ = dataset
    nusc = NuScenes(version="v1.0-mini", dataroot=str(root), verbose=False)
    assert len(nusc.scene) == SCENES and len(nusc.sample) == SCENES * KEYFRAMES
    assert len(nusc.sample_annotation) > 0
    wcfg = world_config(_config(root))
    renderer = _renderer(SCALE)
    checked = 0
    for index, scene in enumerate(nusc.scene):
        seed = scene_seed(SEED, index)
        record = simulate_scene(wcfg, _town_for_scene(wcfg, SEED, index), seed)
        kf = record.keyframes[1]
        visuals = {a.visual.instance_id: a.visual for k in record.keyframes for a in k.agents}
        renderer.set_scene(record.static_world, [visuals[i] for i in sorted(visuals)])
        frames = renderer.render(kf.T_global_ego, [a.visual for a in kf.agents])
        sample = nusc.get("sample", nusc.get("sample", scene["first_sample_token"])["next"])
        for frame in frames:
            _path, boxes, K = nusc.get_sample_data(sample["data"][frame.name])
            by_token = {b.token: b for b in boxes}
            for iid in np.unique(frame.instance):
                if iid == 0 or (frame.instance == iid).sum() < 10:
                    continue
                ann_token = make_token(f"{scene_name(index)}:{seed}", "sample_annotation", int(iid), 1)
                if ann_token not in nusc._token2ind["sample_annotation"]:
                    continue  # beyond the annotation range
                box = by_token.get(ann_token)
                assert box is not None, f"instance {iid} seen in {frame.name} has no box there"
                uv = view_points(box.corners(), K, normalize=True)[:2]
                vs, us = np.nonzero(frame.instance == iid)
                inside = ((us >= uv[0].min() - 1) & (us <= uv[0].max() + 1) &
                          (vs >= uv[1].min() - 1) & (vs <= uv[1].max() + 1))
                assert inside.mean() > 0.98, f"instance {iid} in {frame.name}: {inside.mean():.2f} inside its box"
                checked += 1
    assert checked >= 5


def test_render_sample_data_writes_an_image(dataset, tmp_path):
    from nuscenes.nuscenes import NuScenes

    root, _ = dataset
    nusc = NuScenes(version="v1.0-mini", dataroot=str(root), verbose=False)
    sample = nusc.sample[0]
    out = tmp_path / "front.png"
    nusc.render_sample_data(sample["data"]["CAM_FRONT"], out_path=str(out), verbose=False)
    assert out.stat().st_size > 5000


def test_no_box_overlaps(dataset):
    root, _ = dataset
    anns = json.loads((root / "v1.0-mini" / "sample_annotation.json").read_text())
    by_sample: dict[str, list] = {}
    for a in anns:
        w, l, _h = a["size"]
        qw, _, _, qz = a["rotation"]
        yaw = 2 * np.arctan2(qz, qw)
        c, s = np.cos(yaw), np.sin(yaw)
        corners = [(a["translation"][0] + c * dx - s * dy, a["translation"][1] + s * dx + c * dy)
                   for dx, dy in ((l / 2, w / 2), (-l / 2, w / 2), (-l / 2, -w / 2), (l / 2, -w / 2))]
        by_sample.setdefault(a["sample_token"], []).append(shapely.Polygon(corners))
    for polys in by_sample.values():
        for i in range(len(polys)):
            for j in range(i + 1, len(polys)):
                assert polys[i].intersection(polys[j]).area < 1e-6


def test_same_command_twice_is_byte_identical(dataset, tmp_path):
    root, _ = dataset
    other = tmp_path / "again"
    generate_dataset(_config(other))
    assert _tree(other) == _tree(root)


def test_resume_after_kill_matches_uninterrupted_run(dataset, tmp_path):
    root, _ = dataset
    out = tmp_path / "killed"
    env = dict(os.environ, PYOPENGL_PLATFORM="osmesa")
    proc = subprocess.Popen([sys.executable, "-m", "simscenes.cli", "generate", "--out", str(out), *CLI],
                            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    first = out / ".simscenes" / "scenes" / f"{scene_name(0)}.json"
    deadline = time.time() + 120
    while not first.exists() and proc.poll() is None and time.time() < deadline:
        time.sleep(0.05)
    proc.kill()
    proc.wait()
    assert first.exists(), "the first scene was never finished"
    assert not (out / "v1.0-mini" / "scene.json").exists(), "killed too late: the run had finished"
    summary = generate_dataset(_config(out))
    assert summary["skipped"] == 1 and summary["generated"] == [1]
    assert _tree(out) == _tree(root)


def _proc_stat(pid: int) -> list[str] | None:
    """Fields of /proc/PID/stat after the command name (state first), None if there is no such process."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None


def _pool_workers(parent: int) -> list[int]:
    """Pids of the multiprocessing spawn workers whose parent is `parent`."""
    pids = []
    for d in Path("/proc").iterdir():
        stat = _proc_stat(int(d.name)) if d.name.isdigit() else None
        if stat is not None and int(stat[1]) == parent:
            try:
                if b"spawn_main" in (d / "cmdline").read_bytes():
                    pids.append(int(d.name))
            except OSError:
                pass
    return pids


def _alive(pid: int) -> bool:
    stat = _proc_stat(pid)
    return stat is not None and stat[0] != "Z"


def test_kill_with_two_workers_kills_the_workers_and_the_rerun_matches(dataset, tmp_path):
    """kill -9 of `generate --workers 2` while both workers are mid-scene: the workers die with it (an
    orphan moving files in races the rerun's cleanup and lost 147 files), the rerun gives the bytes
    of an uninterrupted run."""
    root, _ = dataset
    out = tmp_path / "killed2"
    env = dict(os.environ, PYOPENGL_PLATFORM="osmesa", OMP_NUM_THREADS="1")
    proc = subprocess.Popen([sys.executable, "-m", "simscenes.cli", "generate", "--out", str(out), *CLI,
                             "--workers", "2"], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    staging = out / ".simscenes" / "staging"
    deadline = time.time() + 120
    while (proc.poll() is None and time.time() < deadline and
           len(list(staging.glob("scene-*"))) < 2):  # both workers inside a scene (simulating first)
        time.sleep(0.05)
    workers = _pool_workers(proc.pid)
    proc.kill()
    proc.wait()
    assert len(workers) == 2, "killed too late: two workers were not both inside a scene"
    assert not list((out / ".simscenes" / "scenes").glob("*.json")), "killed too late: a scene was finished"
    time.sleep(0.5)
    assert [p for p in workers if _alive(p)] == [], "pool workers outlived their killed parent"
    summary = generate_dataset(_config(out))
    assert summary["generated"] == [0, 1]
    assert _tree(out) == _tree(root)


def test_resume_regenerates_a_finished_scene_with_a_missing_file(dataset, tmp_path):
    """A finished mark lists the scene's files: a resume does not trust it when one is gone."""
    import shutil

    root, _ = dataset
    out = tmp_path / "lost"
    shutil.copytree(root, out)
    lost = sorted(out.glob("samples/CAM_BACK/scene-0001__*.jpg"))[1]
    mark = json.loads((out / ".simscenes" / "scenes" / "scene-0001.json").read_text())
    assert mark.get("files", {}).get(str(lost.relative_to(out))) == lost.stat().st_size
    lost.unlink()
    summary = generate_dataset(_config(out))
    assert summary["generated"] == [1] and summary["skipped"] == 1
    assert _tree(out) == _tree(root)


def test_rerun_removes_a_killed_runs_temp_files_and_staging(dataset, tmp_path):
    """A kill while a table was being written leaves `.NAME.tmpPID`; the next run removes it (and the
    staging folders of dead processes), and a live process's temp file and staging folder are left alone."""
    import shutil

    root, _ = dataset
    out = tmp_path / "stray"
    shutil.copytree(root, out)
    dead_pid = 4194305  # above Linux's largest pid_max: no such process
    stray = [out / "v1.0-mini" / f".sample_annotation.json.tmp{dead_pid}",
             out / ".simscenes" / "scenes" / f".scene-0000.json.tmp{dead_pid}",
             out / "maps" / f".x.png.tmp{dead_pid}",
             out / ".simscenes" / "staging" / f"scene-0001.{dead_pid}" / "samples" / "CAM_FRONT" / "a.jpg"]
    for path in stray:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(b'[{"tok')
    stray.append(out / ".simscenes" / "staging" / "scene-0000" / "a.jpg")  # an older generator's staging
    stray[-1].parent.mkdir(parents=True)
    stray[-1].write_bytes(b"x")
    live = [out / "v1.0-mini" / f".scene.json.tmp{os.getppid()}",  # a live process's (pytest's parent)
            out / ".simscenes" / "staging" / f"scene-0001.{os.getppid()}" / "a.jpg"]
    for path in live:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(b"[")
    summary = generate_dataset(_config(out))
    assert summary["generated"] == [] and summary["skipped"] == 2
    assert not any(p.exists() for p in stray) and all(p.read_bytes() == b"[" for p in live)
    live[0].unlink()
    shutil.rmtree(live[1].parent.parent)
    assert _tree(out) == _tree(root)


def test_a_second_live_run_into_the_same_folder_is_one_line(dataset, capsys):
    from simscenes.cli import main
    from simscenes.run_safety import DatasetLock

    root, _ = dataset
    before = _tree(root)
    with DatasetLock(root / ".simscenes", root):  # another open file: flock conflicts within one process too
        assert main(["generate", "--out", str(root), *CLI]) == 2
    assert capsys.readouterr().err.splitlines() == [
        f"simscenes generate: error: {root} is being written by another simscenes generate (it holds "
        f"{root / '.simscenes' / 'generate.lock'}); wait for it to finish or use another --out"]
    assert _tree(root) == before


def test_an_orphaned_worker_never_commits(tmp_path, monkeypatch):
    from simscenes import run_safety
    from simscenes.generate import _commit

    staging = tmp_path / "ds" / ".simscenes" / "staging" / "scene-0000.1"
    (staging / "samples").mkdir(parents=True)
    (staging / "samples" / "a.jpg").write_bytes(b"jpg")
    monkeypatch.setattr(run_safety, "_PARENT_PID", os.getppid() + 1)  # "the parent" is not ours
    with pytest.raises(run_safety.ParentGone, match="scene-0000: the generate process is gone"):
        _commit(staging, tmp_path / "ds", "scene-0000", b"{}")
    assert (staging / "samples" / "a.jpg").read_bytes() == b"jpg"
    assert not (tmp_path / "ds" / "samples").exists() and not (tmp_path / "ds" / ".simscenes" / "scenes").exists()


def test_a_full_disk_in_a_scene_is_one_line_and_keeps_the_finished_ones(dataset, tmp_path, monkeypatch, capsys):
    """ENOSPC on scene-0002's first file (a plain write, no file name in the error): one line naming
    the file, the two finished scenes and the tables as they were, no staging left; with space back
    the same command finishes. (Simulated; the project runs as root.)"""
    import errno
    import shutil

    from simscenes.cli import main

    root, _ = dataset
    out = tmp_path / "full"
    shutil.copytree(root, out)
    before = _tree(out)
    real_write = Path.write_bytes

    def disk_full(self, data):
        if "/staging/scene-0002." in str(self):
            with open(self, "wb"):  # a real write creates the file, then fails
                pass
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real_write(self, data)

    monkeypatch.setattr(Path, "write_bytes", disk_full)
    args = ["generate", "--out", str(out), *CLI]
    args[args.index("--scenes") + 1] = "3"
    assert main(args) == 2
    [line] = capsys.readouterr().err.splitlines()
    staged = f"{out}/.simscenes/staging/scene-0002.{os.getpid()}/samples/CAM_FRONT/"
    assert line.startswith(f"simscenes generate: error: cannot write {staged}scene-0002__CAM_FRONT__")
    assert line.endswith(".jpg: No space left on device (free some space, then run the same command again; "
                         "what was finished is kept)")
    assert _tree(out) == before
    monkeypatch.setattr(Path, "write_bytes", real_write)
    assert main(args) == 0
    assert json.loads((out / "v1.0-mini" / "scene.json").read_text())[2]["name"] == "scene-0002"


def test_hide_cues_changes_pixels_only(dataset, tmp_path):
    """Cues hidden: same behaviour, same annotations and cue ground truth; a new config hash; the images
    of the scene whose annotated agents show brake lights and heads change. (Scene-0000's change too,
    from agents beyond the 60 m annotation range: a braking car, pedestrians' heads.)"""
    root, _ = dataset
    out = tmp_path / "hidden"
    generate_dataset(GenerateConfig(out_dir=out, scenes=SCENES, seed=SEED, preset="mini", rig_scale=SCALE,
                                    hide_cues=True, world_overrides=keyframe_override("mini", KEYFRAMES),
                                    progress=False))
    for name in ("scene-0000", "scene-0001"):
        part = lambda r: json.loads((r / ".simscenes" / "scenes" / f"{name}.json").read_text())  # noqa: E731
        shown, hidden = part(root), part(out)
        assert shown["config_hash"] != hidden["config_hash"]
        for table in ("sample", "sample_annotation", "instance", "ego_pose", "simscenes_cues", "simscenes_intents"):
            assert shown["tables"][table] == hidden["tables"][table], (name, table)
        cues = shown["tables"]["simscenes_cues"]
        shows = any(c["indicator_lit"] or c["brake"] or c.get("head_yaw") not in (None, 0.0) for c in cues)
        assert shows == (name == "scene-0001"), name  # this seed: scene-0000 shows no cue, scene-0001 does
        images = sorted(p.relative_to(root) for p in root.glob(f"samples/CAM_*/{name}__*.jpg"))
        assert len(images) == 6 * KEYFRAMES
        changed = [p for p in images if (root / p).read_bytes() != (out / p).read_bytes()]
        if shows:  # a --hide-cues that did nothing would pass every check above
            assert changed, f"--hide-cues left every image of {name} unchanged"
    gen = json.loads((out / "v1.0-mini" / "simscenes_generator.json").read_text())
    assert gen["hide_cues"] is True


def test_cue_scale_is_recorded_and_changes_pixels_only(dataset, tmp_path, capsys):
    """--cue-scale: same behaviour and cue ground truth, recorded in the generator config (absent at 1,
    so older datasets keep their hash), a resume with another scale refused, a bad value one line."""
    from simscenes.cli import main

    root, _ = dataset
    gen = lambda r: json.loads((r / "v1.0-mini" / "simscenes_generator.json").read_text())
    assert "cue_scale" not in gen(root)["config"]
    out = tmp_path / "big"
    generate_dataset(GenerateConfig(out_dir=out, scenes=1, seed=SEED, preset="mini", rig_scale=SCALE,
                                    cue_scale=2.0, world_overrides=keyframe_override("mini", KEYFRAMES),
                                    progress=False))
    assert gen(out)["config"]["cue_scale"] == 2.0
    part = lambda r: json.loads((r / ".simscenes" / "scenes" / "scene-0000.json").read_text())
    plain, big = part(root), part(out)
    assert plain["config_hash"] != big["config_hash"]
    for table in ("sample", "ego_pose", "simscenes_cues", "simscenes_intents"):
        assert plain["tables"][table] == big["tables"][table], table
    args = ["generate", "--out", str(out), "--scenes", "1", "--seed", str(SEED), "--preset", "mini",
            "--keyframes", str(KEYFRAMES), "--camera-scale", str(SCALE), "--no-progress"]
    assert main(args + ["--cue-scale", "3"]) == 2
    assert "different configuration (differs in: cue_scale)" in capsys.readouterr().err
    assert main(args + ["--cue-scale", "2"]) == 0  # the same scale resumes (nothing left to do)
    assert capsys.readouterr().err.splitlines() == [  # one scene: said once, at generate time
        "simscenes generate: note: with 1 scene(s) the val split is empty (2 or more scenes give both splits "
        "one); vip3d eval, predict and experiments will refuse it"]
    assert main(["generate", "--out", str(tmp_path / "bad"), "--scenes", "1", "--cue-scale", "0"]) == 2
    err = capsys.readouterr().err
    assert "--cue-scale must be a number > 0" in err and "Traceback" not in err and len(err.splitlines()) == 1
    assert not (tmp_path / "bad").exists()


def test_validator_reports_corruption_of_a_generated_copy(dataset, tmp_path):
    import shutil

    root, _ = dataset
    bad = tmp_path / "bad"
    shutil.copytree(root, bad)
    table = bad / "v1.0-mini" / "sample_annotation.json"
    anns = json.loads(table.read_text())
    anns[5]["translation"][2] = float("nan")
    table.write_text(json.dumps(anns))
    sd = json.loads((bad / "v1.0-mini" / "sample_data.json").read_text())
    jpg = next(s for s in sd if s["fileformat"] == "jpg")
    (bad / jpg["filename"]).unlink()
    pcd = next(s for s in sd if s["fileformat"] == "pcd")
    full = (bad / pcd["filename"]).stat().st_size
    with open(bad / pcd["filename"], "r+b") as f:
        f.truncate(full - 20 * 100)  # 100 points fewer: still N x 20 bytes, only the finished mark knows
    assert validate_dataset(bad).problems == [
        f"v1.0-mini/sample_annotation.json: record {anns[5]['token']}: translation [2] is nan",
        f"v1.0-mini/sample_data.json: record {jpg['token']}: file {jpg['filename']} is missing",
        f"v1.0-mini/sample_data.json: record {pcd['token']}: file {pcd['filename']} is cut short or changed: "
        f"{full // 20 - 100} points ({full - 2000} bytes), the generator wrote {full // 20} ({full} bytes)"]


def test_other_config_in_same_folder_is_an_error(dataset, capsys):
    from simscenes.cli import main

    root, _ = dataset
    args = ["generate", "--out", str(root), *CLI]
    args[args.index("--seed") + 1] = str(SEED + 1)
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "error:" in err and "different configuration (differs in: seed)" in err and "Traceback" not in err
    cfg = GenerateConfig(out_dir=root, scenes=SCENES, seed=SEED + 1, preset="mini", rig_scale=SCALE,
                         world_overrides=keyframe_override("mini", KEYFRAMES), progress=False)
    with pytest.raises(UserError, match="different configuration .*seed"):
        generate_dataset(cfg)
    with pytest.raises(UserError, match="unknown preset 'huge'"):
        generate_dataset(GenerateConfig(out_dir=root / "x", scenes=1, preset="huge"))


def test_out_under_a_file_is_one_line_and_exit_2(tmp_path, capsys):
    from simscenes.cli import main

    (tmp_path / "afile").write_text("not a folder")
    out = tmp_path / "afile" / "ds"
    assert main(["generate", "--out", str(out), *CLI]) == 2
    assert capsys.readouterr().err.splitlines() == [
        f"simscenes generate: error: --out {out}: {tmp_path / 'afile'} is a file, not a folder"]
    assert (tmp_path / "afile").read_text() == "not a folder"


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into a read-only folder")
def test_read_only_out_is_one_line_and_exit_2(tmp_path, capsys):
    from simscenes.cli import main

    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o555)
    try:
        assert main(["generate", "--out", str(locked / "ds"), *CLI]) == 2
        [line] = capsys.readouterr().err.splitlines()
        assert line.startswith(f"simscenes generate: error: --out {locked / 'ds'}: cannot write")
    finally:
        locked.chmod(0o755)


@pytest.mark.slow
def test_two_workers_give_the_same_bytes(dataset, tmp_path):
    root, _ = dataset
    out = tmp_path / "workers"
    generate_dataset(GenerateConfig(out_dir=out, scenes=SCENES, seed=SEED, preset="mini", rig_scale=SCALE,
                                    world_overrides=keyframe_override("mini", KEYFRAMES), progress=False,
                                    workers=2))
    assert _tree(out) == _tree(root)
