"""Arm DOFs (thesis 7.2) on the sample rig."""
import numpy as np
import pytest

from mocap_addon.errors import MocapError
from mocap_addon.joints import DOF_NAMES, ArmDofs, JointConfig, elbow_flexion, swing_twist
from mocap_addon.skeleton import identity_pose, posed_joints


@pytest.fixture(scope="module", params=["l", "r"])
def arm(request, sample_rig):
    return ArmDofs(sample_rig, request.param)


def _rand_params(arm, n, seed=0):
    rng = np.random.default_rng(seed)
    lo, hi = np.radians([-80, -80, -80, 5, -80]), np.radians([80, 80, 80, 140, 80])
    return rng.uniform(lo, hi, size=(n, 5))


def test_rest_params_give_rest_pose(arm, sample_rig):
    P = arm.apply(identity_pose(sample_rig), arm.rest_params())
    assert np.allclose(P[0], identity_pose(sample_rig), atol=1e-12)
    assert 0 < np.degrees(arm.elbow_rest) < 60       # the A-pose has slightly bent elbows


def test_roundtrip_vectorised(arm, sample_rig):
    p = _rand_params(arm, 16)
    poses = arm.apply(identity_pose(sample_rig), p)
    assert poses.shape == (16, sample_rig.n_bones, 3, 3)
    back = np.array([arm.params_from_pose(q) for q in poses])
    assert np.allclose(back, p, atol=1e-9)


def test_elbow_is_anatomical_flexion_and_hinge_in_arm_plane(arm, sample_rig):
    p = _rand_params(arm, 8, seed=3)
    for q, pp in zip(arm.apply(identity_pose(sample_rig), p), p):
        # equal up to the rig's hinge-axis misalignment with the shoulder->elbow line (~0.2 deg)
        assert abs(np.degrees(elbow_flexion(sample_rig, q, arm) - pp[3])) < 0.5
    # changing only the elbow moves the wrist within the plane normal to the posed hinge axis
    base = p[0].copy()
    h0, t0 = posed_joints(sample_rig, arm.apply(identity_pose(sample_rig), base)[0])
    base2 = base.copy()
    base2[3] += 0.4
    h1, t1 = posed_joints(sample_rig, arm.apply(identity_pose(sample_rig), base2)[0])
    from mocap_addon.skeleton import forward_kinematics
    G = forward_kinematics(sample_rig, arm.apply(identity_pose(sample_rig), base)[0])
    par = sample_rig.bone_parents[arm.fore[0]]   # hinge axis in world: the unposed child frame's x
    hinge = G[par, :3, :3] @ sample_rig.bone_rest[par].T @ sample_rig.bone_rest[arm.fore[0]][:, 0]
    wrist0, wrist1 = t0[arm.fore[-1]], t1[arm.fore[-1]]
    assert abs((wrist1 - wrist0) @ hinge) < 1e-9
    assert np.allclose(h1[arm.fore[0]], h0[arm.fore[0]])   # the elbow itself does not move


def test_twists_keep_joint_positions(arm, sample_rig):
    p = _rand_params(arm, 1, seed=5)[0]
    h0, t0 = posed_joints(sample_rig, arm.apply(identity_pose(sample_rig), p)[0])
    q = p.copy()
    q[4] += 1.0                               # forearm twist: wrist stays (role bones are colinear)
    h1, t1 = posed_joints(sample_rig, arm.apply(identity_pose(sample_rig), q)[0])
    assert np.linalg.norm(t1[arm.fore[-1]] - t0[arm.fore[-1]]) < 2e-3
    q = p.copy()
    q[2] += 1.0                               # shoulder twist: elbow stays, wrist swings round
    h2, t2 = posed_joints(sample_rig, arm.apply(identity_pose(sample_rig), q)[0])
    assert np.linalg.norm(h2[arm.fore[0]] - h0[arm.fore[0]]) < 1e-2   # 01/02 bones not quite colinear
    assert np.linalg.norm(t2[arm.fore[-1]] - t0[arm.fore[-1]]) > 0.05
    # the twist is shared by the role's bones (ROLE_TWIST_RULE)
    P = arm.apply(identity_pose(sample_rig), q)[0]
    _, tw = swing_twist(P[arm.upper])
    assert np.allclose(tw, q[2] / len(arm.upper))


def test_config_from_dict():
    cfg = JointConfig.from_dict({"limits": {"elbow": [0, 140]}, "fixed": ["forearm_twist"]})
    lo, hi = cfg.bounds()
    assert np.isclose(np.degrees(hi[3]), 140)
    assert cfg.free((3, 4)) == (3,)
    with pytest.raises(MocapError, match="elbw"):
        JointConfig.from_dict({"limits": {"elbw": [0, 1]}})
    with pytest.raises(MocapError, match="below"):
        JointConfig.from_dict({"limits": {"elbow": [10, 0]}})
    assert len(DOF_NAMES) == 5


def test_missing_role_names_it(sample_rig):
    rig = sample_rig.copy()
    del rig.roles["forearm_r"]
    with pytest.raises(MocapError, match="forearm_r"):
        ArmDofs(rig, "r")


def test_config_from_take_blocks():
    cfg = JointConfig.from_take({"elbow": {"flexion": [0, 120]}, "shoulder": {"twist": [-45, 45]}}, ["forearm"])
    assert cfg.limits["elbow"] == (0.0, 120.0) and cfg.limits["shoulder_twist"] == (-45.0, 45.0)
    assert cfg.fixed == ("forearm_twist",)
    with pytest.raises(MocapError, match="knee"):
        JointConfig.from_take({"knee": {"flexion": [0, 1]}})
    with pytest.raises(MocapError, match="wrist"):
        JointConfig.from_take({}, ["wrist"])


def test_axis_rotation_is_the_right_handed_rotation_about_the_axis():
    """``axis_rotation`` (closed form) against Rodrigues' formula and a quarter turn worked by hand."""
    from mocap_addon.joints import axis_rotation, rotvec_to_matrix

    a = np.random.default_rng(0).uniform(-3.0, 3.0, (4, 5))
    for axis in range(3):
        v = np.zeros(a.shape + (3,))
        v[..., axis] = a
        assert np.allclose(axis_rotation(axis, a), rotvec_to_matrix(v), atol=1e-14)
    # a quarter turn about z takes x to y, about x takes y to z, about y takes z to x
    for axis, src, dst in ((2, 0, 1), (0, 1, 2), (1, 2, 0)):
        e = np.eye(3)[src]
        assert np.allclose(axis_rotation(axis, np.pi / 2) @ e, np.eye(3)[dst], atol=1e-15)
