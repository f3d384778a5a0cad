"""Properties of rigid / similarity transforms and rotations (any leading shape, float32 and float64)."""

from __future__ import annotations

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from amb3r.errors import InputError
from amb3r.geometry import (
    apply_transform,
    average_quaternions,
    average_transforms,
    camera_centers,
    compose,
    extrinsic_to_pose,
    inverse_rigid,
    inverse_sim3,
    make_transform,
    matrix_to_quaternion,
    pose_to_extrinsic,
    quaternion_multiply,
    quaternion_to_matrix,
    rotation_angle,
    slerp,
    standardize_quaternion,
    to_3x4,
    to_homogeneous,
)

DTYPES = [torch.float32, torch.float64]
SETTINGS = settings(max_examples=30, deadline=None)
SEEDS = st.integers(0, 2**31 - 1)
LEAD = st.lists(st.integers(1, 3), min_size=0, max_size=3).map(tuple)


def _tol(dtype: torch.dtype) -> float:
    return 1e-5 if dtype == torch.float32 else 1e-11


def _quat(shape, gen, dtype):
    q = torch.randn(tuple(shape) + (4,), generator=gen, dtype=torch.float64)
    return (q / q.norm(dim=-1, keepdim=True)).to(dtype)


def _rigid(shape, gen, dtype, scale=None):
    rot = quaternion_to_matrix(_quat(shape, gen, torch.float64))
    t = torch.randn(tuple(shape) + (3,), generator=gen, dtype=torch.float64) * 2
    return make_transform(rot, t, scale).to(dtype)


@pytest.mark.parametrize("dtype", DTYPES)
@SETTINGS
@given(seed=SEEDS, lead=LEAD)
def test_quaternion_matrix_round_trip(dtype, seed, lead):
    gen = torch.Generator().manual_seed(seed)
    q = _quat(lead, gen, dtype)
    rot = quaternion_to_matrix(q)
    assert rot.shape == lead + (3, 3) and rot.dtype == dtype
    eye = torch.eye(3, dtype=dtype).expand_as(rot)
    tol = _tol(dtype)
    assert torch.allclose(rot @ rot.transpose(-1, -2), eye, atol=tol * 10)
    assert torch.allclose(torch.linalg.det(rot), torch.ones(lead, dtype=dtype), atol=tol * 10)
    q2 = matrix_to_quaternion(rot)
    assert (q2[..., 3] >= 0).all()
    assert torch.allclose(q2, standardize_quaternion(q), atol=tol * 10)


@pytest.mark.parametrize("dtype", DTYPES)
@SETTINGS
@given(seed=SEEDS, lead=LEAD)
def test_quaternion_product_is_matrix_product(dtype, seed, lead):
    gen = torch.Generator().manual_seed(seed)
    a, b = _quat(lead, gen, dtype), _quat(lead, gen, dtype)
    lhs = quaternion_to_matrix(quaternion_multiply(a, b))
    assert torch.allclose(lhs, quaternion_to_matrix(a) @ quaternion_to_matrix(b), atol=_tol(dtype) * 10)


@pytest.mark.parametrize("dtype", DTYPES)
@SETTINGS
@given(seed=SEEDS, lead=LEAD, n=st.integers(1, 5), similarity=st.booleans())
def test_inverse_apply_is_identity(dtype, seed, lead, n, similarity):
    gen = torch.Generator().manual_seed(seed)
    scale = (0.5 + torch.rand(lead, generator=gen, dtype=torch.float64) * 2) if similarity else None
    tr = _rigid(lead, gen, dtype, scale)
    pts = torch.randn(lead + (n, 3), generator=gen, dtype=torch.float64).to(dtype)
    inv = inverse_sim3(tr) if similarity else inverse_rigid(tr)
    tol = _tol(dtype) * 100
    assert torch.allclose(apply_transform(inv, apply_transform(tr, pts)), pts, atol=tol)
    eye = torch.eye(4, dtype=dtype).expand(lead + (4, 4))
    assert torch.allclose(compose(tr, inv), eye, atol=tol)
    assert torch.allclose(compose(inv, tr), eye, atol=tol)
    # 3x4 form gives the same inverse, in 3x4 form
    inv34 = inverse_sim3(to_3x4(tr)) if similarity else inverse_rigid(to_3x4(tr))
    assert inv34.shape == lead + (3, 4)
    assert torch.allclose(to_homogeneous(inv34), inv, atol=tol)
    if not similarity:
        assert torch.allclose(inv, torch.linalg.inv(tr.double()).to(dtype), atol=tol)


@pytest.mark.parametrize("dtype", DTYPES)
@SETTINGS
@given(seed=SEEDS, lead=LEAD)
def test_compose_matches_sequential_application(dtype, seed, lead):
    gen = torch.Generator().manual_seed(seed)
    a, b = _rigid(lead, gen, dtype), _rigid(lead, gen, dtype, 1.7)
    pts = torch.randn(lead + (4, 3), generator=gen, dtype=torch.float64).to(dtype)
    expected = apply_transform(a, apply_transform(b, pts))
    tol = _tol(dtype) * 100
    assert torch.allclose(apply_transform(compose(a, b), pts), expected, atol=tol)
    assert compose(to_3x4(a), to_3x4(b)).shape == lead + (3, 4)
    assert torch.allclose(to_homogeneous(compose(to_3x4(a), to_3x4(b))), a @ b, atol=tol)


@pytest.mark.parametrize("dtype", DTYPES)
@SETTINGS
@given(seed=SEEDS, lead=LEAD)
def test_extrinsic_pose_round_trip(dtype, seed, lead):
    gen = torch.Generator().manual_seed(seed)
    ext = to_3x4(_rigid(lead, gen, dtype))
    pose = extrinsic_to_pose(ext)
    assert pose.shape == lead + (4, 4)
    tol = _tol(dtype) * 100
    assert torch.allclose(pose_to_extrinsic(pose), ext, atol=tol)
    # the camera centre maps to the camera origin, and is the pose's translation
    centre = camera_centers(ext)
    assert torch.allclose(pose[..., :3, 3], centre, atol=tol)
    origin = apply_transform(ext, centre[..., None, :])[..., 0, :]
    assert torch.allclose(origin, torch.zeros_like(origin), atol=tol)


def test_apply_transform_broadcasts_over_image_points():
    gen = torch.Generator().manual_seed(0)
    tr = _rigid((2,), gen, torch.float64)
    pts = torch.randn(2, 3, 4, 3, generator=gen, dtype=torch.float64)
    out = apply_transform(tr, pts)
    assert out.shape == (2, 3, 4, 3)
    assert torch.allclose(out[1, 2, 3], tr[1, :3, :3] @ pts[1, 2, 3] + tr[1, :3, 3])
    with pytest.raises(InputError):
        apply_transform(torch.eye(5), pts)


@pytest.mark.parametrize("dtype", DTYPES)
@SETTINGS
@given(seed=SEEDS, lead=LEAD, angle=st.floats(0.0, 3.1))
def test_rotation_angle_recovers_axis_angle(dtype, seed, lead, angle):
    gen = torch.Generator().manual_seed(seed)
    axis = torch.randn(lead + (3,), generator=gen, dtype=torch.float64)
    axis = axis / axis.norm(dim=-1, keepdim=True)
    dq = torch.cat(
        [axis * math.sin(angle / 2), torch.full(lead + (1,), math.cos(angle / 2), dtype=torch.float64)], -1
    )
    r0 = quaternion_to_matrix(_quat(lead, gen, torch.float64))
    r1 = r0 @ quaternion_to_matrix(dq)
    got = rotation_angle(r0.to(dtype), r1.to(dtype))
    atol = 2e-3 if dtype == torch.float32 else 1e-6  # arccos is ill-conditioned near 0 and pi
    assert torch.allclose(got.double(), torch.full(lead, angle, dtype=torch.float64), atol=atol)
    assert torch.allclose(
        rotation_angle(r0, r1, degrees=True),
        torch.full(lead, math.degrees(angle), dtype=torch.float64),
        atol=1e-4,
    )


@pytest.mark.parametrize("dtype", DTYPES)
@SETTINGS
@given(seed=SEEDS, lead=LEAD)
def test_slerp_endpoints_and_midpoint(dtype, seed, lead):
    gen = torch.Generator().manual_seed(seed)
    q0, q1 = _quat(lead, gen, dtype), _quat(lead, gen, dtype)
    tol = _tol(dtype) * 100
    r0, r1 = quaternion_to_matrix(q0), quaternion_to_matrix(q1)
    assert torch.allclose(quaternion_to_matrix(slerp(q0, q1, 0.0)), r0, atol=tol)
    assert torch.allclose(quaternion_to_matrix(slerp(q0, q1, 1.0)), r1, atol=tol)
    mid = quaternion_to_matrix(slerp(q0, q1, 0.5))
    full = rotation_angle(r0.double(), r1.double())
    atol = 5e-3 if dtype == torch.float32 else 1e-6
    assert torch.allclose(rotation_angle(r0.double(), mid.double()), full / 2, atol=atol)
    assert torch.allclose(rotation_angle(mid.double(), r1.double()), full / 2, atol=atol)
    assert torch.allclose(slerp(q0, q1, 0.3).norm(dim=-1), torch.ones(lead, dtype=dtype), atol=tol)


def test_slerp_takes_the_shorter_arc_and_handles_identical_inputs():
    q = torch.tensor([0.0, 0.0, math.sin(0.1), math.cos(0.1)], dtype=torch.float64)
    assert torch.allclose(slerp(q, q, 0.4), q)
    # -q is the same rotation: interpolating towards it must stay at q's rotation
    out = slerp(q, -q, 0.5)
    assert torch.allclose(quaternion_to_matrix(out), quaternion_to_matrix(q), atol=1e-12)


@pytest.mark.parametrize("dtype", DTYPES)
@SETTINGS
@given(seed=SEEDS, n=st.integers(1, 6), lead=st.lists(st.integers(1, 2), max_size=2).map(tuple))
def test_average_of_identical_transforms_is_that_transform(dtype, seed, n, lead):
    gen = torch.Generator().manual_seed(seed)
    tr = _rigid(lead, gen, dtype)
    stack = tr[..., None, :, :].expand(lead + (n, 4, 4))
    weights = torch.rand(lead + (n,), generator=gen, dtype=torch.float64).to(dtype)
    tol = _tol(dtype) * 100
    assert torch.allclose(average_transforms(stack, weights), tr, atol=tol)
    assert torch.allclose(average_transforms(stack, torch.zeros_like(weights)), tr, atol=tol)


def test_average_transforms_weights_and_sign_flips():
    gen = torch.Generator().manual_seed(1)
    a, b = _rigid((), gen, torch.float64), _rigid((), gen, torch.float64)
    stack = torch.stack([a, b])
    # all weight on one transform returns it
    assert torch.allclose(
        average_transforms(stack, torch.tensor([0.0, 2.0], dtype=torch.float64)), b, atol=1e-12
    )
    # zero weights mean uniform: translation is the plain mean
    uni = average_transforms(stack, torch.zeros(2, dtype=torch.float64))
    assert torch.allclose(uni[:3, 3], (a[:3, 3] + b[:3, 3]) / 2)
    # the rotation of two equal-weight rotations is their geodesic midpoint
    ang = rotation_angle(a, b)
    assert torch.allclose(rotation_angle(a, uni), ang / 2, atol=1e-9)
    # quaternion mean ignores the sign of each quaternion
    q = matrix_to_quaternion(stack[:, :3, :3])
    w = torch.tensor([0.5, 0.5], dtype=torch.float64)
    m1 = average_quaternions(q, w)
    m2 = average_quaternions(torch.stack([q[0], -q[1]]), w)
    assert torch.allclose(quaternion_to_matrix(m1), quaternion_to_matrix(m2), atol=1e-12)
    with pytest.raises(InputError):
        average_transforms(stack, torch.ones(3))


# --- NumPy input: the trajectory / COLMAP files convert without torch, through the same lines ---


def test_rotations_numpy_match_torch_and_scipy():
    import numpy as np
    from scipy.spatial.transform import Rotation

    from amb3r.geometry.rotations import (
        matrix_to_quaternion,
        quaternion_multiply,
        quaternion_to_matrix,
        rotation_angle,
    )

    rot = Rotation.random(500, random_state=3)
    q = rot.as_quat()  # (x, y, z, w), scipy as an independent oracle
    m = rot.as_matrix()
    ref = np.where(q[:, 3:] < 0, -q, q)
    assert isinstance(quaternion_to_matrix(q), np.ndarray)
    np.testing.assert_allclose(quaternion_to_matrix(q), m, atol=1e-12)
    np.testing.assert_allclose(quaternion_to_matrix(3.0 * q), m, atol=1e-12)  # implicit normalisation
    np.testing.assert_allclose(matrix_to_quaternion(m), ref, atol=1e-12)
    # torch gives the same numbers from the same lines
    tq = matrix_to_quaternion(torch.from_numpy(m))
    assert isinstance(tq, torch.Tensor)
    np.testing.assert_allclose(tq.numpy(), matrix_to_quaternion(m), atol=1e-15)
    tm = quaternion_to_matrix(torch.from_numpy(q)).numpy()
    np.testing.assert_allclose(tm, quaternion_to_matrix(q), atol=1e-15)
    prod = quaternion_multiply(q[:250], q[250:])
    np.testing.assert_allclose(quaternion_to_matrix(prod), m[:250] @ m[250:], atol=1e-12)
    rel = (rot[:250].inv() * rot[250:]).magnitude()
    np.testing.assert_allclose(rotation_angle(m[:250], m[250:]), rel, atol=1e-6)
    # a float32-orthonormal matrix: normalize=True gives a unit quaternion
    noisy = m.astype(np.float32).astype(np.float64) * (1 + 1e-6)
    assert np.abs(np.linalg.norm(matrix_to_quaternion(noisy, normalize=True), axis=-1) - 1).max() < 1e-14
    assert np.abs(np.linalg.norm(matrix_to_quaternion(noisy), axis=-1) - 1).max() > 1e-8


def test_rotation_magnitude_accurate_near_zero_and_pi():
    import numpy as np
    from scipy.spatial.transform import Rotation

    from amb3r.geometry.rotations import rotation_angle, rotation_magnitude

    angles = np.array([1e-9, 1e-6, 1e-3, 0.5, 3.0, np.pi - 1e-7])
    axes = Rotation.random(len(angles), random_state=1).as_rotvec()
    axes /= np.linalg.norm(axes, axis=-1, keepdims=True)
    m = Rotation.from_rotvec(axes * angles[:, None]).as_matrix()
    np.testing.assert_allclose(rotation_magnitude(m), angles, rtol=1e-6, atol=1e-15)
    deg = rotation_magnitude(torch.from_numpy(m), degrees=True).numpy()
    np.testing.assert_allclose(deg, np.degrees(angles), rtol=1e-6, atol=1e-13)
    # the arccos of the trace loses small angles: the reason RPE uses the magnitude
    assert rotation_angle(m[:1], np.eye(3)[None])[0] == 0.0


def test_rotations_reject_other_types():
    from amb3r.geometry.rotations import quaternion_to_matrix

    with pytest.raises(TypeError, match="numpy.ndarray or torch.Tensor"):
        quaternion_to_matrix([0.0, 0.0, 0.0, 1.0])
