"""vip3d.jsonable: the project's objects as plain JSON data."""
import enum
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vip3d.jsonable import jsonable


class Colour(enum.Enum):
    RED = "red"


@dataclass
class Box:
    size: tuple
    colour: Colour


def test_every_kind_becomes_plain_json():
    obj = {"box": Box((np.float32(0.5), 2), Colour.RED), 3: np.arange(3, dtype=np.int64),
           "where": Path("a/b"), "flag": np.bool_(True), "n": np.int32(7)}
    out = jsonable(obj)
    assert out == {"box": {"size": [0.5, 2], "colour": "red"}, "3": [0, 1, 2], "where": "a/b", "flag": True, "n": 7}
    assert type(out["box"]["size"][0]) is float and type(out["n"]) is int and type(out["flag"]) is bool
    assert json.dumps(out) == ('{"box": {"size": [0.5, 2], "colour": "red"}, "3": [0, 1, 2], "where": "a/b", '
                               '"flag": true, "n": 7}')


def test_nan_stays_unless_a_replacement_is_given():
    obj = {"a": [float("nan"), np.float64("nan"), 1.5], "b": np.float32(2.0)}
    kept = jsonable(obj)
    assert math.isnan(kept["a"][0]) and math.isnan(kept["a"][1]) and kept["a"][2] == 1.5
    assert jsonable(obj, nan=None) == {"a": [None, None, 1.5], "b": 2.0}
