"""The shipped perception weights: listed with their sha256, each with a card that they reproduce.

The slow test regenerates each card's check dataset (generation is deterministic: the same seed
gives the same tables and images on any machine) and evaluates the weights' detector on it: the
card's AP must come back to 1e-3 in the precision this host's image convolutions run in.
"""
import importlib.util
import json
from pathlib import Path

import pytest

from simscenes.cli import main as simscenes
from vip3d.weights import MANIFEST, file_sha256

WEIGHTS = Path(__file__).resolve().parents[1] / "weights"
BENCH = Path(__file__).resolve().parents[1] / "benchmarks" / "perception_card.py"


def _cards() -> list[dict]:
    return [json.loads(p.read_text()) for p in sorted(WEIGHTS.glob("*.card.json"))]


def test_every_card_names_a_listed_file_with_its_sha256():
    cards = _cards()
    assert cards, "weights/ ships no card"
    listed = dict(line.split()[::-1] for line in (WEIGHTS / MANIFEST).read_text().splitlines())
    for card in cards:
        path = WEIGHTS / card["weights"]
        assert path.stat().st_size <= 15 * 2**20
        assert listed[card["weights"]] == card["sha256"] == file_sha256(path)


@pytest.mark.slow
@pytest.mark.parametrize("card", _cards(), ids=lambda c: c["weights"])
def test_shipped_weights_reproduce_their_card(card, tmp_path):
    check = card["check"]
    assert simscenes(["generate", "--out", str(tmp_path / "data"), *check["generate"], "--no-progress"]) == 0
    spec = importlib.util.spec_from_file_location("perception_card", BENCH)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    got = bench.card_figures(WEIGHTS / card["weights"], tmp_path / "data", check["split"])
    expected = check["figures"][got["precision"]]
    for band in ("full", "within_30m"):
        for cls, figures in expected[band].items():
            for name in ("AP@2m", "AP@4m", "mAP"):
                assert got[band][cls][name] == pytest.approx(figures[name], abs=1e-3), (band, cls, name)
