"""renderers: trimesh assets and the pyrender/OSMesa six-camera renderer (RGB, depth, instance ids).

Modules (import what you need; nothing here imports pyrender, so `renderers.rig` works without OpenGL):
    rig          nuScenes camera rig: CAMERA_NAMES, Camera, CameraRig, nuscenes_rig(scale)
    types        renderer inputs: AgentKind, LampState, AgentVisual, LaneMarking, Building, StaticWorld
    assets       agent meshes (vehicles with lamp groups, pedestrians with a turnable head, clutter)
    static_mesh  the town's static geometry merged into one mesh
    renderer     SixCameraRenderer, CameraFrame (imports pyrender; applies gl_fixes first)
    gl_fixes     numpy-2 / PyOpenGL / OSMesa shader-cache fixes for pyrender 0.1.45
    shading      Lambert lit shader installed into pyrender's shader cache
    visibility   visibility_fractions, visibility_token (nuScenes bins "1".."4"), boxes_2d
    cue_pixels   cue_masks: which pixels of a frame show an agent's lamps / head (from ids + depth)
    sample_world a small hand-made town and agent set for tests, benchmarks and previews
"""
