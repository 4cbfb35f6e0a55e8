"""Batched pseudo-inverses and null-space projectors.

``pinv(J)`` returns ``J# = J^T (J J^T + mu^2 I)^{-1}`` (``mu = 0``: the
Moore-Penrose right inverse of a full-row-rank ``J``) computed with
``torch.linalg.solve`` on the ``(B, s, s)`` Gram matrix (``s = 1``: the
division by the 1 x 1 Gram), never an explicit inverse, plus a per-sample
flag of numerically singular Gram matrices (:func:`singular_gram`).
``projector(J, J#) = I - J# J`` projects onto the null space of ``J``.

Weighted metric: with an SPD metric ``W (d, d)`` on ``lam``,
``pinv(J, metric_inv=W^{-1})`` returns ``J#_W = W^{-1} J^T (J W^{-1} J^T)^{-1}``,
the right inverse of minimum ``W``-norm ``||dlam||_W^2 = dlam^T W dlam``.
``projector(J, J#_W) = I - J#_W J`` is then the ``W``-orthogonal projector
onto the null space of ``J``: ``J P = 0``, ``P^2 = P`` and
``P^T W (I - P) = 0`` (equivalently ``W P`` symmetric).

:func:`eigh` and :func:`right_singular_vectors` are ``torch.linalg.eigh`` and ``svd`` over a batch that one
bad sample cannot stop.
"""
from __future__ import annotations

import math

import torch

__all__ = ["pinv", "projector", "default_rcond", "equilibrated", "singular_gram", "eigh", "right_singular_vectors"]


def default_rcond(dtype: torch.dtype) -> float:
    """Reciprocal condition number below which a (row-equilibrated) Gram matrix counts as singular.

    ``eps^(3/4)``: a Gram matrix that passes keeps at least a quarter of the
    working digits in the solve.  float64: ``1.8e-12`` (condition numbers up
    to ``5.5e11``); float32: ``6.4e-6`` (up to ``1.6e5``; the former
    ``1e4 eps = 1.2e-3`` rejected well-posed float32 problems with
    ``cond(J J^T) ~ 2e3``).
    """
    return float(torch.finfo(dtype).eps) ** 0.75


def equilibrated(gram: torch.Tensor):
    """``(D G D, ok)`` with ``D = diag(G)^(-1/2)``: the unit-diagonal Gram of the row-normalised ``J``.

    ``gram (B, s, s)`` symmetric positive semi-definite.  Invariant under
    rescaling the rows of ``J`` (the units of the task's outputs).  ``ok
    (B,)`` is False where a diagonal entry is not positive (a zero row of
    ``J``); those samples get the identity.
    """
    diag = torch.diagonal(gram, dim1=-2, dim2=-1)
    ok = (diag > 0).all(dim=-1) & torch.isfinite(diag).all(dim=-1)
    Dinv = torch.where(ok[:, None], diag, torch.ones_like(diag)).rsqrt()
    G = Dinv[:, :, None] * gram * Dinv[:, None, :]
    eye = torch.eye(gram.shape[-1], dtype=gram.dtype, device=gram.device)
    return torch.where(ok[:, None, None], G, eye), ok


def singular_gram(gram: torch.Tensor, rcond: float) -> torch.Tensor:
    """``(B,)`` bool: ``lambda_min <= rcond * lambda_max`` of the row-equilibrated ``gram (B, s, s)``.

    Also True where ``gram`` is not finite or has a non-positive diagonal
    entry (a zero row of ``J``, see :func:`equilibrated`).  The verdict is
    that of ``torch.linalg.eigvalsh`` on the equilibrated Gram ``G`` (unit
    diagonal), reached more cheaply where it is clear:

    * ``s = 1``: ``G = [[1]]`` (up to rounding), ``lambda_min = lambda_max
      > 0``: singular exactly when ``rcond >= 1``.
    * ``s >= 2``, ``rcond > 0``: from the Cholesky factor of ``G``, ``det G
      = prod L_ii^2``.  With unit diagonal, ``1 <= lambda_max <= tr G = s``,
      and ``det G^(1/s) >= lambda_min >= det G / lambda_max^(s-1)``, so
      ``det G > 2 rcond s^s`` proves ``lambda_min > 2 rcond lambda_max``
      (regular) and ``det G <= (rcond / 2)^s`` proves ``lambda_min <=
      rcond lambda_max / 2`` (singular).  The factor 2 covers the rounding
      of the factorisation (a relative error of ``~s eps / lambda_min``
      per eigenvalue, ``< 1e-3`` at ``lambda_min ~ rcond`` in float64).
      The samples in between, and those whose factorisation fails, get
      ``eigvalsh``.

    A few samples on the CPU (``B <= 4``, the paper's single problem) are
    tested on Python floats by the same rules (:func:`_verdicts_small`):
    a handful of torch calls cost more than the arithmetic there.
    """
    s = gram.shape[-1]
    if gram.shape[0] <= _SMALL_BATCH and gram.device.type == "cpu" and rcond > 0:
        verdicts = _verdicts_small(gram.tolist(), rcond)
        if None not in verdicts:
            if not any(verdicts):
                return torch.zeros(len(verdicts), dtype=torch.bool, device=gram.device)
            return torch.tensor(verdicts, dtype=torch.bool, device=gram.device)
    if s == 1:
        g = gram[:, 0, 0]
        ok = (g > 0) & (g < float("inf"))  # finite and positive (NaN fails both)
        return ~ok if rcond < 1 else torch.ones_like(ok)
    finite = torch.isfinite(gram).flatten(1).all(dim=1)
    eye = torch.eye(s, dtype=gram.dtype, device=gram.device)
    scaled, ok = equilibrated(torch.where(finite[:, None, None], gram, eye))
    singular = ~finite | ~ok

    def eig_test(G):
        ev = torch.linalg.eigvalsh(G)
        return (ev[:, 0] <= rcond * ev[:, -1].clamp_min(0)) | (ev[:, -1] <= 0)

    if not rcond > 0:
        return singular | eig_test(scaled)
    L, info = torch.linalg.cholesky_ex(scaled)
    det = torch.diagonal(L, dim1=-2, dim2=-1).prod(dim=-1).square()
    factored = info == 0
    sure_singular = factored & (det <= (0.5 * rcond) ** s)
    sure_regular = factored & (det > 2.0 * rcond * s**s)
    singular = singular | sure_singular
    undecided = ~(singular | sure_regular)
    if undecided.any():
        idx = torch.nonzero(undecided).flatten()
        singular[idx] = eig_test(scaled[idx])
    return singular


#: batches up to this size (CPU) get the singularity test on Python floats
_SMALL_BATCH = 4


def _verdicts_small(grams: list, rcond: float) -> list:
    """:func:`singular_gram`'s rules per sample of ``grams`` (nested lists): True, False or None (undecided)."""
    out = []
    for g in grams:
        s = len(g)
        if not all(math.isfinite(v) for row in g for v in row) or not all(g[i][i] > 0 for i in range(s)):
            out.append(True)
            continue
        if s == 1:
            out.append(rcond >= 1)
            continue
        r = [1.0 / math.sqrt(g[i][i]) for i in range(s)]
        G = [[g[i][j] * r[i] * r[j] for j in range(s)] for i in range(s)]
        L = [[0.0] * s for _ in range(s)]
        det = 1.0
        for j in range(s):  # Cholesky, det G = prod L_jj^2
            pivot = G[j][j] - sum(L[j][k] ** 2 for k in range(j))
            if not pivot > 0:
                det = None
                break
            det *= pivot
            L[j][j] = math.sqrt(pivot)
            for i in range(j + 1, s):
                L[i][j] = (G[i][j] - sum(L[i][k] * L[j][k] for k in range(j))) / L[j][j]
        if det is None:
            out.append(None)
        elif det <= (0.5 * rcond) ** s:
            out.append(True)
        elif det > 2.0 * rcond * s**s:
            out.append(False)
        else:
            out.append(None)
    return out


def pinv(J: torch.Tensor, *, damping: float = 0.0, rcond: float | None = None,
         metric_inv: torch.Tensor | None = None, rows: torch.Tensor | None = None):
    """Right pseudo-inverse of ``J (B, s, d)``.

    ``metric_inv``: ``W^{-1}`` of shape ``(d, d)`` (SPD); ``None`` is the
    Euclidean metric ``W = I`` (and takes exactly the unweighted code path).
    With it, the Gram matrix is ``J W^{-1} J^T`` and ``J# = W^{-1} J^T
    (J W^{-1} J^T + mu^2 I)^{-1}``; the singularity test applies to that Gram.

    Returns ``(J_pinv (B, d, s), singular (B,) bool)``.  ``singular`` marks
    samples whose row-equilibrated Gram matrix ``D J J^T D``, ``D =
    diag(J J^T)^(-1/2)``, has ``lambda_min <= rcond * lambda_max`` (or is
    not finite, or ``J`` has a zero row): the test does not depend on the
    units of the rows (metres vs radians), only on how close the rows are
    to linear dependence (:func:`singular_gram`).  Their ``J_pinv`` rows are set to zero so
    that downstream arithmetic stays finite.  With ``damping = mu > 0`` the
    damped (singularity-robust) inverse is used and only non-finite Gram
    matrices count as singular.

    ``rows``: ``(B, s)`` bool, the active rows (set-based constraints:
    a row whose constraint is satisfied is inactive).  Inactive rows are
    treated as absent: ``J#`` is the pseudo-inverse of the active rows
    alone, with zero columns at the inactive ones, and the singularity test
    applies to the active rows (the Gram matrix gets a unit diagonal block
    at the inactive rows).
    """
    inactive = None
    if rows is not None:
        if rows.shape != J.shape[:-1]:
            raise ValueError(f"rows: expected shape {tuple(J.shape[:-1])} (one flag per row of J), got {tuple(rows.shape)}")
        inactive = ~rows.bool()
        J = torch.where(inactive[..., None], torch.zeros_like(J), J)
    if metric_inv is None:
        JW = J  # (B, s, d): rows of J W^{-1} (W = I)
    else:
        Wi = metric_inv.to(dtype=J.dtype, device=J.device)
        if Wi.shape != (J.shape[-1], J.shape[-1]):
            raise ValueError(f"metric_inv: expected shape ({J.shape[-1]}, {J.shape[-1]}), got {tuple(Wi.shape)}")
        JW = J @ Wi  # W^{-1} symmetric
    gram = JW @ J.transpose(-1, -2)
    s = gram.shape[-1]
    if inactive is not None:
        gram = gram + torch.diag_embed(inactive.to(gram.dtype))
    rcond = default_rcond(J.dtype) if rcond is None else rcond
    eye = torch.eye(s, dtype=J.dtype, device=J.device)
    if damping > 0:
        singular = ~torch.isfinite(gram).flatten(1).all(dim=1)
        safe = gram + (damping**2) * eye
    else:
        singular = singular_gram(gram, rcond)
        safe = gram
    if not singular.any():  # the common case: the same arithmetic without the masking below
        if s == 1:  # J W / g, as LAPACK's 1 x 1 solve computes it (a product with the reciprocal)
            return (JW * safe.reciprocal()).transpose(-1, -2), singular
        return torch.linalg.solve(safe, JW).transpose(-1, -2), singular
    finite = torch.isfinite(gram).flatten(1).all(dim=1)
    safe = torch.where(singular[:, None, None], eye, safe)
    Jp = torch.linalg.solve(safe, torch.where(finite[:, None, None], JW, torch.zeros_like(JW))).transpose(-1, -2)
    Jp = torch.where(singular[:, None, None], torch.zeros_like(Jp), Jp)
    return Jp, singular


def projector(J: torch.Tensor, J_pinv: torch.Tensor) -> torch.Tensor:
    """``P = I - J# J`` of shape ``(B, d, d)``."""
    d = J.shape[-1]
    return torch.eye(d, dtype=J.dtype, device=J.device) - J_pinv @ J


def eigh(G: torch.Tensor, *, eigenvectors: bool = True):
    """``torch.linalg.eigh`` (``eigenvectors=False``: ``eigvalsh``) of the symmetric ``G (B, s, s)``, per sample.

    LAPACK raises for the whole batch when one sample's iteration fails to converge (a non-finite entry, or
    entries so large that the iteration overflows).  Then, and only then, each sample is redone on its own: a
    sample that still fails, or that is not finite, gets NaN eigenvalues (and eigenvectors), which the planner's
    steps turn into that sample's non-finite trial point and status; the other samples keep their values.
    Without a failure the result is ``torch.linalg.eigh``'s, bit for bit.  Returns ``(w (B, s), V (B, s, s))``,
    or ``w`` alone.
    """
    f = torch.linalg.eigh if eigenvectors else torch.linalg.eigvalsh
    try:
        return f(G)
    except RuntimeError:  # torch.linalg.LinAlgError: some sample failed, the batch raised
        pass
    B, s = G.shape[0], G.shape[-1]
    w = G.new_full((B, s), float("nan"))
    V = G.new_full((B, s, s), float("nan"))

    def put(b, out):
        if eigenvectors:
            w[b], V[b] = out
        else:
            w[b] = out

    _sample_by_sample(f, G, put)
    return (w, V) if eigenvectors else w


def right_singular_vectors(A: torch.Tensor) -> torch.Tensor:
    """``Vh (B, d, d)`` of the full SVD of ``A (B, r, d)``, per sample as :func:`eigh` (NaN for a sample whose
    SVD fails or that is not finite; ``torch.linalg.svd``'s bits otherwise)."""
    try:
        return torch.linalg.svd(A, full_matrices=True).Vh
    except RuntimeError:  # torch.linalg.LinAlgError: some sample failed (a non-finite entry), the batch raised
        pass
    d = A.shape[-1]
    Vh = A.new_full((A.shape[0], d, d), float("nan"))

    def put(b, out):
        Vh[b] = out.Vh

    _sample_by_sample(lambda X: torch.linalg.svd(X, full_matrices=True), A, put)
    return Vh


def _sample_by_sample(f, X: torch.Tensor, put) -> None:
    """``put(b, f(X[b]))`` for every sample ``b`` of ``X`` whose entries are finite and on which ``f`` does not
    raise (LAPACK scales a sample with a huge norm itself)."""
    for b in torch.nonzero(torch.isfinite(X).flatten(1).all(dim=1)).flatten().tolist():
        try:
            out = f(X[b])
        except RuntimeError:
            continue
        put(b, out)
