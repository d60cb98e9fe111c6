"""Unit-quaternion helpers (x, y, z, w): composition, averaging, tangent-space angles.

Quaternions are never averaged component-wise: ``q`` and ``-q`` are the same rotation, and
the component mean of rotations is not a rotation. Means use Markley's eigenvector method
(the dominant eigenvector of the weighted sum of outer products ``q q^T``), which is sign-blind.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def quaternion_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a ⊗ b`` of quaternions (x, y, z, w).

    Parameters
    ----------
    a, b : array, shape (..., 4)

    Returns
    -------
    array, shape (..., 4)
    """
    ax, ay, az, aw = np.moveaxis(np.asarray(a, dtype=float), -1, 0)
    bx, by, bz, bw = np.moveaxis(np.asarray(b, dtype=float), -1, 0)
    return np.stack(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ],
        axis=-1,
    )


def quaternion_conjugate(q: np.ndarray) -> np.ndarray:
    """Inverse of unit quaternions, shape (..., 4)."""
    q = np.asarray(q, dtype=float)
    return np.concatenate([-q[..., :3], q[..., 3:]], axis=-1)


def rotvec_to_quaternion(rotvec: np.ndarray) -> np.ndarray:
    """Rotation vectors (axis × angle, radians), shape (..., 3) → quaternions (..., 4)."""
    rotvec = np.asarray(rotvec, dtype=float)
    return Rotation.from_rotvec(rotvec.reshape(-1, 3)).as_quat().reshape(*rotvec.shape[:-1], 4)


def quaternion_to_rotvec(q: np.ndarray) -> np.ndarray:
    """Quaternions, shape (..., 4) → rotation vectors (..., 3), angle in [0, π]."""
    q = np.asarray(q, dtype=float)
    return Rotation.from_quat(q.reshape(-1, 4)).as_rotvec().reshape(*q.shape[:-1], 3)


def mean_quaternion(q: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """Weighted mean rotation by Markley's eigenvector method.

    Parameters
    ----------
    q : array, shape (n, 4)
        Unit quaternions (x, y, z, w); signs may be mixed.
    weights : array, shape (n,), optional
        Non-negative weights; uniform when omitted.

    Returns
    -------
    array, shape (4,)
        The mean, with w >= 0.
    """
    q = np.asarray(q, dtype=float)
    w = np.ones(q.shape[0]) if weights is None else np.asarray(weights, dtype=float)
    m = (q * w[:, None]).T @ q
    _, vectors = np.linalg.eigh(m)
    mean = vectors[:, -1]
    return mean if mean[3] >= 0 else -mean


def align_signs(q: np.ndarray) -> np.ndarray:
    """Flip signs along a sequence so consecutive quaternions lie in the same hemisphere.

    Parameters
    ----------
    q : array, shape (n_steps, 4)

    Returns
    -------
    array, shape (n_steps, 4)
    """
    q = np.array(q, dtype=float, copy=True)
    dots = np.einsum("ij,ij->i", q[1:], q[:-1])
    # Cumulative parity of sign flips: a negative dot means the next one lies opposite.
    flips = np.concatenate([[1.0], np.cumprod(np.where(dots < 0, -1.0, 1.0))])
    return q * flips[:, None]


def relative_rotvec(q: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Each orientation relative to ``reference``, in the reference's body frame.

    ``log(reference⁻¹ ⊗ q)``: a tangent-space vector whose z component is the twist about the
    reference's z axis (for a tool, its pointing axis).

    Parameters
    ----------
    q : array, shape (n_steps, 4)
    reference : array, shape (4,) or (n_steps, 4)

    Returns
    -------
    array, shape (n_steps, 3)
        Rotation vectors in radians.
    """
    return quaternion_to_rotvec(quaternion_multiply(quaternion_conjugate(reference), q))
