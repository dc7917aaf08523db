"""`simscenes validate`: check a nuScenes-format dataset, one line per problem, never a traceback.

Checks, in order: the table files parse; each record has the required keys with the right types;
every token points to an existing record and prev/next chains are consistent; every sample_data
file exists, has the size the generator wrote (when `.simscenes/scenes/*.json` lists it), is in its
recorded format and decodes to its recorded size; numbers are finite, quaternions unit, sizes
positive, timestamps increasing, visibility tokens valid; map files are present and parse.
A line reads "<file>: record <token>: <what is wrong>". A record with a wrongly typed field is
reported once and no later check reads its fields, so a hostile table cannot stop the checker.
"""
from __future__ import annotations

import json
import math
import reprlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from PIL import Image

from simscenes.writer.dataset import EXTENSION_TABLES, NUSCENES_TABLES

MAP_LAYERS = ("polygon", "line", "node", "drivable_area", "road_segment", "road_block", "lane",
              "ped_crossing", "walkway", "stop_line", "carpark_area", "road_divider", "lane_divider",
              "traffic_light", "lane_connector", "connectivity", "arcline_path_3", "canvas_edge")

# table -> {key: kind}. Kinds: str, int, bool, num, list, dict, token (32 hex), link ("" or token),
# vec2/vec3/quat/size (lists of finite numbers), ref:<table> (token of a record there).
SCHEMA = {
    "category": {"token": "token", "name": "str", "description": "str"},
    "attribute": {"token": "token", "name": "str", "description": "str"},
    "visibility": {"token": "str", "level": "str", "description": "str"},
    "sensor": {"token": "token", "channel": "str", "modality": "str"},
    "calibrated_sensor": {"token": "token", "sensor_token": "ref:sensor", "translation": "vec3",
                          "rotation": "quat", "camera_intrinsic": "list"},
    "ego_pose": {"token": "token", "timestamp": "int", "translation": "vec3", "rotation": "quat"},
    "log": {"token": "token", "logfile": "str", "vehicle": "str", "date_captured": "str", "location": "str"},
    "scene": {"token": "token", "log_token": "ref:log", "nbr_samples": "int",
              "first_sample_token": "ref:sample", "last_sample_token": "ref:sample", "name": "str",
              "description": "str"},
    "sample": {"token": "token", "timestamp": "int", "prev": "link:sample", "next": "link:sample",
               "scene_token": "ref:scene"},
    "sample_data": {"token": "token", "sample_token": "ref:sample", "ego_pose_token": "ref:ego_pose",
                    "calibrated_sensor_token": "ref:calibrated_sensor", "timestamp": "int",
                    "fileformat": "str", "is_key_frame": "bool", "height": "int", "width": "int",
                    "filename": "str", "prev": "link:sample_data", "next": "link:sample_data"},
    "sample_annotation": {"token": "token", "sample_token": "ref:sample", "instance_token": "ref:instance",
                          "visibility_token": "ref:visibility", "attribute_tokens": "strs",
                          "translation": "vec3", "size": "size", "rotation": "quat",
                          "prev": "link:sample_annotation", "next": "link:sample_annotation",
                          "num_lidar_pts": "int", "num_radar_pts": "int"},
    "instance": {"token": "token", "category_token": "ref:category", "nbr_annotations": "int",
                 "first_annotation_token": "ref:sample_annotation",
                 "last_annotation_token": "ref:sample_annotation"},
    "map": {"token": "token", "category": "str", "filename": "str", "log_tokens": "strs"},
    "simscenes_cues": {"sample_annotation_token": "ref:sample_annotation", "instance_token": "ref:instance",
                       "sample_token": "ref:sample", "turn_signal": "str", "indicator_lit": "bool",
                       "brake": "bool", "intent": "str", "ambiguous": "bool"},
    "simscenes_intents": {"instance_token": "ref:instance", "scene_token": "ref:scene", "intent": "str",
                          "signalled": "bool", "noisy": "bool"},
}
TURN_SIGNALS = ("off", "left", "right", "hazard")
IMAGE_FORMATS = {"jpg": "JPEG", "png": "PNG"}  # sample_data fileformat -> what PIL must find in the file
POINT_BYTES = 20  # a .pcd.bin point: x, y, z, intensity, ring as float32

_short = reprlib.Repr()  # a bad value in a message: bounded length and depth, whatever its nesting
_short.maxlevel, _short.maxstring, _short.maxother, _short.maxlist, _short.maxdict = 3, 60, 60, 6, 4


@dataclass
class Report:
    """Outcome of a validation: problem lines (empty = valid) and a short summary."""

    table_dir: str = ""
    problems: list[str] = field(default_factory=list)
    summary: str = ""


def _is_token(v) -> bool:
    return isinstance(v, str) and len(v) == 32 and all(c in "0123456789abcdef" for c in v)


def _finite_numbers(v, n: int | None) -> bool:
    return (isinstance(v, list) and (n is None or len(v) == n) and
            all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in v))


def _bad_numbers(v) -> str:
    """Why a number list is bad (for the message)."""
    if not isinstance(v, list):
        return f"is {type(v).__name__}, not a list of numbers"
    for i, x in enumerate(v):
        if not isinstance(x, (int, float)) or isinstance(x, bool):
            return f"[{i}] is {x!r}, not a number"
        if not math.isfinite(x):
            return f"[{i}] is {x}"
    return f"has {len(v)} values"


class _Checker:
    def __init__(self, root: Path, table_dir: Path):
        self.root, self.table_dir = root, table_dir
        self.problems: list[str] = []
        self.tables: dict[str, list] = {}
        self.index: dict[str, dict[str, dict]] = {}  # every record with a string token, for references
        self.valid: dict[str, set[str]] = {}  # tokens of the records whose fields all have their types
        self.written = _written_sizes(root)  # dataset-relative path -> bytes, from the finished marks

    def add(self, file: str, token, what: str) -> None:
        where = f": record {token}" if token is not None else ""
        self.problems.append(f"{file}{where}: {what}")

    def fname(self, table: str) -> str:
        return f"{self.table_dir.name}/{table}.json"

    # -- loading and schema --
    def load(self, table: str, required: bool = True) -> None:
        path = self.table_dir / f"{table}.json"
        if not path.exists():
            if required:
                self.add(self.fname(table), None, "missing table file")
            return
        try:
            data = json.loads(path.read_bytes())
        except (ValueError, UnicodeDecodeError) as err:
            self.add(self.fname(table), None, f"not valid JSON ({err})")
            return
        except RecursionError:
            self.add(self.fname(table), None, "JSON nested too deeply to parse (no nuScenes table nests past 3 levels)")
            return
        except OSError as err:
            self.add(self.fname(table), None, f"cannot be read ({err})")
            return
        self.tables[table] = data

    def good(self, table: str, token) -> dict | None:
        """The record `token` of `table` if it exists and passed the schema (its fields can be read)."""
        if not isinstance(token, str) or token not in self.valid.get(table, ()):
            return None
        return self.index[table][token]

    def check_schema(self, table: str) -> None:
        data = self.tables.get(table)
        if data is None:
            return
        if not isinstance(data, list):
            self.add(self.fname(table), None, f"top level is {type(data).__name__}, not a list of records")
            del self.tables[table]
            return
        keep, idx, valid = [], {}, set()
        for i, rec in enumerate(data):
            if not isinstance(rec, dict):
                self.add(self.fname(table), f"#{i}", f"is {type(rec).__name__}, not an object")
                continue
            tok = rec.get("token", rec.get("sample_annotation_token", rec.get("instance_token", f"#{i}")))
            if not isinstance(tok, str):
                tok = f"#{i}"
            ok = True
            for key, kind in SCHEMA[table].items():
                if key not in rec:
                    self.add(self.fname(table), tok, f"missing key {key!r}")
                    ok = False
                elif not self._type_ok(rec[key], kind):
                    self.add(self.fname(table), tok, f"{key} {self._type_msg(rec[key], kind)}")
                    ok = False
            # A record with a bad field still exists: index it (no cascade of "points to no record"),
            # but keep it out of the checks that read its fields.
            if "token" in SCHEMA[table] and isinstance(rec.get("token"), str):
                if rec["token"] in idx:
                    self.add(self.fname(table), tok, "duplicate token")
                    continue
                idx[rec["token"]] = rec
            if ok:
                keep.append(rec)
                if isinstance(rec.get("token"), str):
                    valid.add(rec["token"])
        self.tables[table] = keep
        self.index[table] = idx
        self.valid[table] = valid

    @staticmethod
    def _type_ok(v, kind: str) -> bool:
        if kind == "str":
            return isinstance(v, str)
        if kind == "int":
            return isinstance(v, int) and not isinstance(v, bool)
        if kind == "bool":
            return isinstance(v, bool)
        if kind == "list":
            return isinstance(v, list)
        if kind == "strs":
            return isinstance(v, list) and all(isinstance(x, str) for x in v)
        if kind == "token":
            return _is_token(v)
        if kind.startswith("ref:"):
            return isinstance(v, str) and v != ""
        if kind.startswith("link:"):
            return isinstance(v, str)
        if kind in ("vec3", "size"):
            return _finite_numbers(v, 3)
        if kind == "quat":
            return _finite_numbers(v, 4)
        return True

    @staticmethod
    def _type_msg(v, kind: str) -> str:
        if kind in ("vec3", "size", "quat"):
            return _bad_numbers(v) if isinstance(v, list) and len(v) == (4 if kind == "quat" else 3) \
                else f"must be {4 if kind == 'quat' else 3} finite numbers, got {_short.repr(v)}"
        if kind == "strs":
            return f"must be a list of strings (tokens), got {_short.repr(v)}"
        return f"must be {kind}, got {_short.repr(v)}"

    # -- references and chains --
    def check_refs(self, table: str) -> None:
        for rec in self.tables.get(table, []):
            tok = rec.get("token", rec.get("sample_annotation_token", rec.get("instance_token")))
            for key, kind in SCHEMA[table].items():
                if kind.startswith(("ref:", "link:")):
                    target = kind.split(":", 1)[1]
                    v = rec[key]
                    if kind.startswith("link:") and v == "":
                        continue
                    if target in self.index and v not in self.index[target]:
                        self.add(self.fname(table), tok, f"{key} {v} points to no {target} record")
        for rec in self.tables.get("sample_annotation", []) if table == "sample_annotation" else []:
            for a in rec["attribute_tokens"]:
                if a not in self.index.get("attribute", {}):
                    self.add(self.fname(table), rec["token"], f"attribute token {a} points to no attribute record")
        for rec in self.tables.get("map", []) if table == "map" else []:
            for lt in rec["log_tokens"]:
                if lt not in self.index.get("log", {}):
                    self.add(self.fname(table), rec["token"], f"log token {lt} points to no log record")

    def check_chain(self, table: str, group_key: str) -> None:
        """prev/next are mutual, stay within one group (scene, instance, sensor), time increases."""
        for rec in self.tables.get(table, []):
            for key, back in (("next", "prev"), ("prev", "next")):
                other = self.good(table, rec[key]) if rec[key] else None
                if other is None:
                    continue
                if other.get(back) != rec["token"]:
                    self.add(self.fname(table), rec["token"], f"{key} is {rec[key]} but its {back} is {other.get(back) or 'empty'}")
                groups = self._group(table, other, group_key), self._group(table, rec, group_key)
                if None not in groups and groups[0] != groups[1]:  # None: a sample it needs is reported already
                    self.add(self.fname(table), rec["token"], f"{key} {rec[key]} belongs to another {group_key}")
                if key == "next":
                    t0, t1 = self._time(table, rec), self._time(table, other)
                    if t0 is not None and t1 is not None and t1 <= t0:
                        self.add(self.fname(table), rec["token"], f"timestamp {t1} of next is not after {t0}")

    def _group(self, table: str, rec: dict, group_key: str):
        if table == "sample_data":
            scene = self._sample_scene(rec.get("sample_token"))
            return None if scene is None else (rec.get("calibrated_sensor_token"), scene)
        return rec.get(group_key)

    def _sample_scene(self, sample_token: str):
        s = self.good("sample", sample_token)
        return s["scene_token"] if s else None

    def _time(self, table: str, rec: dict):
        if "timestamp" in rec:
            return rec["timestamp"] if isinstance(rec["timestamp"], int) else None
        s = self.good("sample", rec.get("sample_token"))
        return s["timestamp"] if s else None

    def walk(self, table: str, first: str, expected: int, last: str, owner_file: str, owner: str,
             member_key: str, owner_token: str) -> None:
        """Follow next from `first`: count, end and membership match the owner's summary."""
        n, tok, seen, prev = 0, first, set(), None
        while tok and self.good(table, tok) is not None and tok not in seen:
            seen.add(tok)
            rec = self.good(table, tok)
            if rec.get(member_key) != owner_token:
                self.add(owner_file, owner, f"chain reaches {table} {tok} of another {member_key[:-6]}")
                return
            n, prev, tok = n + 1, tok, rec.get("next")
        if isinstance(tok, str) and tok in self.index.get(table, {}) and self.good(table, tok) is None:
            return  # the chain runs through a record with a wrongly typed field, reported already
        if tok and tok in seen:
            self.add(owner_file, owner, f"{table} chain loops at {tok}")
        elif n != expected:
            self.add(owner_file, owner, f"chain from {first} has {n} records, expected {expected}")
        elif prev != last:
            self.add(owner_file, owner, f"chain ends at {prev}, not at last token {last}")

    # -- values and files --
    def check_values(self) -> None:
        for table in ("calibrated_sensor", "ego_pose", "sample_annotation"):
            for rec in self.tables.get(table, []):
                norm = math.sqrt(sum(x * x for x in rec["rotation"]))
                if abs(norm - 1.0) > 1e-3:
                    self.add(self.fname(table), rec["token"], f"rotation is not a unit quaternion (norm {norm:.6f})")
        for rec in self.tables.get("sample_annotation", []):
            if any(x <= 0 for x in rec["size"]):
                self.add(self.fname("sample_annotation"), rec["token"], f"size {rec['size']} is not positive")
            if rec["num_lidar_pts"] < 0 or rec["num_radar_pts"] < 0:
                self.add(self.fname("sample_annotation"), rec["token"], "negative point count")
            if "velocity" in rec and not _finite_numbers(rec["velocity"], 2):
                self.add(self.fname("sample_annotation"), rec["token"], f"velocity {_bad_numbers(rec['velocity'])}")
        for rec in self.tables.get("calibrated_sensor", []):
            K = rec["camera_intrinsic"]
            if K and not (isinstance(K, list) and len(K) == 3 and all(_finite_numbers(r, 3) for r in K)):
                self.add(self.fname("calibrated_sensor"), rec["token"], "camera_intrinsic must be 3x3 finite numbers or []")
        for table in ("sample", "sample_data", "ego_pose"):
            for rec in self.tables.get(table, []):
                if rec["timestamp"] < 0:
                    self.add(self.fname(table), rec["token"], f"negative timestamp {rec['timestamp']}")
        for rec in self.tables.get("scene", []):
            if rec["nbr_samples"] < 1:
                self.add(self.fname("scene"), rec["token"], "nbr_samples < 1")

    def check_files(self) -> None:

        for rec in self.tables.get("sample_data", []):
            rel, tok = rec["filename"], rec["token"]
            path = self.root / rel
            if not path.is_file():
                self.add(self.fname("sample_data"), tok, f"file {rel} is missing")
                continue
            nbytes = path.stat().st_size
            wrote = self.written.get(rel)
            if wrote is not None and nbytes != wrote:
                what = (f"{nbytes // POINT_BYTES} points ({nbytes} bytes), the generator wrote "
                        f"{wrote // POINT_BYTES} ({wrote} bytes)") if rec["fileformat"] == "pcd" else \
                       f"{nbytes} bytes, the generator wrote {wrote}"
                self.add(self.fname("sample_data"), tok, f"file {rel} is cut short or changed: {what}")
                continue
            if rec["fileformat"] in IMAGE_FORMATS:
                try:
                    with Image.open(path) as im:
                        im.load()
                        size, found = im.size, im.format
                except Exception as err:  # any decoder failure is the file's fault
                    self.add(self.fname("sample_data"), tok, f"image {rel} does not decode ({err})")
                    continue
                if found != IMAGE_FORMATS[rec["fileformat"]]:
                    self.add(self.fname("sample_data"), tok, f"image {rel} holds a {found} image, "
                             f"its fileformat says {rec['fileformat']} ({IMAGE_FORMATS[rec['fileformat']]})")
                    continue
                if size != (rec["width"], rec["height"]):
                    self.add(self.fname("sample_data"), tok,
                             f"image {rel} is {size[0]}x{size[1]}, record says {rec['width']}x{rec['height']}")
            elif rec["fileformat"] == "pcd":
                if nbytes == 0:
                    self.add(self.fname("sample_data"), tok, f"point cloud {rel} is empty (0 bytes, no points)")
                    continue
                if nbytes % POINT_BYTES:
                    self.add(self.fname("sample_data"), tok, f"point cloud {rel} has {nbytes} bytes, not a multiple of 20 (N x 5 float32)")
                    continue
                pts = np.fromfile(path, dtype="<f4")
                if not np.isfinite(pts).all():
                    self.add(self.fname("sample_data"), tok, f"point cloud {rel} holds non-finite values")
            else:
                self.add(self.fname("sample_data"), tok, f"unknown fileformat {rec['fileformat']!r}")

    def check_maps(self) -> None:

        for rec in self.tables.get("map", []):
            origin = rec.get("simscenes_mask_origin_m", [0.0, 0.0])
            if not (isinstance(origin, list) and len(origin) == 2 and all(
                    isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in origin)):
                self.add(self.fname("map"), rec["token"],
                         f"simscenes_mask_origin_m {reprlib.repr(origin)} is not [x, y] in finite metres")
            path = self.root / rec["filename"]
            if not path.is_file():
                self.add(self.fname("map"), rec["token"], f"map mask {rec['filename']} is missing")
                continue
            try:
                with Image.open(path) as im:
                    im.load()
            except Exception as err:  # any decoder failure is the file's fault
                self.add(self.fname("map"), rec["token"], f"map mask {rec['filename']} does not decode ({err})")
        for town in sorted({rec["location"] for rec in self.tables.get("log", [])}):
            rel = f"maps/expansion/{town}.json"
            path = self.root / rel
            if not path.is_file():
                self.add(rel, None, f"map of location {town!r} is missing")
                continue
            try:
                m = json.loads(path.read_bytes())
            except (ValueError, UnicodeDecodeError, OSError) as err:
                self.add(rel, None, f"not valid JSON ({err})")
                continue
            except RecursionError:
                self.add(rel, None, "JSON nested too deeply to parse")
                continue
            if not isinstance(m, dict):
                self.add(rel, None, "top level is not an object")
                continue
            missing = [k for k in MAP_LAYERS if k not in m]
            if missing:
                self.add(rel, None, f"missing map layers {missing}")

    # -- extensions --
    def check_extensions(self) -> None:
        for rec in self.tables.get("simscenes_cues", []):
            if rec["turn_signal"] not in TURN_SIGNALS:
                self.add(self.fname("simscenes_cues"), rec["sample_annotation_token"],
                         f"turn_signal {rec['turn_signal']!r} is not one of {TURN_SIGNALS}")
            hy = rec.get("head_yaw")
            if hy is not None and not (isinstance(hy, (int, float)) and math.isfinite(hy)):
                self.add(self.fname("simscenes_cues"), rec["sample_annotation_token"], f"head_yaw {hy!r} is not a finite number")
        splits = self.tables.get("simscenes_splits")
        if splits is not None:
            names = {r["name"] for r in self.tables.get("scene", [])}
            if not isinstance(splits, dict) or not all(isinstance(splits.get(k), list) and
                                                       all(isinstance(s, str) for s in splits[k]) for k in ("train", "val")):
                self.add(self.fname("simscenes_splits"), None, "must be {\"train\": [scene names], \"val\": [scene names]}")
            else:
                both = set(splits["train"]) & set(splits["val"])
                if both:
                    self.add(self.fname("simscenes_splits"), None, f"scenes in both splits: {sorted(both)}")
                for s in splits["train"] + splits["val"]:
                    if s not in names:
                        self.add(self.fname("simscenes_splits"), None, f"scene {s!r} is not in scene.json")
        gen = self.tables.get("simscenes_generator")
        if gen is not None and not (isinstance(gen, dict) and all(k in gen for k in ("version", "preset", "seed", "hide_cues", "config"))):
            self.add(self.fname("simscenes_generator"), None, "must be an object with version, preset, seed, hide_cues, config")

    def run(self) -> str:
        for t in NUSCENES_TABLES:
            self.load(t)
        for t in EXTENSION_TABLES:
            self.load(t, required=False)
        for t in SCHEMA:
            self.check_schema(t)
        for t in SCHEMA:
            self.check_refs(t)
        self.check_chain("sample", "scene_token")
        self.check_chain("sample_data", "calibrated_sensor_token")
        self.check_chain("sample_annotation", "instance_token")
        for sc in self.tables.get("scene", []):
            self.walk("sample", sc["first_sample_token"], sc["nbr_samples"], sc["last_sample_token"],
                      self.fname("scene"), sc["token"], "scene_token", sc["token"])
        for inst in self.tables.get("instance", []):
            self.walk("sample_annotation", inst["first_annotation_token"], inst["nbr_annotations"],
                      inst["last_annotation_token"], self.fname("instance"), inst["token"],
                      "instance_token", inst["token"])
        self._check_keyframes()
        self.check_values()
        self.check_files()
        self.check_maps()
        self.check_extensions()
        counts = {t: len(self.tables.get(t, [])) for t in ("scene", "sample", "sample_annotation", "sample_data")}
        return ", ".join(f"{v} {k}" for k, v in counts.items())

    def _check_keyframes(self) -> None:
        """Every sample has a key-frame LIDAR_TOP sample_data (the devkit keys samples on it)."""
        channel_of = {}
        for cs in self.tables.get("calibrated_sensor", []):
            s = self.good("sensor", cs["sensor_token"])
            channel_of[cs["token"]] = s["channel"] if s else None
        have = {}
        for sd in self.tables.get("sample_data", []):
            if sd["is_key_frame"]:
                have.setdefault(sd["sample_token"], set()).add(channel_of.get(sd["calibrated_sensor_token"]))
        if "sample_data" not in self.index:
            return
        for s in self.tables.get("sample", []):
            if "LIDAR_TOP" not in have.get(s["token"], set()):
                self.add(self.fname("sample"), s["token"], "has no key-frame LIDAR_TOP sample_data")


def _written_sizes(root: Path) -> dict[str, int]:
    """Dataset-relative path -> size [bytes] of every file simscenes generate listed in a scene's
    finished mark ({} for other datasets; a mark that does not parse is skipped, it is resume state)."""
    sizes: dict[str, int] = {}
    folder = root / ".simscenes" / "scenes"
    for mark in sorted(folder.glob("scene-*.json")) if folder.is_dir() else []:
        try:
            files = json.loads(mark.read_bytes()).get("files")
        except (ValueError, UnicodeDecodeError, OSError, RecursionError, AttributeError):
            continue
        if isinstance(files, dict):
            sizes.update({k: v for k, v in files.items() if isinstance(v, int) and not isinstance(v, bool)})
    return sizes


def find_table_dir(root: Path, version: str | None) -> tuple[Path | None, str | None]:
    """The table folder to check, or (None, why not)."""
    if version is not None:
        name = version if version.startswith("v1.0-") else f"v1.0-{version}"
        d = root / name
        return (d, None) if d.is_dir() else (None, f"{d}: no such table folder")
    found = sorted(p for p in root.glob("v1.0-*") if p.is_dir())
    if not found:
        return None, f"{root}: no v1.0-* table folder"
    if len(found) > 1:
        return None, f"{root}: several table folders ({', '.join(p.name for p in found)}); pass --dataset-version NAME"
    return found[0], None


def validate_dataset(root, version: str | None = None) -> Report:
    """Check the dataset under `root`; problems come back as lines, never as exceptions."""
    root = Path(root)
    if not root.is_dir():
        return Report(problems=[f"{root}: no such folder"])
    table_dir, why = find_table_dir(root, version)
    if table_dir is None:
        return Report(problems=[why])
    checker = _Checker(root, table_dir)
    try:
        summary = checker.run()
    except Exception as err:  # a checker bug must still end in one line, with what was found so far
        checker.problems.append(f"{table_dir.name}: validation stopped early ({type(err).__name__}: {err})")
        summary = "incomplete"
    return Report(table_dir=str(table_dir), problems=checker.problems, summary=summary)
