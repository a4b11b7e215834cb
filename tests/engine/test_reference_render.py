"""The CPU reference PartRenderer (engine only): E minimal at the rendering pose, occlusion ratio and
penalty when the part hides behind the static body."""
import numpy as np

from mocap_addon.camera import Camera, look_at, make_K
from mocap_addon.reference_render import NumpyPartRenderer
from mocap_addon.rig import PARTS
from mocap_addon.skeleton import axis_angle, identity_pose, world_to_local_rotation


def test_reference_renderer_criterion(sample_rig):
    rig = sample_rig
    size = (96, 72)
    R, t = look_at([0.6, -3.0, 1.3], [0.25, 0.0, 1.15])
    cam = Camera(make_K(200.0, size), R, t, size, name="v")
    r = NumpyPartRenderer(rig, [cam])
    rng = np.random.default_rng(0)
    pose = identity_pose(rig)
    r.learn_textures({"v": (rng.random((size[1], size[0], 3)) * 255).astype(np.uint8)}, pose)
    ua = rig.role_bones("upper_arm_l")
    true = pose.copy()
    true[ua[0]] = axis_angle([1, 0, 0], 0.3)
    r.set_frame({"v": r.render(true, 0)[0]})
    r.begin_part(ua, pose)
    P = np.repeat(pose[None], 5, 0)
    for k, a in enumerate([0.3, 0.1, 0.5, 0.0, 0.6]):
        P[k, ua[0]] = axis_angle([1, 0, 0], a)
    res = r.evaluate(P)
    assert np.argmin(res.E) == 0 and res.error[0] < 1.0, res.E
    assert (res.visible > 0).all() and not res.low_confidence.any()
    # swing the arm behind the torso (seen from the front): fewer visible than unoccluded pixels
    b = ua[0]
    d = (rig.bone_tails[b] - rig.bone_heads[b]) / np.linalg.norm(rig.bone_tails[b] - rig.bone_heads[b])
    tgt = np.array([-0.6, 0.8, -0.4]) / np.linalg.norm([-0.6, 0.8, -0.4])  # inwards and backwards
    back = pose.copy()
    back[b] = world_to_local_rotation(rig, pose, b, axis_angle(np.cross(d, tgt), np.arccos(d @ tgt)))
    rb = r.evaluate(back)
    assert rb.occlusion_ratio[0] < 0.3 and rb.low_confidence[0]
    assert rb.E[0] > rb.error[0] + 0.5 * r.penalty  # the penalty makes hiding expensive
    V = r.occlusion_ratios(pose, [PARTS.index("upper_arm_l"), PARTS.index("torso")])
    assert 0.5 < V[0] <= 1.0 and 0 < V[1] < 1.0
