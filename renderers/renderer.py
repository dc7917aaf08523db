"""The six-camera pyrender/OSMesa renderer: RGB, depth and instance ids per camera.

One `SixCameraRenderer` per process (an OSMesa context is not shareable across processes). Per
scene, `set_scene` builds the static town into one mesh and one node per agent part (a body node;
pedestrians also get a head node). Per keyframe, `render` only moves nodes, rewrites the lamp
colours of agents whose lamp state changed (in the uploaded vertex buffer), turns heads, and draws
two passes per camera: a lit pass (RGB and depth) and a flat segmentation pass whose node colours
encode instance ids (static geometry is drawn black = background, so it still occludes).
pyrender's cost is per node and per draw call, so agents whose bounding sphere is outside a
camera's frustum are hidden for that camera; the lit pass uses a Lambert shader (shading.py).
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from renderers import gl_fixes
from renderers.assets import AgentAsset, TriangleSoup, agent_pose, build_agent_asset, head_pose, lamp_colors
from renderers.rig import CameraRig
from renderers.static_mesh import static_world_soup
from renderers.types import AgentKind, AgentVisual, LampState, StaticWorld

gl_fixes.apply()
import pyrender  # noqa: E402  (after the fixes: PYOPENGL_PLATFORM must be set first)
from OpenGL import GL  # noqa: E402

from renderers.shading import install_lambert  # noqa: E402

CV_TO_GL = np.diag([1.0, -1.0, -1.0, 1.0])  # T_world_cam_gl = T_world_cam_cv @ CV_TO_GL
SKY = (0.62, 0.75, 0.9)
_DARK = LampState(headlights_on=False)


@dataclass(frozen=True)
class Lighting:
    """A day scene: sun (directional) plus ambient.

    Attributes:
        sun_intensity: directional light intensity (pyrender units).
        sun_elevation_deg: sun height above the horizon [deg].
        sun_azimuth_deg: direction the sun shines *from*, counter-clockwise from +x [deg].
        ambient: ambient light added to every surface (fraction of its colour).
    """

    sun_intensity: float = 3.0
    sun_elevation_deg: float = 50.0
    sun_azimuth_deg: float = 35.0
    ambient: float = 0.35


DAY = Lighting()


@dataclass
class CameraFrame:
    """One camera's output at one keyframe.

    Attributes:
        name: camera name.
        rgb: (H, W, 3) uint8.
        depth: (H, W) float32, metres along the optical axis (z), 0 where nothing was hit (None when
            rendered with depth=False).
        instance: (H, W) int32, AgentVisual.instance_id of the visible agent, 0 = background
            (None when rendered with instance=False).
    """

    name: str
    rgb: np.ndarray
    depth: np.ndarray
    instance: np.ndarray


def id_to_color(instance_id: int) -> tuple[int, int, int]:
    """Segmentation colour of an instance id: its 24 bits as (low, mid, high) bytes."""
    if not 0 <= instance_id < 1 << 24:
        raise ValueError(f"instance_id must be in [0, 2^24), got {instance_id}")
    return (instance_id & 255, (instance_id >> 8) & 255, (instance_id >> 16) & 255)


def color_to_id(seg_rgb: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 segmentation colours -> (H, W) int32 ids (inverse of `id_to_color`)."""
    c = seg_rgb.astype(np.int32)
    return c[..., 0] | (c[..., 1] << 8) | (c[..., 2] << 16)


def effective_lamps(agent: AgentVisual, hide_cues: bool) -> LampState:
    """Lamp state actually drawn: parked cars and non-vehicles dark; hide_cues turns cue lamps off."""
    if agent.kind not in (AgentKind.CAR, AgentKind.TRUCK, AgentKind.BUS):
        return _DARK
    lamps = agent.lamps
    if hide_cues:
        lamps = LampState(headlights_on=lamps.headlights_on)
    return lamps


def _primitive_mesh(soup: TriangleSoup, colors: np.ndarray, material) -> pyrender.Mesh:
    prim = pyrender.Primitive(positions=soup.positions, normals=soup.normals, color_0=colors,
                              material=material, mode=pyrender.constants.GLTF.TRIANGLES)
    return pyrender.Mesh(primitives=[prim])


_ASSETS: dict[tuple, AgentAsset] = {}


def _cached_asset(agent: AgentVisual, cue_scale: float) -> AgentAsset:
    """Agent meshes are pure functions of kind, size, colour and cue scale: build each once per process."""
    key = (agent.kind, tuple(np.round(np.asarray(agent.size_wlh, dtype=float), 4)),
           tuple(np.round(np.asarray(agent.color, dtype=float), 4)), float(cue_scale))
    asset = _ASSETS.get(key)
    if asset is None:
        if len(_ASSETS) > 4096:  # bounded: a long run with ever-new sizes must not grow without end
            _ASSETS.clear()
        asset = _ASSETS[key] = build_agent_asset(agent.kind, agent.size_wlh, agent.color, cue_scale)
    return asset


def _extent_m(asset: AgentAsset) -> float:
    """Largest distance [m] of the agent's vertices from its box centre, for any head yaw."""
    r = float(np.linalg.norm(asset.body.positions, axis=1).max(initial=0.0))
    if asset.head is not None:
        p = asset.head.positions.astype(np.float64)
        r = max(r, float(np.hypot(np.linalg.norm(p[:, :2], axis=1) + np.linalg.norm(asset.head_pivot[:2]),
                                  p[:, 2] + asset.head_pivot[2]).max()))
    return r


class _AgentNodes:
    """The nodes of one agent; lamp switches rewrite the body's vertex buffer in place.

    Switching lamps by swapping meshes would make pyrender delete and re-upload a primitive
    (new buffers and vertex arrays) on every blink. Instead the body primitive stays uploaded
    and its interleaved vertex data (pyrender's layout for position + normal + colour: 10 floats
    per vertex) is rewritten with one glBufferSubData.
    """

    def __init__(self, agent: AgentVisual, scene, material, cue_scale: float = 1.0):
        self.kind = agent.kind
        self.size_wlh = np.asarray(agent.size_wlh, dtype=float)
        self.asset: AgentAsset = _cached_asset(agent, cue_scale)
        # The box's bounding sphere, widened where scaled cues stick out of the box (at cue_scale 1
        # every vertex is inside the box, so this is the box's half diagonal).
        self.radius_m = max(0.5 * float(np.linalg.norm(self.size_wlh)), _extent_m(self.asset))
        self.lamps = effective_lamps(agent, hide_cues=False)
        body = self.asset.body
        self._colors: dict[LampState, np.ndarray] = {}
        mesh = _primitive_mesh(body, self._colors_for(self.lamps), material)
        self._prim = mesh.primitives[0]
        if self._prim.tangents is not None or self._prim.texcoord_0 is not None or self._prim.texcoord_1 is not None:
            raise RuntimeError("agent primitives must hold only positions, normals and colours")
        self._vertex_data = np.ascontiguousarray(
            np.hstack([body.positions, body.normals, self._prim.color_0]).astype(np.float32))
        self.body = scene.add(mesh, pose=agent_pose(agent))
        self.head = None
        if self.asset.head is not None:
            head_mesh = _primitive_mesh(self.asset.head, self.asset.head.colors, material)
            self.head = scene.add(head_mesh, pose=agent_pose(agent))
        self.nodes = [n for n in (self.body, self.head) if n is not None]

    def _colors_for(self, lamps: LampState) -> np.ndarray:
        c = self._colors.get(lamps)
        if c is None:
            c = self._colors[lamps] = lamp_colors(self.asset.body, lamps).astype(np.float32)
        return c

    def set_lamps(self, lamps: LampState) -> None:
        """Recolour the lamp vertices (the GL context must be current)."""
        if lamps == self.lamps:
            return
        self.lamps = lamps
        colors = self._colors_for(lamps)
        if not self._prim._buffers:  # not uploaded yet: pyrender will upload color_0 as it is
            self._prim.color_0 = colors
            return
        self._vertex_data[:, 6:10] = colors
        GL.glBindBuffer(GL.GL_ARRAY_BUFFER, self._prim._buffers[0])
        GL.glBufferSubData(GL.GL_ARRAY_BUFFER, 0, self._vertex_data.nbytes, self._vertex_data)
        GL.glBindBuffer(GL.GL_ARRAY_BUFFER, 0)

    def set_visible(self, visible: bool) -> None:
        """Show or hide every part."""
        for n in self.nodes:
            n.mesh.is_visible = visible


class SixCameraRenderer:
    """Renders the six cameras of a rig with pyrender under OSMesa (one instance per process).

    `cue_scale` enlarges the cue lamps and pedestrians' heads of every agent it draws
    (assets.build_agent_asset); 1 = realistic.
    """

    def __init__(self, rig: CameraRig, znear_m: float = 0.1, zfar_m: float = 200.0, lighting: Lighting = DAY,
                 cue_scale: float = 1.0):
        sizes = {(c.width, c.height) for c in rig}
        if len(sizes) != 1:
            raise ValueError(f"all cameras of the rig must share one image size, got {sizes}")
        if not (math.isfinite(cue_scale) and cue_scale > 0):
            raise ValueError(f"cue_scale must be a finite number > 0, got {cue_scale}")
        self.rig = rig
        self.znear_m, self.zfar_m, self.lighting = znear_m, zfar_m, lighting
        self.cue_scale = float(cue_scale)
        (self.width, self.height), = sizes
        self._gl = pyrender.OffscreenRenderer(self.width, self.height)
        if not hasattr(self._gl, "_platform") or not hasattr(self._gl, "_renderer"):
            raise gl_fixes.RendererSetupError(
                f"pyrender {pyrender.__version__}: OffscreenRenderer has no _platform/_renderer; "
                "renderers/renderer.py was written for pyrender 0.1.45")
        self.program_cache = install_lambert(self._gl)
        self._material = pyrender.MetallicRoughnessMaterial(
            baseColorFactor=(1.0, 1.0, 1.0, 1.0), metallicFactor=0.0, roughnessFactor=0.9)
        self._scene = None
        self._static = None  # (StaticWorld, its pyrender mesh)
        self._agents: dict[int, _AgentNodes] = {}
        self._seg_map: dict = {}
        self._frustum = [self._frustum_normals(c.K) for c in rig]

    def _frustum_normals(self, K: np.ndarray) -> np.ndarray:
        """(4, 3) unit inward normals of the side planes (through the optical centre), OpenCV axes."""
        fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
        n = np.array([[fx, 0, cx], [-fx, 0, self.width - cx], [0, fy, cy], [0, -fy, self.height - cy]])
        return n / np.linalg.norm(n, axis=1, keepdims=True)

    def set_scene(self, static: StaticWorld, agents: Sequence[AgentVisual]) -> None:
        """Build the scene for a new town/scene: static geometry once, nodes for every agent."""
        ids = [a.instance_id for a in agents]
        if len(set(ids)) != len(ids) or any(i < 1 for i in ids):
            raise ValueError("agent instance_ids must be unique and >= 1 within a scene")
        scene = pyrender.Scene(bg_color=(*SKY, 1.0), ambient_light=(self.lighting.ambient,) * 3)
        # The same town object (several scenes per town) reuses its mesh, already uploaded.
        if self._static is None or self._static[0] is not static:
            soup = static_world_soup(static)
            self._static = (static, _primitive_mesh(soup, soup.colors, self._material))
        static_node = scene.add(self._static[1])
        self._seg_map = {static_node: (0, 0, 0)}
        self._cam_nodes = []
        for cam in self.rig:
            K = cam.K
            pc = pyrender.IntrinsicsCamera(K[0, 0], K[1, 1], K[0, 2], K[1, 2], znear=self.znear_m, zfar=self.zfar_m)
            self._cam_nodes.append(scene.add(pc, pose=np.eye(4)))
        el, az = math.radians(self.lighting.sun_elevation_deg), math.radians(self.lighting.sun_azimuth_deg)
        to_sun = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
        # A directional light shines along its node's -z: put +z towards the sun.
        z = to_sun
        x = np.cross([0.0, 0.0, 1.0], z)
        x /= np.linalg.norm(x)
        T_sun = np.eye(4)
        T_sun[:3, :3] = np.stack([x, np.cross(z, x), z], axis=1)
        scene.add(pyrender.DirectionalLight(color=np.ones(3), intensity=self.lighting.sun_intensity), pose=T_sun)
        self._agents = {}
        for a in agents:
            nodes = _AgentNodes(a, scene, self._material, self.cue_scale)
            self._agents[a.instance_id] = nodes
            for n in nodes.nodes:
                self._seg_map[n] = id_to_color(a.instance_id)
            nodes.set_visible(False)
        self._max_id = max(self._agents, default=0)
        self._scene = scene

    def _pose_agents(self, agents: Sequence[AgentVisual], hide_cues: bool) -> list[tuple[_AgentNodes, np.ndarray]]:
        """Move, relamp and turn the heads of this keyframe's agents; returns them in order."""
        shown = []
        for a in agents:
            nodes = self._agents.get(a.instance_id)
            if nodes is None:
                raise ValueError(f"agent {a.instance_id} was not given to set_scene for this scene")
            T = agent_pose(a)
            self._scene.set_pose(nodes.body, T)
            nodes.set_lamps(effective_lamps(a, hide_cues))
            if nodes.head is not None:
                self._scene.set_pose(nodes.head, head_pose(T, nodes.asset.head_pivot, a, hide_cues))
            shown.append((nodes, T[:3, 3]))  # (nodes, box centre (3,) global)
        return shown

    def render(self, T_global_ego: np.ndarray, agents: Sequence[AgentVisual], hide_cues: bool = False,
               instance: bool = True, depth: bool = True) -> list[CameraFrame]:
        """Render all cameras at ego pose `T_global_ego` (4, 4); agents not listed are hidden.

        instance=False skips the segmentation pass (about a third of the time), depth=False the
        depth read-back: frames then carry None there.
        """
        if self._scene is None:
            raise RuntimeError("call set_scene(static, agents) before render()")
        for nodes in self._agents.values():
            nodes.set_visible(False)
        self._gl._platform.make_current()  # lamp switches write into GL buffers
        shown = self._pose_agents(agents, hide_cues)
        centres = np.array([c for _, c in shown]).reshape(-1, 3)
        radii = np.array([n.radius_m for n, _ in shown])
        frames = []
        for i, cam in enumerate(self.rig):
            T_global_cam = np.asarray(T_global_ego, dtype=float) @ cam.T_ego_cam
            self._scene.set_pose(self._cam_nodes[i], T_global_cam @ CV_TO_GL)
            self._scene.main_camera_node = self._cam_nodes[i]
            # Hide agents whose bounding sphere lies outside this camera's frustum (pure speed).
            T_cam_global = np.linalg.inv(T_global_cam)
            pc = centres @ T_cam_global[:3, :3].T + T_cam_global[:3, 3]
            inside = (pc @ self._frustum[i].T >= -radii[:, None]).all(axis=1)
            inside &= (pc[:, 2] > self.znear_m - radii) & (pc[:, 2] < self.zfar_m + radii)
            for (nodes, _), vis in zip(shown, inside):
                nodes.set_visible(bool(vis))
            self._draw(pyrender.RenderFlags.NONE)
            rgb = self._read_rgba()[..., :3].copy()
            z = self._read_depth() if depth else None
            ids = None
            if instance:
                self._draw(pyrender.RenderFlags.SEG, self._seg_map)
                ids = self._read_ids()
            frames.append(CameraFrame(cam.name, rgb, z, ids))
        return frames

    # The passes call pyrender's inner Renderer directly, as OffscreenRenderer.render does under
    # OSMesa (which has no framebuffer objects), but read back only what each pass needs.
    def _draw(self, flags, seg_map=None) -> None:
        self._gl._platform.make_current()
        self._gl._renderer.render(self._scene, flags, seg_map)
        GL.glBindFramebuffer(GL.GL_READ_FRAMEBUFFER, 0)  # read OSMesa's own buffer, like pyrender
        GL.glReadBuffer(GL.GL_FRONT)

    def _read_rgba(self) -> np.ndarray:
        """(H, W, 4) uint8 of the last pass, top row first."""
        buf = GL.glReadPixels(0, 0, self.width, self.height, GL.GL_RGBA, GL.GL_UNSIGNED_BYTE)
        return np.frombuffer(buf, dtype=np.uint8).reshape(self.height, self.width, 4)[::-1]

    def _read_depth(self) -> np.ndarray:
        """(H, W) float32 z-distance [m] of the last pass (0 = nothing), from the 24-bit depth buffer."""
        buf = GL.glReadPixels(0, 0, self.width, self.height, GL.GL_DEPTH_COMPONENT, GL.GL_FLOAT)
        d = np.frombuffer(buf, dtype=np.float32).reshape(self.height, self.width)[::-1]
        n, f = np.float32(self.znear_m), np.float32(self.zfar_m)
        # Window depth d in [0, 1] -> NDC 2d - 1 -> eye z for a perspective projection (as pyrender),
        # in float32: z = 2nf / (f + n - (2d - 1)(f - n)) = nf / (f - d (f - n)).
        z = (n * f) / (f - d * (f - n))
        z[d >= 1.0] = 0.0
        return z

    def _read_ids(self) -> np.ndarray:
        """(H, W) int32 instance ids decoded from the segmentation pass."""
        rgba = np.ascontiguousarray(self._read_rgba())
        ids = (rgba.view("<u4")[..., 0] & 0xFFFFFF).astype(np.int32)
        # Flat colours without blending only ever give known ids; anything else counts as background.
        if ids.max() > self._max_id:
            ids[ids > self._max_id] = 0
        return ids

    def close(self) -> None:
        """Free the OpenGL context."""
        if self._gl is not None:
            self._gl.delete()
            self._gl = None
