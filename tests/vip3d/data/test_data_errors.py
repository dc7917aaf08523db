"""Bad datasets give one clear UserError naming the file or record."""
import json
import shutil

import pytest

from vip3d.data.config import DataConfig
from vip3d.data.dataset import ClipDataset
from vip3d.data.nuscenes_reader import NuScenesReader
from vip3d.errors import UserError


def _edit(root, table, fn):
    path = root / "v1.0-fake" / f"{table}.json"
    path.write_text(json.dumps(fn(json.loads(path.read_text()))))


def test_missing_table(fake_copy):
    (fake_copy / "v1.0-fake" / "category.json").unlink()
    with pytest.raises(UserError, match=r"category\.json is missing"):
        NuScenesReader(fake_copy)


def test_corrupt_table(fake_copy):
    (fake_copy / "v1.0-fake" / "sample.json").write_text('[{"token": ')
    with pytest.raises(UserError, match=r"sample\.json is not valid JSON"):
        NuScenesReader(fake_copy)


def test_record_without_field(fake_copy):
    _edit(fake_copy, "ego_pose", lambda recs: [{k: v for k, v in r.items() if k != "rotation"} for r in recs])
    with pytest.raises(UserError, match=r"ego_pose\.json: record ep_0_CAM_FRONT_0_0 lacks field\(s\) rotation"):
        NuScenesReader(fake_copy)


def test_dangling_tokens(fake_copy):
    def drop_instance(recs):
        recs[0]["instance_token"] = "nope"
        return recs
    _edit(fake_copy, "sample_annotation", drop_instance)
    reader = NuScenesReader(fake_copy)
    with pytest.raises(UserError, match=r"sample_annotation ann_0_car_ahead_0 points at instance token 'nope'.*dangling"):
        reader.annotations("sample_0_0")


def test_dangling_ego_pose(fake_copy):
    def break_pose(recs):
        for r in recs:
            if r["token"] == "sd_0_LIDAR_TOP_1_0":
                r["ego_pose_token"] = "lost"
        return recs
    _edit(fake_copy, "sample_data", break_pose)
    with pytest.raises(UserError, match=r"sample_data sd_0_LIDAR_TOP_1_0 points at ego_pose token 'lost'"):
        NuScenesReader(fake_copy).sample("sample_0_1")


def test_missing_image(fake_copy):
    path = sorted((fake_copy / "samples" / "CAM_BACK").glob("scene-0001__*"))[0]  # keyframe 0
    path.unlink()
    ds = ClipDataset(fake_copy, "val", DataConfig())
    with pytest.raises(UserError, match=rf"camera image .*{path.name} is missing"):
        ds[0]


def test_image_size_disagrees_with_record(fake_copy):
    _edit(fake_copy, "sample_data", lambda recs: [dict(r, width=1600, height=900) if r["fileformat"] == "jpg" else r for r in recs])
    with pytest.raises(UserError, match=r"is 200x112 but its sample_data record says 1600x900"):
        ClipDataset(fake_copy, "val", DataConfig())[0]


def test_version_folders_and_missing_map(fake_copy, tmp_path):
    with pytest.raises(UserError, match="no v1.0-\\* table folder"):
        NuScenesReader(tmp_path)
    shutil.copytree(fake_copy / "v1.0-fake", fake_copy / "v1.0-other")
    with pytest.raises(UserError, match="several table folders"):
        NuScenesReader(fake_copy)
    assert NuScenesReader(fake_copy, version="v1.0-other").version == "v1.0-other"
    shutil.rmtree(fake_copy / "v1.0-other")
    (fake_copy / "maps" / "expansion" / "fake-town.json").unlink()
    with pytest.raises(UserError, match=r"HD map .*fake-town\.json is missing"):
        ClipDataset(fake_copy, "val", DataConfig())


def test_unknown_split_and_unknown_scene_in_splits(fake_copy):
    with pytest.raises(UserError, match="unknown split 'test'"):
        ClipDataset(fake_copy, "test", DataConfig())
    (fake_copy / "v1.0-fake" / "simscenes_splits.json").write_text(json.dumps({"train": ["scene-9"], "val": []}))
    with pytest.raises(UserError, match="scene 'scene-9' is not in scene.json"):
        ClipDataset(fake_copy, "train", DataConfig())
