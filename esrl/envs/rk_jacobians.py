"""Explicit Euler / classic RK4 steps with the exact Jacobians of the result.

One recursion shared by the env's symbolic model (``SymbolicModel.step_with_jacobians``) and the
policy derivers' prediction model (``esrl.derivers.model_step.ModelStep.step_jac``): the stage
Jacobians are chained through the stages, d k_2/dx = A_2 (I + h/2 A_1) and so on, and the
substeps by Jx <- Sx Jx, Ju <- Sx Ju + Su.
"""
from __future__ import annotations

import numpy as np


def integrate_with_jacobians(fj, X: np.ndarray, U: np.ndarray, h: float, substeps: int, method: str):
    """``substeps`` explicit Euler or classic RK4 steps of size h from X (B, n) under the held
    action U, with the exact Jacobians of the result by the chain rule through the stages:
    (X_next (B, n), dX_next/dX (B, n, n), dX_next/dU (B, n, m)).

    ``fj(X, U)`` gives (F (B, n), dF/dx (B, n, n), dF/du (B, n, m)) as fresh arrays (the Euler
    branch scales them in place). No angle wrapping: its derivative is 1."""
    if substeps < 1:
        raise ValueError(f"substeps = {substeps!r} is invalid: must be an integer >= 1")
    eye = np.broadcast_to(np.eye(X.shape[1]), (X.shape[0], X.shape[1], X.shape[1]))
    Jx = Ju = None  # identity and zero before the first substep
    for _ in range(substeps):
        if method == "euler":
            k, A, Bu = fj(X, U)
            Sx = A
            Sx *= h
            Sx += eye
            Su = Bu
            Su *= h
            k *= h
            X = X + k
        else:
            k1, A1, B1 = fj(X, U)
            k2, A2, B2 = fj(X + (0.5 * h) * k1, U)
            d2x = A2 + (0.5 * h) * (A2 @ A1)
            d2u = B2 + (0.5 * h) * (A2 @ B1)
            k3, A3, B3 = fj(X + (0.5 * h) * k2, U)
            d3x = A3 + (0.5 * h) * (A3 @ d2x)
            d3u = B3 + (0.5 * h) * (A3 @ d2u)
            k4, A4, B4 = fj(X + h * k3, U)
            d4x = A4 + h * (A4 @ d3x)
            d4u = B4 + h * (A4 @ d3u)
            Sx = eye + (h / 6.0) * (A1 + 2.0 * d2x + 2.0 * d3x + d4x)
            Su = (h / 6.0) * (B1 + 2.0 * d2u + 2.0 * d3u + d4u)
            X = X + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        if Jx is None:
            Jx, Ju = Sx, Su
        else:
            Ju = Sx @ Ju + Su
            Jx = Sx @ Jx
    return X, Jx, Ju
