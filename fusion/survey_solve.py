"""Solving the survey's problem: Levenberg-Marquardt on the Huber cost through the Schur complement
on the tags, the pixel sigma from the data, the covariance at the solution, and the tags whose
residuals stay inconsistent (references in ``fusion.survey``)."""

from __future__ import annotations

import logging
import math

import numpy as np
import scipy.sparse as sp

from fusion.survey_problem import _Problem
from fusion.survey_types import SurveyOptions

log = logging.getLogger(__name__)


def _adjust(frames, selected, cam0, known, sizes, in_ba, prior_by_id, anchors, camera, opt, progress) -> dict:
    slot = {t: k for k, t in enumerate(in_ba)}
    obs_cam, obs_tag, obs_px = [], [], []
    for ci, i in enumerate(selected):
        for tid, px in frames[i].tags.items():
            if tid in slot:
                obs_cam.append(ci)
                obs_tag.append(slot[tid])
                obs_px.append(np.asarray(px, float))
    free = np.array([t not in anchors for t in in_ba])
    prior_tag = None if anchors else np.array([t in prior_by_id for t in in_ba])
    prob = _Problem(camera, [cam0[i] for i in selected], [known[t] for t in in_ba],
                    np.array([sizes[t] for t in in_ba]), free, np.array(obs_cam), np.array(obs_tag),
                    np.array(obs_px), [frames[i].up_cam for i in selected], prior_tag, opt)
    x = np.zeros(prob.n_params)
    r0, _ = prob.reprojection(x)
    rms_before = float(np.sqrt(np.mean(np.sum(r0**2, axis=-1))))
    sigma_px = 1.0
    passes = 2
    iterations = 0
    converged = False
    for p in range(passes):
        prob.update_corner_sigma(x, sigma_px)
        stage = f"adjust (pass {p + 1} of {passes})"
        tick = None if progress is None else (lambda k, s=stage: progress(s, k, opt.max_iterations))
        x, its, converged = _levenberg_marquardt(prob, x, opt, tick)
        iterations += its
        if p == passes - 1:
            break
        # The pixel sigma from the data: a robust spread of the corner residuals, normalised by
        # the range / angle inflation of each corner; the last pass runs with it.
        r, _ = prob.reprojection(x)
        z = (r / (prob.corner_sigma / sigma_px)[..., None]).ravel()
        sigma_px = max(0.02, float(1.4826 * np.median(np.abs(z - np.median(z)))))
    f = prob.residuals(x)
    w = _huber_weights(f, opt.huber_sigmas)
    J = sp.diags(np.sqrt(w)) @ prob.jacobian(x, f)
    m, n = len(f), prob.n_params
    variance_factor = float(np.sum(_huber_rho(f, opt.huber_sigmas)) / max(m - n, 1))
    H = (J.T @ J).tocsr()
    r, _ = prob.reprojection(x)
    rho = _lag1_correlation(r / prob.corner_sigma[..., None], prob.obs_tag)
    # Corner errors of nearby frames are alike (same geometry, same blur): n correlated views are
    # worth fewer independent ones; an AR(1) sequence's variance of the mean grows (1 + rho) / (1 - rho).
    inflation = (1.0 + rho) / (1.0 - rho)
    cov_rest = (np.linalg.pinv(_schur(H, 6 * prob.nc, 0.0)[0], hermitian=True)
                * max(variance_factor, 1.0) * inflation)
    R_cam, p_cam, R_tag, p_tag, tilt = prob.unpack(x)
    tilt_deg = (round(math.degrees(float(np.linalg.norm(tilt))), 4) if prob.n_tilt else None)
    return {
        "problem": prob, "x": x, "in_ba": in_ba, "slot": slot, "selected": selected,
        "residual_px": r, "sigma_px": round(sigma_px, 4), "variance_factor": round(variance_factor, 3),
        "frame_correlation": round(rho, 3), "covariance_inflation": round(inflation, 3),
        "rms_after": float(np.sqrt(np.mean(np.sum(r**2, axis=-1)))), "before": rms_before,
        "R_cam": R_cam, "p_cam": p_cam, "R_tag": R_tag, "p_tag": p_tag, "cov_rest": cov_rest,
        "tilt_deg": tilt_deg,
        "solver": {"method": "Levenberg-Marquardt, Schur complement on the tags, Huber IRLS",
                   "parameters": n, "residuals": m, "iterations": iterations,
                   "converged": bool(converged)},
    }


def _lag1_correlation(z: np.ndarray, obs_tag: np.ndarray) -> float:
    """Correlation of a tag's whitened corner residuals (K, 4, 2) between consecutive adjusted frames,
    pooled over tags (observations come in frame order), clipped to [0, 0.95]."""
    num = den = 0.0
    zf = z.reshape(len(z), -1)
    for k in np.unique(obs_tag):
        zk = zf[obs_tag == k]
        if len(zk) < 3:
            continue
        zk = zk - zk.mean(axis=0)
        num += float(np.sum(zk[1:] * zk[:-1]))
        den += float(np.sum(zk * zk))
    return float(np.clip(num / den, 0.0, 0.95)) if den > 0 else 0.0


def _huber_weights(f: np.ndarray, c: float) -> np.ndarray:
    a = np.abs(f)
    return np.where(a <= c, 1.0, c / np.maximum(a, 1e-300))


def _huber_rho(f: np.ndarray, c: float) -> np.ndarray:
    a = np.abs(f)
    return np.where(a <= c, f * f, 2.0 * c * a - c * c)


def _levenberg_marquardt(prob: _Problem, x: np.ndarray, opt: SurveyOptions,
                         tick) -> tuple[np.ndarray, int, bool]:
    """Minimise the Huber cost of ``prob.residuals`` from ``x``: Gauss-Newton steps on the
    iteratively reweighted problem, damped (Marquardt's diagonal scaling) until the cost falls.

    References
    ----------
    Triggs et al. 2000, sec. 4.3 (damping) and 6.1 (the reduced camera / structure system).
    """
    c = opt.huber_sigmas
    f = prob.residuals(x)
    cost = float(np.sum(_huber_rho(f, c)))
    lam = 1e-4
    nc6 = 6 * prob.nc
    it = 0
    for it in range(1, opt.max_iterations + 1):
        w = np.sqrt(_huber_weights(f, c))
        J = sp.diags(w) @ prob.jacobian(x, f)
        H = (J.T @ J).tocsr()
        g = J.T @ (w * f)
        while True:
            S, solve = _schur(H, nc6, lam)
            try:
                dx = solve(S, g)
            except np.linalg.LinAlgError:
                dx = None
            if dx is not None and np.all(np.isfinite(dx)):
                x_new = x + dx
                f_new = prob.residuals(x_new)
                cost_new = float(np.sum(_huber_rho(f_new, c)))
                if cost_new <= cost:
                    break
            lam *= 10.0
            if lam > 1e8:
                return x, it, True  # no step lowers the cost: at the minimum
        rel = (cost - cost_new) / max(cost, 1e-300)
        x, f, cost = x_new, f_new, cost_new
        lam = max(lam / 10.0, 1e-9)
        if tick is not None:
            tick(it)
        if rel < opt.rel_tolerance:
            return x, it, True
    return x, it, False


def _schur(H: sp.csr_matrix, n_cam: int, lam: float):
    """The reduced (tag) system of ``H`` damped by ``lam`` (Marquardt), and a solver of the whole
    system ``(H + lam diag H) dx = -g`` through it. ``H[:n_cam, :n_cam]`` is block-diagonal,
    one 6 x 6 block a camera."""
    d = H.diagonal()
    Hcc = H[:n_cam, :n_cam].tocoo()
    nc = n_cam // 6
    A = np.zeros((nc, 6, 6))
    A[Hcc.row // 6, Hcc.row % 6, Hcc.col % 6] = Hcc.data
    k6 = np.arange(6)
    A[:, k6, k6] += lam * d[:n_cam].reshape(nc, 6) + 1e-12 * (1.0 + d[:n_cam].reshape(nc, 6))
    Ainv = sp.block_diag(list(np.linalg.inv(A)), format="csr")
    B = H[:n_cam, n_cam:]
    C = H[n_cam:, n_cam:].toarray()
    C[np.diag_indices_from(C)] += lam * d[n_cam:]
    AinvB = Ainv @ B
    S = C - (B.T @ AinvB).toarray()

    def solve(S_, g):
        gc, gt = g[:n_cam], g[n_cam:]
        dt = np.linalg.solve(S_, -gt + AinvB.T @ gc) if len(gt) else np.zeros(0)
        dc = Ainv @ (-gc - B @ dt)
        return np.concatenate([dc, dt])

    return S, solve


def _inconsistent(solved: dict, opt: SurveyOptions) -> list[tuple[int, float]]:
    """Tags whose median view's whitened corner RMS exceeds the limit times the median tag's, the worst
    first (one round at a time drops only those well above it: a bad tag also raises its
    neighbours' residuals)."""
    prob: _Problem = solved["problem"]
    z = solved["residual_px"] / prob.corner_sigma[..., None]
    per_obs = np.mean(z.reshape(len(z), -1) ** 2, axis=1)
    rms = {}
    for tid, k in solved["slot"].items():
        sel = prob.obs_tag == k
        if np.any(sel):  # the median view: one bad detection (a corner off by pixels) is no reason
            rms[tid] = float(np.sqrt(np.median(per_obs[sel])))
    typical = float(np.median(list(rms.values()))) if rms else 1.0
    out = [(tid, v / typical) for tid, v in rms.items() if v > opt.inconsistent_rms_sigmas * typical]
    out.sort(key=lambda v: -v[1])
    if out:
        out = [v for v in out if v[1] > 0.5 * out[0][1]]
    return out
