"""Background plates learned while tracking (mocap_addon.background): what is learned, where, and how
a known pixel follows a change."""
import numpy as np
import pytest

from mocap_addon.background import BackgroundPlates
from mocap_addon.camera import Camera, look_at, make_K
from mocap_addon.errors import MocapError


def _cam(name="c", size=(40, 30)):
    R, t = look_at([0.0, -3.0, 0.0], [0.0, 0.0, 0.0])
    return Camera(make_K(40.0, size), R, t, size, name=name)


def test_learns_only_outside_the_dilated_puppet_and_blends_at_its_rate():
    cam = _cam()
    w, h = cam.size
    depth = np.full((h, w), np.inf, np.float32)
    depth[10:20, 15:25] = 2.0  # the puppet covers a 10 x 10 block
    bg = BackgroundPlates([cam], margin_px=3, rate=0.25)
    bg.update({"c": np.full((h, w, 3), 200, np.uint8)}, [depth])
    known = bg.plates["c"][..., 3] > 0.5
    yy, xx = np.mgrid[0:h, 0:w]
    near = (yy >= 7) & (yy < 23) & (xx >= 12) & (xx < 28)  # the block grown by the 3 px margin
    assert known[~near].all()
    assert not known[9:21, 14:26].any()  # at least a pixel of margin on every side
    assert np.allclose(bg.plates["c"][known, :3], 200 / 255.0)
    assert bg.known_fraction()["c"] == pytest.approx(known.mean())
    # a known pixel moves by ``rate`` towards a new observation; the block stays unknown
    bg.update({"c": np.full((h, w, 3), 100, np.uint8)}, [depth])
    assert np.allclose(bg.plates["c"][0, 0, :3], (200 + 0.25 * (100 - 200)) / 255.0)
    assert not (bg.plates["c"][..., 3] > 0.5)[10:20, 15:25].any()
    # once the puppet has moved away, the block is learned from the frame where it is free
    bg.update({"c": np.full((h, w, 3), 50, np.uint8)}, [np.full((h, w), np.inf, np.float32)])
    assert np.allclose(bg.plates["c"][15, 20, :3], 50 / 255.0)


def test_bad_input_is_named():
    cam = _cam()
    with pytest.raises(MocapError, match="rate"):
        BackgroundPlates([cam], rate=0.0)
    bg = BackgroundPlates([cam])
    with pytest.raises(MocapError, match="view c: depth map is 10x10"):
        bg.update({"c": np.zeros((30, 40, 3), np.uint8)}, [np.zeros((10, 10))])
