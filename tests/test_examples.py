"""Every flock example runs in its smoke setting, writes its picture, and reduces
its keyframe error by a stated factor. (The cloth examples are tested in
test_cloth.py.)"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import load_example
from PIL import Image


def assert_picture(path):
    img = np.asarray(Image.open(path).convert("L"), dtype=float)
    assert img.shape[0] > 100 and img.shape[1] > 100
    assert img.std() > 5  # not blank


@pytest.mark.parametrize("name, factor", [("flock_shapes", 10.0), ("flock_path", 5.0)])
def test_flock_example_smoke(name, factor, tmp_path):
    result = load_example(name).main(smoke=True, out=tmp_path)
    before, after = np.max(result["before"]), np.max(result["after"])
    assert after * factor <= before, (before, after)
    assert_picture(result["picture"])


def test_compare_example_smoke(tmp_path):
    result = load_example("flock_compare").main(smoke=True, out=tmp_path)
    sols = result["solutions"]
    a, b = sols["L-BFGS-B"], sols["IPOPT"]
    before = np.max(result["before"])
    for sol in (a, b):
        assert np.max(sol.keyframe_errors) * 10 <= before
    # the two optimisers land on comparable objectives
    assert abs(a.objective - b.objective) <= 0.1 * max(a.objective, b.objective)
    assert_picture(result["picture"])
