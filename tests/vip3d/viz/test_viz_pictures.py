"""Pictures: sizes, and boxes drawn at the pixels the projection (worked by hand) puts them."""
import numpy as np
import pytest
from PIL import Image
from viz_fixtures import CAR_TRACK, IMAGE_WH, fake_dataset, fake_results

from vip3d.viz.colors import CLASS_COLORS, track_color
from vip3d.viz.pictures import birds_eye, camera_mosaic, save_png
from vip3d.viz.results import load_results
from vip3d.viz.scene import DatasetView


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("pics")
    root = fake_dataset(tmp / "ds")
    scene = DatasetView(root).scene("scene-0000")
    results = load_results(fake_results(root, tmp / "results.json"))
    frame = scene.frames[0]
    preds = [p for p in results.by_sample[frame.sample_token] if p.score >= 0.3]
    return scene, frame, preds


def test_mosaic_layout_and_projected_box(data):
    _, frame, _ = data
    m = camera_mosaic(frame)
    w, h = IMAGE_WH
    assert m.shape == (2 * h, 3 * w, 3) and m.dtype == np.uint8
    # The car ahead's rear face at keyframe 0: ego x = 10 - 4.5/2 = 7.75 m, CAM_FRONT 1.701 m ahead
    # of the ego origin, so depth 6.049 m; its left edge (ego y = 0.95, camera at y = 0.016) lands at
    # u = 816.27/8 - (1266.42/8) * 0.934 / 6.049 = 77.59, from the roof (v = 58.85) to the ground
    # (v = 100.53). CAM_FRONT is the middle tile of the top row.
    vehicle = list(CLASS_COLORS["vehicle"])
    assert m[80, w + 77].tolist() == vehicle
    assert m[58, w + 77].tolist() == vehicle and m[100, w + 77].tolist() == vehicle
    assert m[80, w + 80].tolist() != vehicle and m[104, w + 77].tolist() != vehicle
    # The back-left camera (first tile of the bottom row) sees no box: below its name, the plain JPEG.
    jpeg = np.asarray(Image.open(frame.camera("CAM_BACK_LEFT").image_path).convert("RGB"))
    assert (m[h + 16:, :w] == jpeg[16:]).all()


def test_birds_eye_boxes(data):
    scene, frame, preds = data
    b = birds_eye(frame, scene.map, preds, extent_m=40.0, size_px=800)
    assert b.shape == (800, 800, 3)
    # Ego point (x, y) -> row (40 - x) * 10, col (40 - y) * 10. Inside the car ahead's box at ego
    # (9, 0.5): its class colour at alpha 0.35 over white.
    expected = 255 * 0.65 + np.array(CLASS_COLORS["vehicle"]) * 0.35
    np.testing.assert_allclose(b[310, 395], expected, atol=1.5)
    # Its prediction (0.5 m ahead) has its right edge at ego y = -0.95 -> col 409.5, in the track colour.
    assert b[310, 409].tolist() == list(track_color(CAR_TRACK))
    # Far from everything: white.
    assert b[700, 100].tolist() == [255, 255, 255]


def test_save_png_round_trip(tmp_path, data):
    _, frame, _ = data
    m = camera_mosaic(frame)
    path = save_png(m, tmp_path / "sub" / "mosaic.png")
    assert (np.asarray(Image.open(path)) == m).all()
    assert sorted(p.name for p in (tmp_path / "sub").iterdir()) == ["mosaic.png"]  # no temp file left
