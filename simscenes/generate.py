"""`simscenes generate`: simulate, render and write a nuScenes-format dataset, resumably.

Each scene is simulated, rendered and written into a staging folder of its own process
(`<out>/.simscenes/staging/<scene>.<pid>`), then moved in file by file; its table parts land last, as
`<out>/.simscenes/scenes/<scene>.json`, with the list of the scene's files and sizes: a resume counts
a scene finished only when that file is there and every listed file too. The global tables are
assembled from all parts at the end (temp file + os.replace each). So a crash, a kill or Ctrl-C never
leaves half a scene or half a table, and rerunning the same command skips finished scenes and ends
with the same bytes as an uninterrupted run. One run at a time writes a folder, pool workers die with
their parent, and a run first removes what a killed one left (simscenes.run_safety).
`<out>/.simscenes/manifest.json` holds the configuration hash; a different configuration in an
existing folder is an error.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import shutil
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")  # before anything imports OpenGL

import multiprocessing as mp

from tqdm import tqdm

from simscenes import config as world
from simscenes import run_safety
from simscenes.errors import UserError, naming
from simscenes.hdmap import town_to_hd_map
from simscenes.ray_executor import check_ray_installed, ray_scenes
from simscenes.scene import simulate_scene, town_for_scene
from simscenes.writer.config import WriterConfig
from simscenes.writer.dataset import assemble_dataset, split_scenes
from simscenes.writer.jsonio import atomic_write_json, round_floats
from simscenes.writer.scene_writer import SceneWriter
from vip3d.files import write_bytes_atomic
from vip3d.jsonable import jsonable

GENERATOR_VERSION = "simscenes 0.1.0"
STATE_DIR = ".simscenes"
EXECUTORS = ("local", "ray")


@dataclass(frozen=True)
class GenerateConfig:
    """One `simscenes generate` run.

    Attributes:
        out_dir: dataset root.
        scenes: number of scenes.
        seed: dataset seed; scene i is simulated with `scene_seed(seed, i)`.
        preset: world preset name (simscenes.config).
        hide_cues: render with cues hidden (lamps dark, heads fixed); behaviour is unchanged.
        workers: processes (each with its own renderer); 1 = in this process.
        version: table folder name, "v1.0-<version>" (default: the preset name).
        rig_scale: camera resolution as a share of 1600x900.
        cue_scale: size of the cue parts (cue lamps, pedestrians' heads) about their own centres;
            1 = realistic.
        world_overrides: fields of the preset's WorldConfig to replace (e.g. a shorter scene in tests).
        writer: writer settings.
        progress: show a progress bar.
        shard: (I, N): write only the scenes i with i % N == I, a part for `simscenes merge`
            (simscenes.merge); None = the whole dataset.
        executor: "local" (this process or a pool of `workers`) or "ray" (every scene a Ray task,
            simscenes.ray_executor).
        address: the Ray cluster to join (None: a local Ray instance on this machine).
    """

    out_dir: Path
    scenes: int
    seed: int = 0
    preset: str = "mini"
    hide_cues: bool = False
    workers: int = 1
    version: str | None = None
    rig_scale: float = 0.25
    cue_scale: float = 1.0
    world_overrides: tuple[tuple[str, object], ...] = ()
    writer: WriterConfig = field(default_factory=WriterConfig)
    progress: bool = True
    shard: tuple[int, int] | None = None
    executor: str = "local"
    address: str | None = None

    def __post_init__(self):
        if self.scenes < 1:
            raise UserError(f"--scenes must be at least 1, got {self.scenes}")
        if self.workers < 1:
            raise UserError(f"--workers must be at least 1, got {self.workers}")
        if self.seed < 0:
            raise UserError(f"--seed must be >= 0, got {self.seed}")
        if not 0.0 < self.rig_scale <= 4.0:
            raise UserError(f"--camera-scale must be in (0, 4], got {self.rig_scale}")
        if not (math.isfinite(self.cue_scale) and self.cue_scale > 0):
            raise UserError(f"--cue-scale must be a number > 0 (1 = realistic lamps and heads), got {self.cue_scale}")
        if self.shard is not None and not (self.shard[1] >= 1 and 0 <= self.shard[0] < self.shard[1]):
            raise UserError(f"--shard I/N needs 0 <= I < N, got {self.shard[0]}/{self.shard[1]}")
        if self.executor not in EXECUTORS:
            raise UserError(f"--executor must be one of {', '.join(EXECUTORS)}, got {self.executor!r}")
        if self.address is not None and self.executor != "ray":
            raise UserError("--address is the Ray cluster to join: give it with --executor ray")
        if self.executor == "ray":
            check_ray_installed()  # before the output folder is touched

    @property
    def indices(self) -> list[int]:
        """The scene indices this run writes: all of them, or its shard's (i % N == I)."""
        if self.shard is None:
            return list(range(self.scenes))
        return list(range(self.shard[0], self.scenes, self.shard[1]))

    @property
    def version_dir(self) -> str:
        """Name of the table folder, e.g. "v1.0-mini"."""
        name = self.version or self.preset
        return name if name.startswith("v1.0-") else f"v1.0-{name}"


def scene_seed(dataset_seed: int, index: int) -> int:
    """Seed of scene `index`: independent streams per (dataset seed, index), same on every machine."""
    return int(np.random.SeedSequence([dataset_seed, index]).generate_state(1, dtype=np.uint32)[0])


def scene_name(index: int) -> str:
    """Name of scene `index` (also the prefix of its file names)."""
    return f"scene-{index:04d}"


# ---- the world and the renderer (simscenes.config / simscenes.scene / renderers.renderer) ----

def world_config(cfg: GenerateConfig):
    """The preset's WorldConfig with the overrides applied (unknown preset or field: UserError)."""

    presets = world.PRESETS
    if cfg.preset not in presets:
        raise UserError(f"unknown preset {cfg.preset!r}; choose one of {', '.join(sorted(presets))}")
    wcfg = presets[cfg.preset]
    overrides = dict(cfg.world_overrides)
    names = {f.name for f in dataclasses.fields(wcfg)}
    unknown = sorted(set(overrides) - names)
    if unknown:
        raise UserError(f"unknown world config field(s) {unknown}; known: {sorted(names)}")
    return dataclasses.replace(wcfg, **overrides) if overrides else wcfg


def keyframe_override(preset: str, keyframes: int) -> tuple[tuple[str, object], ...]:
    """World override for a shorter (or longer) scene: `keyframes` keyframes instead of the preset's."""
    if keyframes < 1:
        raise UserError(f"--keyframes must be at least 1, got {keyframes}")
    return (("num_keyframes", int(keyframes)),)


def config_record(cfg: GenerateConfig) -> dict:
    """Everything that determines the dataset's bytes except the number of scenes."""
    record = {"generator_version": GENERATOR_VERSION, "preset": cfg.preset, "seed": cfg.seed,
              "hide_cues": cfg.hide_cues, "version": cfg.version_dir, "rig_scale": cfg.rig_scale,
              "world": jsonable(world_config(cfg)), "writer": jsonable(cfg.writer)}
    # Recorded only when not realistic (absent = 1.0): datasets made before the option existed keep
    # their config hash, so they still resume and their bytes stay the same.
    if cfg.cue_scale != 1.0:
        record["cue_scale"] = float(cfg.cue_scale)
    return record


def config_hash(record: dict) -> str:
    """md5 of the canonical JSON of a config record."""
    return hashlib.md5(json.dumps(record, sort_keys=True).encode()).hexdigest()


_PROCESS_RENDERER = {}  # one SixCameraRenderer per process, rig scale and cue scale


def _renderer(scale: float, cue_scale: float = 1.0):
    key = (scale, cue_scale)
    if key not in _PROCESS_RENDERER:
        # OpenGL loads with the renderer: only in a process that renders (merge and the env import this module)
        from renderers.renderer import SixCameraRenderer
        from renderers.rig import nuscenes_rig

        _PROCESS_RENDERER[key] = SixCameraRenderer(nuscenes_rig(scale), cue_scale=cue_scale)
    return _PROCESS_RENDERER[key]


def _town_for_scene(wcfg, dataset_seed: int, index: int):
    """The town scene `index` plays in (the world decides which towns a dataset spans)."""

    return town_for_scene(wcfg, dataset_seed, index)


_PROCESS_SILHOUETTES = {}  # one silhouette counter (asset cache) per process, rig scale and cue scale


def _visibility(cfg: GenerateConfig, frames, T_global_ego, visuals, hide_cues: bool) -> dict[int, float]:
    """Visible fraction per instance id from the instance masks, for agents the writer may annotate."""
    # trimesh: only where scenes are rendered
    from renderers.visibility import SilhouetteCounter, visibility_fractions

    renderer = _renderer(cfg.rig_scale, cfg.cue_scale)
    key = (cfg.rig_scale, cfg.cue_scale)
    if key not in _PROCESS_SILHOUETTES:
        _PROCESS_SILHOUETTES[key] = SilhouetteCounter(renderer.rig, znear_m=renderer.znear_m,
                                                      cue_scale=cfg.cue_scale)
    seen = set()
    for f in frames:
        seen.update(np.unique(f.instance).tolist())
    ego_xy = np.asarray(T_global_ego)[:2, 3]
    # Agents out of range are not annotated and agents in no image have fraction 0: skip both,
    # the silhouette count is the costly part.
    near = [a for a in visuals if a.instance_id in seen and
            np.hypot(*(np.asarray(a.translation)[:2] - ego_xy)) <= cfg.writer.annotate_range_m]
    return visibility_fractions(frames, renderer.rig, T_global_ego, near, hide_cues=hide_cues,
                                counter=_PROCESS_SILHOUETTES[key])


# ---- one scene ----

def generate_scene(cfg: GenerateConfig, index: int) -> dict[str, float]:
    """Simulate, render and write scene `index`, then move it into `cfg.out_dir`; returns timings [s]."""

    t_start = time.perf_counter()
    cpu_start = time.process_time()
    out = Path(cfg.out_dir)
    name = scene_name(index)
    # One staging folder per process: an orphaned worker of a killed run can never touch this one's.
    staging = out / STATE_DIR / "staging" / f"{name}.{os.getpid()}"
    if staging.exists():
        shutil.rmtree(staging)  # left by an interrupted run
    staging.mkdir(parents=True)
    try:
        wcfg = world_config(cfg)
        seed = scene_seed(cfg.seed, index)
        town = _town_for_scene(wcfg, cfg.seed, index)
        record = simulate_scene(wcfg, town, seed)
        t_sim, cpu_sim = time.perf_counter(), time.process_time()
        timings = render_and_stage(cfg, record, town, name, f"{town.name}, seed {seed}", staging)
        t_tables = time.perf_counter()
        _commit(staging, out, name, timings.pop("parts_bytes"))
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        try:
            staging.parent.rmdir()  # only if no other worker is still staging a scene
        except OSError:
            pass
        raise
    t_end = time.perf_counter()
    timings["write_s"] += t_end - t_tables
    return {"simulate_s": t_sim - t_start, **timings, "total_s": t_end - t_start,
            "cpu_s": time.process_time() - cpu_start, "simulate_cpu_s": cpu_sim - cpu_start,
            "keyframes": len(record.keyframes),
            "agents_per_keyframe": sum(len(kf.agents) for kf in record.keyframes) / max(1, len(record.keyframes))}


def render_and_stage(cfg: GenerateConfig, record, town, name: str, description: str, staging: Path) -> dict:
    """Render a simulated scene's keyframes and write its files and table parts under `staging`.

    Returns the stage timings [s] and, under "parts_bytes", the parts file's bytes (not yet written:
    `_commit` writes it last, which marks the scene finished).
    """
    seed = record.seed
    renderer = _renderer(cfg.rig_scale, cfg.cue_scale)
    writer = SceneWriter(scene_name=name, scene_seed=seed, town_name=town.name, rig=renderer.rig,
                         cfg=cfg.writer, staging_dir=staging, description=description)
    # Every agent that appears anywhere in the scene gets its mesh once (first appearance).
    visuals = {}
    for kf in record.keyframes:
        for a in kf.agents:
            visuals.setdefault(a.visual.instance_id, a.visual)
    t_set = time.perf_counter()
    renderer.set_scene(record.static_world, [visuals[k] for k in sorted(visuals)])
    render_s, visibility_s = time.perf_counter() - t_set, 0.0
    render_cpu_s = visibility_cpu_s = 0.0
    for k, kf in enumerate(record.keyframes):
        t0, c0 = time.perf_counter(), time.process_time()
        agent_visuals = [a.visual for a in kf.agents]
        frames = renderer.render(kf.T_global_ego, agent_visuals, hide_cues=cfg.hide_cues)
        t1, c1 = time.perf_counter(), time.process_time()
        vis = _visibility(cfg, frames, kf.T_global_ego, agent_visuals, cfg.hide_cues)
        render_s += t1 - t0
        render_cpu_s += c1 - c0
        visibility_s += time.perf_counter() - t1
        visibility_cpu_s += time.process_time() - c1
        writer.add_keyframe(k, kf, frames, vis)
    t_written = time.perf_counter()
    parts = writer.finish(record.intents)
    parts["config_hash"] = config_hash(config_record(cfg))
    map_bytes = (json.dumps(jsonable(town_to_hd_map(town)), sort_keys=True, allow_nan=False) + "\n").encode()
    with naming(staging / "maps" / "expansion" / f"{town.name}.json"):
        (staging / "maps" / "expansion").mkdir(parents=True, exist_ok=True)
        (staging / "maps" / "expansion" / f"{town.name}.json").write_bytes(map_bytes)
    parts["files"] = run_safety.staged_files(staging)
    parts_bytes = json.dumps(round_floats(parts, cfg.writer.float_decimals)).encode()
    wt = writer.timings
    return {"render_s": render_s, "visibility_s": visibility_s, "lidar_s": wt.lidar_s, "encode_s": wt.encode_s,
            "write_s": wt.write_s, "tables_s": wt.tables_s + (time.perf_counter() - t_written),
            "render_cpu_s": render_cpu_s, "visibility_cpu_s": visibility_cpu_s, "parts_bytes": parts_bytes}


def _commit(staging: Path, out: Path, name: str, parts_bytes: bytes) -> None:
    """Move a scene's files into the dataset, then its parts file, which marks it finished."""
    if run_safety.parent_gone():
        raise run_safety.ParentGone(f"{name}: the generate process is gone; not committed")
    for path in sorted(p for p in staging.rglob("*") if p.is_file()):
        target = out / path.relative_to(staging)
        target.parent.mkdir(parents=True, exist_ok=True)
        os.replace(path, target)
    write_bytes_atomic(out / STATE_DIR / "scenes" / f"{name}.json", parts_bytes)
    shutil.rmtree(staging, ignore_errors=True)


def traced_scene(cfg: GenerateConfig, index: int) -> tuple[int, dict]:
    """One scene in a Ray worker (simscenes.ray_executor); its timings say which process made it and
    whether that process built its renderer for it (only for its first scene)."""
    built = (cfg.rig_scale, cfg.cue_scale) not in _PROCESS_RENDERER
    timings = generate_scene(cfg, index)
    timings.update(pid=os.getpid(), renderer_built=built)
    return index, timings


def _scene_job(args) -> tuple[int, dict]:
    cfg, index = args
    return index, generate_scene(cfg, index)


# ---- the dataset ----

def _check_manifest(cfg: GenerateConfig, record: dict) -> None:
    """Create the manifest, or check that an existing folder was made with this configuration."""
    out = Path(cfg.out_dir)
    manifest = out / STATE_DIR / "manifest.json"
    digest = config_hash(record)
    shard = shard_record(cfg)
    if manifest.exists():
        try:
            old = json.loads(manifest.read_text())
        except (OSError, ValueError) as err:
            raise UserError(f"{manifest}: unreadable manifest ({err}); use a new --out folder") from None
        if old.get("config_hash") != digest:
            diff = sorted(k for k in set(old.get("config", {})) | set(record)
                          if old.get("config", {}).get(k) != record.get(k))
            raise UserError(f"{out} was generated with a different configuration (differs in: "
                            f"{', '.join(diff) or 'config hash'}); use a new --out folder or the same options")
        if old.get("shard") != shard.get("shard"):
            raise UserError(f"{out} holds {_shard_text(old.get('shard'))}, not {_shard_text(shard.get('shard'))}; "
                            "use a new --out folder per shard (simscenes merge joins them)")
        _check_writable(out / STATE_DIR, out)
        return
    if out.exists() and not out.is_dir():
        raise UserError(f"--out {out} is a file; give a folder")
    blocking = next((p for p in out.parents if p.exists()), None)  # exists() is False under a file
    if blocking is not None and not blocking.is_dir():
        raise UserError(f"--out {out}: {blocking} is a file, not a folder")
    if out.exists() and any(out.iterdir()):
        raise UserError(f"{out} is not empty and holds no simscenes dataset ({manifest} is missing); "
                        "use an empty or new --out folder")
    try:
        atomic_write_json(manifest, {"config_hash": digest, "config": record, **shard})
    except OSError as err:
        raise UserError(f"--out {out}: cannot write {err.filename or manifest} ({err.strerror})") from None


def shard_record(cfg: GenerateConfig) -> dict:
    """The manifest's shard entry ({} for a whole dataset, whose manifest stays as it always was)."""
    if cfg.shard is None:
        return {}
    return {"shard": {"index": cfg.shard[0], "count": cfg.shard[1], "scenes": cfg.scenes}}


def _shard_text(shard: dict | None) -> str:
    return "a whole dataset" if shard is None else \
        f"shard {shard['index']}/{shard['count']} of {shard['scenes']} scenes"


def _check_writable(folder: Path, out: Path) -> None:
    """One line naming the folder when a file cannot be made in it (read-only, no permission)."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=".write-test-", dir=folder)
        os.close(fd)
        os.unlink(tmp)
    except OSError as err:
        raise UserError(f"--out {out}: cannot write in {folder} ({err.strerror})") from None


def _load_parts(out: Path, name: str, digest: str) -> dict | None:
    """A finished scene's parts, or None if it is not (validly) finished."""
    path = out / STATE_DIR / "scenes" / f"{name}.json"
    if not path.exists():
        return None
    try:
        parts = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(parts, dict) or parts.get("config_hash") != digest:
        return None
    # A mark without a file list comes from a generator before the list existed: trusted as before.
    files = parts.get("files")
    if files is not None and not (isinstance(files, dict) and run_safety.files_complete(out, files)):
        return None
    return parts


def generate_dataset(cfg: GenerateConfig) -> dict:
    """Generate (or resume) the dataset; returns a summary with per-scene timings of this run."""
    out = Path(cfg.out_dir)
    record = config_record(cfg)
    _check_manifest(cfg, record)
    with run_safety.DatasetLock(out / STATE_DIR, out):
        run_safety.clean_stale(out, out / STATE_DIR, cfg.version_dir)
        return _generate_locked(cfg, record)


def _generate_locked(cfg: GenerateConfig, record: dict) -> dict:
    """generate_dataset's work, run while holding the dataset's lock."""
    out = Path(cfg.out_dir)
    digest = config_hash(record)
    done_dir = out / STATE_DIR / "scenes"
    extra = sorted(p.stem for p in done_dir.glob("scene-*.json")
                   if p.stem[6:].isdigit() and int(p.stem[6:]) >= cfg.scenes) if done_dir.exists() else []
    if extra:
        raise UserError(f"{out} already holds {extra[-1]} (more scenes than --scenes {cfg.scenes}); "
                        "pass a larger --scenes or use a new --out folder")
    todo = [i for i in cfg.indices if _load_parts(out, scene_name(i), digest) is None]
    timings: dict[int, dict] = {}

    bar = tqdm(total=len(cfg.indices), initial=len(cfg.indices) - len(todo), unit="scene", desc="generate",
               disable=not cfg.progress)
    try:
        if cfg.executor == "ray":
            for i, t in ray_scenes(cfg, todo, traced_scene):
                timings[i] = t
                bar.update(1)
        elif cfg.workers == 1 or len(todo) <= 1:
            for i in todo:
                timings[i] = generate_scene(cfg, i)
                bar.update(1)
        else:

            # spawn: every worker starts clean and builds its own OpenGL context and renderer.
            with mp.get_context("spawn").Pool(min(cfg.workers, len(todo)), initializer=run_safety.init_pool_worker,
                                              initargs=(os.getpid(),)) as pool:
                for i, t in pool.imap_unordered(_scene_job, [(cfg, i) for i in todo]):
                    timings[i] = t
                    bar.update(1)
    finally:
        bar.close()
    staging_root = out / STATE_DIR / "staging"
    if staging_root.is_dir() and not any(staging_root.iterdir()):
        staging_root.rmdir()
    counts, splits = None, None
    if cfg.shard is None:
        counts = write_tables(out, record, cfg.scenes)
        names = [scene_name(i) for i in range(cfg.scenes)]
        splits = {k: len(v) for k, v in split_scenes(names, cfg.writer.train_fraction, cfg.seed).items()}  # as written
    else:  # a shard is parts only: its tables (splits, the map records) need every scene, at `merge`
        missing = [i for i in cfg.indices if _load_parts(out, scene_name(i), digest) is None]
        if missing:
            raise RuntimeError(f"scene {scene_name(missing[0])} is missing after generation")
    return {"root": str(out), "version": cfg.version_dir, "generated": sorted(timings),
            "skipped": len(cfg.indices) - len(todo), "timings": timings, "counts": counts,
            "splits": splits}


def write_tables(out: Path, record: dict, scenes: int) -> dict[str, int]:
    """Assemble the global tables of a dataset whose `scenes` parts are all in place; record counts."""
    digest = config_hash(record)
    parts = []
    for i in range(scenes):
        p = _load_parts(out, scene_name(i), digest)
        if p is None:
            raise RuntimeError(f"scene {scene_name(i)} is missing")
        parts.append(p)
    generator = {"version": GENERATOR_VERSION, "dataset_version": record["version"], "preset": record["preset"],
                 "seed": record["seed"], "hide_cues": record["hide_cues"], "scenes": scenes, "config": record}
    return assemble_dataset(out, record["version"], parts, generator, WriterConfig(**record["writer"]),
                            record["seed"])
