"""Looking at a nuScenes-layout dataset and at predictions: rerun recordings and static pictures.

    scene.DatasetView(root).scene(name)  -> SceneView (keyframes, cameras, boxes, futures, cues, map)
    results.load_results(path)           -> predicted agents per sample token
    recording.write_recording(...)       -> .rrd with a default blueprint (3D view over 2x3 cameras)
    pictures.camera_mosaic / birds_eye   -> PNG-ready arrays
    outputs.visualize(...)               -> all of it for one scene (what the CLIs call)

Both `vip3d visualize` and `simscenes view` use this package (simscenes may import vip3d, never the
reverse); it reads datasets through `vip3d.data`'s reader and results through the evaluator's parser.
"""
