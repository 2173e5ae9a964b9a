"""The one Kalman measurement update every measurement type uses: pure, Joseph form."""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
from scipy.linalg import lapack
from scipy.special import chdtri

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class EkfUpdate:
    """Result of one update.

    Attributes
    ----------
    x : numpy.ndarray (n,)
        Posterior state (for the error-state filter: the correction to inject).
    P : numpy.ndarray (n, n)
        Posterior covariance.
    y : numpy.ndarray (m,)
        Innovation (residual before the update), read-only.
    nis : float
        Squared Mahalanobis distance ``y^T S^-1 y`` (chi-square with m dof if consistent).
    mahalanobis : float
        ``sqrt(nis)`` (filterpy's ``mahalanobis``).
    S : numpy.ndarray (m, m)
        Innovation covariance ``H P H^T + R`` (computed when first read).
    """

    x: np.ndarray
    P: np.ndarray
    y: np.ndarray
    nis: float
    mahalanobis: float
    _H: np.ndarray = field(repr=False, default=None)
    _P_prior: np.ndarray = field(repr=False, default=None)
    _R: np.ndarray = field(repr=False, default=None)

    @property
    def S(self) -> np.ndarray:
        return self._H @ self._P_prior @ self._H.T + self._R


# Above this many rows (with a diagonal R) the information form is cheaper: measured 75 vs 90 us
# at 48 rows and 86 vs 329 us at 96 (where OpenBLAS starts threading the m x m factorisation,
# which costs milliseconds on a busy 2-core machine); below it the direct form is (53 vs 72 us at 32).
INFO_FORM_MIN_ROWS = 40


def spd_inverse(A: np.ndarray) -> np.ndarray:
    """The inverse of a symmetric positive definite ``A`` from its Cholesky factor:
    ``L^-T L^-1``, with LAPACK's triangular inverse (``dtrtri``).

    Three times cheaper than ``numpy.linalg.cholesky`` then ``numpy.linalg.inv`` of the factor at
    the 8-48 rows of a frame's update (a general LU of a triangular matrix; measured 56 vs 187 us
    at 32 rows), and cheaper than ``numpy.linalg.inv`` of ``A`` itself.

    Raises
    ------
    numpy.linalg.LinAlgError
        If ``A`` is not positive definite (a NaN in it gives NaNs, as numpy's would).
    """
    L, info = lapack.dpotrf(A, lower=1, clean=1)
    if info != 0:
        raise np.linalg.LinAlgError("matrix is not positive definite")
    Li, info = lapack.dtrtri(L, lower=1)
    if info != 0:
        raise np.linalg.LinAlgError("singular Cholesky factor")
    return Li.T @ Li


def _is_diagonal(R: np.ndarray) -> bool:
    return not np.any(R - np.diag(np.diagonal(R)))


def ekf_update(x: np.ndarray, P: np.ndarray, H: np.ndarray, r: np.ndarray, R: np.ndarray,
               R_inv: np.ndarray | None = None) -> EkfUpdate:
    """Kalman update with a residual given by the caller.

    Parameters
    ----------
    x : numpy.ndarray (n,)
        Prior state (zeros for an error-state filter).
    P : numpy.ndarray (n, n)
        Prior covariance (positive definite).
    H : numpy.ndarray (m, n)
        Measurement Jacobian at the prior.
    r : numpy.ndarray (m,)
        Residual ``z - h(x)`` (the caller's residual handles angles/manifolds).
    R : numpy.ndarray (m, m)
        Measurement noise covariance.
    R_inv : numpy.ndarray (m, m), optional
        Its inverse, when the caller has it cheaply (a block-diagonal ``R``): lets a large
        non-diagonal ``R`` take the information form too.

    Returns
    -------
    EkfUpdate
        ``x + K r`` and the Joseph-form covariance ``(I-KH) P (I-KH)^T + K R K^T``, which stays
        symmetric positive definite even with a slightly sub-optimal gain (Bucy & Joseph 1968;
        filterpy's ``ExtendedKalmanFilter.update`` uses the same form).

    Notes
    -----
    With a diagonal ``R`` and more than 40 rows (a frame with 6+ tags), the gain comes
    from the information form ``K = (P^-1 + H^T R^-1 H)^-1 H^T R^-1`` (Woodbury), which only
    factors n x n matrices (on a diagonally scaled P for conditioning); the m x m ``S`` is never
    factored. Both forms give the same K; the unit tests check it against filterpy.

    Raises
    ------
    numpy.linalg.LinAlgError
        If ``S`` (or ``P``) is not positive definite.
    """
    n, m = P.shape[0], H.shape[0]
    known = np.diagonal(P) <= 0.0
    if known.any():
        # States held exactly (zero variance, e.g. switched-off gain states) take no correction;
        # the information form needs a P it can invert, so update the others alone.
        if np.any(P[known] != 0.0):
            raise np.linalg.LinAlgError("P must be positive semi-definite")
        idx = np.flatnonzero(~known)
        sub = ekf_update(x[idx], P[np.ix_(idx, idx)], H[:, idx], r, R, R_inv)
        x_new, P_new = x.copy(), np.zeros_like(P)
        x_new[idx] = sub.x
        P_new[np.ix_(idx, idx)] = sub.P
        return EkfUpdate(x_new, P_new, r, sub.nis, sub.mahalanobis, H, P, R)
    diagonal = R_inv is None and m > INFO_FORM_MIN_ROWS and _is_diagonal(R)
    if m > INFO_FORM_MIN_ROWS and (diagonal or R_inv is not None):
        d = np.sqrt(np.diagonal(P))
        if diagonal:
            w = 1.0 / np.diagonal(R)
            if np.any(~np.isfinite(w)) or np.any(w <= 0):
                raise np.linalg.LinAlgError("R must be positive definite")
        if np.any(d <= 0) or not np.all(np.isfinite(d)):
            raise np.linalg.LinAlgError("P must be positive definite")
        Pn = P / np.outer(d, d)
        Hn = H * d  # H D
        HtW = Hn.T * w if diagonal else Hn.T @ R_inv
        try:
            Pn_inv = spd_inverse(Pn)
        except np.linalg.LinAlgError:
            # a P a little off positive definite (rounding): A below can still be, as before
            Pn_inv = np.linalg.inv(Pn)
        A = Pn_inv + HtW @ Hn
        A = 0.5 * (A + A.T)
        Ainv = spd_inverse(A)  # raises LinAlgError if not PD
        K = d[:, None] * (Ainv @ HtW)  # D A^-1 (H D)^T W
        b = HtW @ r
        rWr = r @ (w * r) if diagonal else r @ (R_inv @ r)
        nis = float(rWr - b @ (Ainv @ b))
        KR = K * np.diagonal(R) if diagonal else K @ R
    else:
        S = H @ P @ H.T + R
        Sinv = spd_inverse(S)  # raises LinAlgError if not PD
        K = P @ H.T @ Sinv
        nis = float(r @ Sinv @ r)
        KR = K @ R
    IKH = np.eye(n) - K @ H
    P_new = IKH @ P @ IKH.T + KR @ K.T
    P_new = 0.5 * (P_new + P_new.T)
    nis = max(nis, 0.0)
    return EkfUpdate(x + K @ r, P_new, r, nis, float(np.sqrt(nis)), H, P, R)


@lru_cache(maxsize=512)
def chi2_gate(dof: int, probability: float) -> float:
    """Chi-square quantile: the NIS threshold that a consistent innovation of ``dof`` passes with
    ``probability``.

    ``scipy.special.chdtri`` is the inverse survival function of ``scipy.stats.chi2`` (the same
    number as ``chi2.ppf``), without importing ``scipy.stats`` (about a second at start-up).
    """
    return float(chdtri(dof, 1.0 - probability))
