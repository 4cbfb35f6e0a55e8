"""Pseudo-inverse and projector identities on random batched matrices."""
import pytest
import torch
import torchplan as tp
from torchplan.linalg import pinv, projector
from torchplan.planner import PlannerSettings, metric_inverse, priority_update
from torchplan.tasks import TaskEval

from .helpers import reachable_unicycle_problem


@pytest.mark.parametrize("s,d", [(1, 5), (3, 5), (3, 8), (2, 2)])
def test_projector_identities(s, d):
    gen = torch.Generator().manual_seed(s * 10 + d)
    J = torch.randn(64, s, d, generator=gen, dtype=torch.float64)
    J[::7] *= 1e4  # badly scaled rows like the ship's (metres vs radians)
    Jp, singular = tp.pinv(J)
    assert not singular.any()
    I_s = torch.eye(s, dtype=torch.float64)
    P = tp.projector(J, Jp)
    torch.testing.assert_close(J @ Jp, I_s.expand(64, s, s), rtol=0, atol=1e-10)
    torch.testing.assert_close(P @ P, P, rtol=0, atol=1e-10)
    torch.testing.assert_close(J @ P, torch.zeros(64, s, d, dtype=torch.float64), rtol=0, atol=1e-9)
    torch.testing.assert_close(P, P.transpose(1, 2), rtol=0, atol=1e-12)
    # agrees with the SVD pseudo-inverse for full row rank
    torch.testing.assert_close(Jp, torch.linalg.pinv(J), rtol=1e-8, atol=1e-12)


def test_singular_detection_per_sample():
    J = torch.randn(4, 2, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    J[1, 1] = 2.0 * J[1, 0]  # rank 1
    J[2] = 0.0  # rank 0
    J[3, 0, 0] = float("nan")
    Jp, singular = tp.pinv(J)
    assert singular.tolist() == [False, True, True, True]
    assert torch.isfinite(Jp).all()
    assert torch.all(Jp[1:] == 0)


def test_damped_pseudo_inverse():
    J = torch.tensor([[[1.0, 0.0, 0.0], [2.0, 0.0, 0.0]]], dtype=torch.float64)  # rank deficient
    mu = 0.1
    Jp, singular = tp.pinv(J, damping=mu)
    assert not singular.any()
    ref = J[0].T @ torch.linalg.inv(J[0] @ J[0].T + mu**2 * torch.eye(2, dtype=torch.float64))
    torch.testing.assert_close(Jp[0], ref, rtol=1e-12, atol=1e-14)


F64 = torch.float64


def random_spd(d, g, cond=1e4):
    Qm, _ = torch.linalg.qr(torch.randn(d, d, dtype=F64, generator=g))
    ev = torch.logspace(0, torch.log10(torch.tensor(cond)).item(), d, dtype=F64)
    return Qm @ torch.diag(ev) @ Qm.T


@pytest.mark.parametrize("s,d", [(1, 5), (3, 5), (3, 9)])
def test_weighted_pinv_identities(s, d):
    g = torch.Generator().manual_seed(s * 10 + d)
    J = torch.randn(6, s, d, dtype=F64, generator=g)
    W = random_spd(d, g)
    Jp, sing = pinv(J, metric_inv=metric_inverse(W))
    assert not sing.any()
    I_s = torch.eye(s, dtype=F64)
    assert (J @ Jp - I_s).abs().max() < 1e-10
    P = projector(J, Jp)
    assert (J @ P).abs().max() < 1e-10 * J.abs().max()
    assert (P @ P - P).abs().max() < 1e-10
    I = torch.eye(d, dtype=F64)
    orth = P.transpose(-1, -2) @ W @ (I - P)
    assert orth.abs().max() < 1e-10 * W.abs().max()
    # the Euclidean projector is NOT W-orthogonal (the test can fail)
    Pe = projector(J, pinv(J)[0])
    assert (Pe.transpose(-1, -2) @ W @ (I - Pe)).abs().max() > 1e-3 * W.abs().max()
    # minimum W-norm among all solutions of J dlam = e
    e = torch.randn(6, s, 1, dtype=F64, generator=g)
    dl = Jp @ e
    n = P @ torch.randn(6, d, 1, dtype=F64, generator=g)
    wn = lambda x: (x.transpose(-1, -2) @ W @ x).flatten()
    assert (wn(dl) < wn(dl + n)).all()


def test_identity_metric_is_euclidean_and_default_is_bitwise():
    g = torch.Generator().manual_seed(3)
    J = torch.randn(4, 3, 5, dtype=F64, generator=g)
    Jp0, s0 = pinv(J)
    Jp1, s1 = pinv(J, metric_inv=torch.eye(5, dtype=F64))
    assert (Jp0 - Jp1).abs().max() < 1e-12
    Jp2, _ = pinv(J, metric_inv=None)
    assert torch.equal(Jp0, Jp2)
    # by hand: J^T (J J^T)^-1
    ref = J.transpose(-1, -2) @ torch.linalg.inv(J @ J.transpose(-1, -2))
    assert (Jp0 - ref).abs().max() < 1e-12


def test_priority_update_metric():
    g = torch.Generator().manual_seed(5)
    B, d = 3, 6
    J1 = torch.randn(B, 3, d, dtype=F64, generator=g)
    J2 = torch.randn(B, 1, d, dtype=F64, generator=g)
    e1 = torch.randn(B, 3, dtype=F64, generator=g)
    e2 = torch.randn(B, 1, dtype=F64, generator=g)
    evals = [TaskEval(e1, e1, J1), TaskEval(e2, e2, J2)]
    gains = torch.tensor([[0.5, 0.25]], dtype=F64).expand(B, 2)
    W = random_spd(d, g)
    step, sing = priority_update(evals, gains, metric=W)
    Wi = torch.linalg.inv(W)
    Jp1 = Wi @ J1.transpose(-1, -2) @ torch.linalg.inv(J1 @ Wi @ J1.transpose(-1, -2))
    Jp2 = Wi @ J2.transpose(-1, -2) @ torch.linalg.inv(J2 @ Wi @ J2.transpose(-1, -2))
    P1 = torch.eye(d, dtype=F64) - Jp1 @ J1
    ref = 0.5 * (Jp1 @ e1[..., None]) + 0.25 * (P1 @ Jp2 @ e2[..., None])
    assert (step - ref.squeeze(-1)).abs().max() < 1e-10
    # the secondary term does not disturb the primary task to first order
    assert (J1 @ (step - 0.5 * (Jp1 @ e1[..., None]).squeeze(-1)).unsqueeze(-1)).abs().max() < 1e-10
    default, _ = priority_update(evals, gains)
    assert torch.equal(default, priority_update(evals, gains, metric=None)[0])


def test_metric_validation():
    with pytest.raises(ValueError, match="metric"):
        PlannerSettings(metric=torch.tensor([[1.0, 2.0], [2.0, 1.0]], dtype=F64))  # indefinite
    with pytest.raises(ValueError, match="metric"):
        PlannerSettings(metric=torch.tensor([[1.0, 0.5], [0.0, 1.0]], dtype=F64))  # not symmetric
    b = tp.FourierBasis.for_horizon(2, 1, 2.0)
    with pytest.raises(ValueError, match="metric: expected shape"):
        tp.plan(tp.Unicycle(), b, [tp.EndpointTask([1.0, 0.5, 0.2])], [0.0, 0.0, 0.0], [1.0] * 6, 2.0,
                metric=torch.eye(4, dtype=F64), gains=(0.5,))


def test_plan_with_metric_converges_and_changes_the_path():
    """Unicycle, W from the basis Gram with a heavy weight on omega: converges, and differently."""
    T = 2.0
    b = tp.FourierBasis.for_horizon(2, 1, T)
    W = b.gram([1.0, 100.0], T)
    kw = dict(gains=(0.5,), max_iter=200, integrator=tp.Integrator(step_size=0.02))
    tgt = [1.0, 0.6, 0.4]
    lam0 = [0.5, 0.1, 0.0, 0.2, 0.0, 0.0]
    rw = tp.plan(tp.Unicycle(), b, [tp.EndpointTask(tgt)], [0.0, 0.0, 0.0], lam0, T, metric=W, **kw)
    re = tp.plan(tp.Unicycle(), b, [tp.EndpointTask(tgt)], [0.0, 0.0, 0.0], lam0, T, **kw)
    assert int(rw.status[0]) == int(tp.Status.CONVERGED) and int(re.status[0]) == int(tp.Status.CONVERGED)
    assert (rw.lam - re.lam).abs().max() > 1e-3


# ------------------------------------------------------------------ units do not make a Gram matrix singular
def test_row_scaling_does_not_change_the_singularity_verdict():
    """Rows in very different units (mrad vs km, ratio 1e9): well-posed, and J# e is unit-invariant."""
    g = torch.Generator().manual_seed(21)
    J = torch.randn(16, 3, 5, dtype=F64, generator=g)
    e = torch.randn(16, 3, dtype=F64, generator=g)
    S = torch.tensor([1e-3, 1.0, 1e6], dtype=F64)  # cond(S J J^T S) ~ 1e18 >> 1 / rcond
    Jp, sing = pinv(J)
    Jps, sing_s = pinv(S[:, None] * J)
    assert not sing.any() and not sing_s.any()
    torch.testing.assert_close((Jps @ (S * e)[..., None])[..., 0], (Jp @ e[..., None])[..., 0], rtol=1e-6, atol=1e-9)
    # a truly rank-deficient J stays singular whatever the row units
    J[3, 2] = 2.0 * J[3, 0] - J[3, 1]
    assert pinv(S[:, None] * J)[1].tolist() == [i == 3 for i in range(16)]


def test_default_rcond_per_dtype():
    from torchplan.linalg import default_rcond

    assert default_rcond(torch.float64) == pytest.approx(torch.finfo(torch.float64).eps ** 0.75)
    assert default_rcond(torch.float32) == pytest.approx(6.4e-6, rel=0.01)


class _MilliradUnicycle(tp.Unicycle):
    """The unicycle with its heading output in units of 1e-5 rad (a pure change of output units)."""

    SCALE = 1e5

    def h(self, x):
        return x * torch.tensor([1.0, 1.0, self.SCALE], dtype=x.dtype, device=x.device)

    def output_jacobian(self, x):
        return torch.diag(torch.tensor([1.0, 1.0, self.SCALE], dtype=x.dtype, device=x.device)).expand(
            x.shape[0], 3, 3).clone()


def test_output_units_leave_status_and_lam_unchanged():
    """Fixed rule, fixed budget: the iteration is invariant under output units (J# e is); only the test was not."""
    integ = tp.Integrator(step_size=0.05)
    basis, x0, target, lam0 = reachable_unicycle_problem(4, 22, T=1.0, integrator=integ)
    kw = dict(gains=(0.5,), integrator=integ, max_iter=8, tol=1e-300, step="fixed")
    ref = tp.plan(tp.Unicycle(), basis, [tp.EndpointTask(target)], x0, lam0, 1.0, **kw)
    scaled_target = target * torch.tensor([1.0, 1.0, _MilliradUnicycle.SCALE], dtype=F64)
    res = tp.plan(_MilliradUnicycle(), basis, [tp.EndpointTask(scaled_target)], x0, lam0, 1.0, **kw)
    assert res.status_labels() == ref.status_labels() == ["max_iter"] * 4
    torch.testing.assert_close(res.lam, ref.lam, rtol=1e-7, atol=1e-9)


def test_float32_unicycle_converges_like_float64():
    """cond(J J^T) ~ 2e3 at lam0: float32 used to end 'singular' at iteration 0."""
    integ = tp.Integrator(step_size=0.05)
    basis, x0, target, _ = reachable_unicycle_problem(8, 0, T=1.0, integrator=integ)
    lam0 = torch.tensor([0.1, 0.0, 0.0, 0.1, 0.0, 0.0], dtype=F64)
    kw = dict(gains=(0.5,), integrator=integ, max_iter=100, tol=1e-4, step="fixed", discretisation_tol=float("inf"))
    r64 = tp.plan(tp.Unicycle(), basis, [tp.EndpointTask(target)], x0, lam0, 1.0, **kw)
    r32 = tp.plan(tp.Unicycle(), basis, [tp.EndpointTask(target.float())], x0.float(), lam0.float(), 1.0, **kw)
    assert r64.converged.all() and r32.converged.all(), r32.status_labels()
    assert r32.iterations.tolist() == r64.iterations.tolist()
    torch.testing.assert_close(r32.lam.double(), r64.lam, rtol=0, atol=1e-3)


def _eigvalsh_verdict(gram, rcond):
    """The documented rule, computed directly: eigvalsh of the row-equilibrated Gram (the reference)."""
    finite = torch.isfinite(gram).flatten(1).all(dim=1)
    diag = torch.diagonal(gram, dim1=-2, dim2=-1)
    ok = finite & (diag > 0).all(dim=1)
    safe = torch.where(ok[:, None, None], gram, torch.eye(gram.shape[-1], dtype=gram.dtype))
    Dinv = torch.diagonal(safe, dim1=-2, dim2=-1).rsqrt()
    ev = torch.linalg.eigvalsh(Dinv[:, :, None] * safe * Dinv[:, None, :])
    return ~ok | (ev[:, 0] <= rcond * ev[:, -1].clamp_min(0)) | (ev[:, -1] <= 0)


@pytest.mark.parametrize("s", [1, 2, 3, 5])
def test_singular_gram_matches_eigvalsh_on_random_and_near_singular(s):
    """The cheap test (closed form for s = 1, Cholesky bounds + eigvalsh where undecided) gives eigvalsh's verdict.

    Gram matrices with controlled equilibrated spectra: lambda_min / lambda_max from 1 down to 1e-20, with
    the band around rcond (1e-3 .. 1e3 times it) densely sampled, rows scaled over 8 decades, plus zero rows,
    NaN/inf entries and exactly rank-deficient J.  Equality is exact except within 1e-6 relative of the
    threshold, where eigvalsh's own rounding decides (none fall there by construction).
    """
    from torchplan.linalg import default_rcond, singular_gram

    g = torch.Generator().manual_seed(100 + s)
    rcond = default_rcond(F64)
    B = 600
    if s == 1:
        J = torch.randn(B, 1, 4, dtype=F64, generator=g) * 10.0 ** torch.randint(-8, 8, (B, 1, 1), generator=g)
    else:
        # J = S U diag(sqrt(sigma)) V^T: the Gram U diag(sigma) U^T (then rescaled rows) has condition ~ 1 / ratio
        ratio = torch.cat([10.0 ** -torch.rand(B // 3, generator=g, dtype=F64) * 20,  # 1 .. 1e-20
                           rcond * 10.0 ** (6 * torch.rand(B - B // 3, generator=g, dtype=F64) - 3)])  # near rcond
        sigma = torch.stack([torch.ones(B, dtype=F64)] * (s - 1) + [ratio], dim=1)
        U, _ = torch.linalg.qr(torch.randn(B, s, s, dtype=F64, generator=g))
        V, _ = torch.linalg.qr(torch.randn(B, s + 2, s, dtype=F64, generator=g))
        J = U @ torch.diag_embed(sigma.sqrt()) @ V.transpose(1, 2)
        J = J * 10.0 ** torch.randint(-4, 4, (B, s, 1), generator=g)
        J[1, -1] = 3.0 * J[1, 0]  # exactly dependent rows
    J[0, 0] = 0.0  # zero row
    J[2, 0, 0] = float("nan")
    J[3, 0, 1] = float("inf")
    gram = J @ J.transpose(1, 2)
    ref = _eigvalsh_verdict(gram, rcond)
    got = singular_gram(gram, rcond)
    assert got.dtype == torch.bool and got.shape == (B,)
    assert got[:4].tolist() == [True, s > 1, True, True]
    assert torch.equal(got, ref), f"{int((got != ref).sum())} verdicts differ"
    assert 0 < int(ref.sum()) < B  # both verdicts occur
    # other thresholds, including none (rcond = 0) and everything (rcond >= 1)
    for rc in (0.0, 1e-8, 0.5, 1.0):
        assert torch.equal(singular_gram(gram, rc), _eigvalsh_verdict(gram, rc)), rc
    # small batches (B <= 4 take the Python-float path; the paper's problem is B = 1) give the same verdicts
    # (a subset: the special rows, random ones and the band around rcond)
    sub = gram[torch.cat([torch.arange(0, 48), torch.arange(B // 3, B // 3 + 96)])]
    for chunk in (1, 3):
        for rc in (rcond, 0.5, 1.0):
            ref_rc = _eigvalsh_verdict(sub, rc)
            got_small = torch.cat([singular_gram(sub[i : i + chunk], rc) for i in range(0, len(sub), chunk)])
            assert torch.equal(got_small, ref_rc), (chunk, rc, int((got_small != ref_rc).sum()))


# ----------------------------------------------------------------------------- eigh over a batch
_MARK = 0.123456789  # G[0, 1] / G[0, 0] of the sample that the patched LAPACK below fails on


def _failing_eigh(real):
    """``torch.linalg.eigh``/``eigvalsh`` as LAPACK behaves when one sample's iteration does not converge: the
    call raises for the whole batch, and for that sample alone."""
    def f(G):
        marked = (G[..., 0, 1] / G[..., 0, 0] - _MARK).abs() < 1e-12
        if bool(marked.any()):
            raise torch.linalg.LinAlgError("linalg.eigh: The algorithm failed to converge (error code: 2).")
        return real(G)
    return f


def _batch(B=5, s=3, seed=0):
    g = torch.Generator().manual_seed(seed)
    A = torch.randn(B, s, s + 2, generator=g, dtype=torch.float64)
    return A @ A.transpose(-1, -2)


def test_eigh_is_torchs_to_the_bit_and_one_failing_sample_gets_nan_not_an_exception(monkeypatch):
    """Without a failure ``linalg.eigh`` is ``torch.linalg.eigh`` bit for bit (both forms).  When LAPACK raises
    for one sample, that sample's eigenvalues and eigenvectors are NaN and every other sample's are its own
    decomposition (``G V = V diag(w)`` to 1e-12, the eigenvalues those of ``torch.linalg.eigh`` alone to 1e-13);
    a non-finite sample in the same batch gets NaN too."""
    from torchplan.linalg import eigh, right_singular_vectors

    A = torch.randn(5, 3, 4, generator=torch.Generator().manual_seed(2), dtype=torch.float64)
    assert torch.equal(right_singular_vectors(A), torch.linalg.svd(A, full_matrices=True).Vh)
    G = _batch()
    w, V = eigh(G)
    w0, V0 = torch.linalg.eigh(G)
    assert torch.equal(w, w0) and torch.equal(V, V0)
    assert torch.equal(eigh(G, eigenvectors=False), torch.linalg.eigvalsh(G))

    G[2] = torch.diag(torch.tensor([1.0, 2.0, 3.0], dtype=torch.float64)) * 1e3
    G[2, 0, 1] = G[2, 1, 0] = _MARK * 1e3
    G[4, 1, 1] = float("inf")
    monkeypatch.setattr(torch.linalg, "eigh", _failing_eigh(torch.linalg.eigh))
    monkeypatch.setattr(torch.linalg, "eigvalsh", _failing_eigh(torch.linalg.eigvalsh))
    with pytest.raises(RuntimeError):
        torch.linalg.eigh(G)
    w, V = eigh(G)
    vals = eigh(G, eigenvectors=False)
    assert torch.isnan(w[[2, 4]]).all() and torch.isnan(V[[2, 4]]).all() and torch.isnan(vals[[2, 4]]).all()
    for b in (0, 1, 3):
        np_w = torch.linalg.eigvalsh(G[b])
        assert torch.allclose(w[b], np_w, rtol=1e-13, atol=0) and torch.allclose(vals[b], np_w, rtol=1e-13, atol=0)
        assert (G[b] @ V[b] - V[b] * w[b]).abs().max() <= 1e-12 * w[b].abs().max()


def test_eigh_of_an_overflowed_gram_matrix_marks_that_sample_and_keeps_the_others():
    """The pattern that stopped a 1,024-problem ship batch (the paper variant, priority mode): one sample's
    end-point Jacobian near 1e192 after its rollout blew up, so its Gram matrix overflows to inf, and LAPACK
    raised for the batch.  That sample's eigenvalues are not finite; the two others are ``eigvalsh``'s."""
    from torchplan.linalg import eigh

    row = torch.tensor([0.0, -9.9035, -8.2370, -6.5804, 23.106], dtype=torch.float64)
    A = torch.stack([torch.eye(3, 5, dtype=torch.float64), 2.0 * torch.eye(3, 5, dtype=torch.float64) + 0.1,
                     torch.stack([row * 1e191, row * 2.1e190, row * 3.6e130])])
    G = A @ A.transpose(-1, -2)
    assert torch.isinf(G[2]).any() and torch.isfinite(G[:2]).all()
    w, V = eigh(G)
    assert not torch.isfinite(w[2]).all()
    for b in (0, 1):
        assert torch.allclose(w[b], torch.linalg.eigvalsh(G[b]), rtol=1e-13, atol=0)


@pytest.mark.parametrize("B, name", [(10, "eigh"), (10, "svd"), (3, "eigh")])
def test_a_lapack_failure_mid_plan_does_not_stop_the_batch(monkeypatch, B, name):
    """The planner's eigen-decompositions (or SVDs) raising once, as LAPACK does when one sample's iteration
    fails: on the batched path (B = 10) the call for the whole batch, redone per sample; on the small path
    (B = 3, NumPy per sample) the one sample's, whose step is then NaN and is rejected.  The batch finishes,
    every sample converges, and the plans are those of an undisturbed run to 1e-8."""
    import numpy as np

    integ = tp.Integrator(method="dop853", step_size=0.1)
    T = 4.0
    basis, x0, target, lam0 = reachable_unicycle_problem(B, 3, T=T, integrator=integ)
    lam0 = lam0.expand(B, -1).clone()
    tasks = [tp.EndpointTask(target), tp.ControlEnergyTask((1.0, 1.0))]
    ref = tp.plan(tp.Unicycle(), basis, tasks, x0, lam0, T, integrator=integ)
    assert ref.converged.all()
    module, calls = (torch.linalg, []) if B > 8 else (np.linalg, [])
    real = getattr(module, name)
    error = torch.linalg.LinAlgError if module is torch.linalg else np.linalg.LinAlgError

    def once(G, *args, **kwargs):
        calls.append(tuple(G.shape))
        if len(calls) == 3:
            raise error(f"linalg.{name}: The algorithm failed to converge (error code: 2).")
        return real(G, *args, **kwargs)

    monkeypatch.setattr(module, name, once)
    res = tp.plan(tp.Unicycle(), basis, tasks, x0, lam0, T, integrator=integ)
    assert len(calls) > 3
    if B > 8:
        assert len(calls[2]) == 3 and len(calls[3]) == 2  # the batch's call failed, then one sample at a time
    assert res.converged.all()
    assert torch.allclose(res.lam, ref.lam, rtol=1e-8, atol=1e-10)
