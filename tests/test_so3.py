from typing import Any

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from core.so3 import (
    cumulative_product,
    exp_so3,
    hat,
    inplane_exp,
    inplane_right_jacobian,
    log_so3,
    right_jacobian,
)

vec2 = arrays(np.float64, (5, 2), elements=st.floats(-3.0, 3.0))
vec3 = arrays(np.float64, (3,), elements=st.floats(-3.0, 3.0))


@given(vec2)
def test_inplane_matches_general_and_is_orthonormal(a: Any) -> None:
    a3 = np.c_[a, np.zeros(len(a))]
    R = inplane_exp(a)
    np.testing.assert_allclose(R, exp_so3(a3), atol=1e-13)
    np.testing.assert_allclose(
        R @ R.transpose(0, 2, 1), np.broadcast_to(np.eye(3), R.shape), atol=1e-13
    )
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)
    np.testing.assert_allclose(inplane_right_jacobian(a), right_jacobian(a3)[:, :, :2], atol=1e-12)


@given(vec3)
def test_log_inverts_exp(phi: Any) -> None:
    if np.linalg.norm(phi) < np.pi - 1e-3:
        np.testing.assert_allclose(log_so3(exp_so3(phi)), phi, atol=1e-9)


@settings(max_examples=30)
@given(vec3, vec3)
def test_right_jacobian_by_finite_differences(phi: Any, d: Any) -> None:
    h = 1e-6
    d = d / (np.linalg.norm(d) + 1e-12)
    lhs = log_so3(exp_so3(phi).T @ exp_so3(phi + h * d)) / h
    np.testing.assert_allclose(lhs, right_jacobian(phi) @ d, atol=1e-5)


def test_hat_is_cross_product() -> None:
    rng = np.random.default_rng(0)
    u, v = rng.normal(size=(2, 4, 3))
    np.testing.assert_allclose((hat(u) @ v[:, :, None])[:, :, 0], np.cross(u, v), atol=1e-15)


def test_cumulative_product_is_prefix_product() -> None:
    R = exp_so3(np.random.default_rng(1).normal(size=(13, 3)))
    P = cumulative_product(R)
    acc = np.eye(3)
    for i in range(13):
        acc = acc @ R[i]
        np.testing.assert_allclose(P[i], acc, atol=1e-13)


def test_the_planar_form_is_one_conversion_both_ways() -> None:
    """core/planar.py: complex nodes and 3-vectors give the same [x, z] (the wire's, the
    recording's)."""
    from core.planar import xz, xz_points

    rng = np.random.default_rng(3)
    p3 = rng.normal(size=(7, 3)) * 50.0
    p3[:, 1] = 0.0
    nodes = p3[:, 0] + 1j * p3[:, 2]
    assert xz_points(nodes) == xz_points(p3) == [[float(x), float(z)] for x, _, z in p3]
    assert all(isinstance(v, float) for p in xz_points(nodes) for v in p)
    assert xz(p3[2]) == [float(p3[2, 0]), float(p3[2, 2])]
