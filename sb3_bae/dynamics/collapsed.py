"""Titsias' collapsed variational bound (Titsias, 2009) with a hand-written gradient.

For a Gaussian likelihood the optimal ``q(u)`` of a sparse variational GP has a closed form, and the ELBO at that
optimum is the collapsed bound

``F = log N(y | 0, Q + tau I) - (tr K_ff - tr Q) / (2 tau)``,  ``Q = K_fu K_uu^{-1} K_uf``,

a function of the kernel matrices and the noise ``tau`` only. By the envelope theorem its gradient is the ELBO's
gradient with ``q(u)`` held at the optimum, which is what ``fit_variational_head`` follows. On the small
matrices of a dynamics model every tensor operation costs its fixed overhead, and autograd through the two
Cholesky factors and the kernel records several times the forward pass's operations. The gradient with respect
to ``K_uu``, ``K_uf``, ``tr K_ff`` and ``tau`` has a closed form in the same factors, and a stationary kernel
``K = s g(r^2)`` passes it on to the lengthscales, the outputscale, the inducing points and the inputs in a few
matrix products (``Kernel.profile_derivative``), so ``collapsed_bound`` computes all of it in its forward pass and
autograd sees one node (and the kernel's parametrisation, e.g. softplus).

With ``L = chol(K_uu)``, ``A = L^{-1} K_uf``, ``B = I + A A^T / tau``, ``L_B = chol(B)``,
``c = L_B^{-1} A y / tau`` and ``e = L_B^{-T} c``:

- ``F = -n/2 log(2 pi tau) - sum log diag L_B - y^T y / (2 tau) + c^T c / 2 - (tr K_ff - tr A A^T) / (2 tau)``
- ``dF/dK_uu = L^{-T} (I - B / 2 - B^{-1} / 2 - e e^T / 2) L^{-1}``
- ``dF/dK_uf = L^{-T} ((I - B^{-1}) A - e (A^T e - y)^T) / tau``
- ``dF/dtr K_ff = -1 / (2 tau)``
- ``dF/dtau = (y^T y + tr K_ff - tr A A^T + tr B^{-1} A A^T + |A^T e|^2) / (2 tau^2) - n / (2 tau) - c^T c / tau``
"""

import math

import torch as th
from torch.autograd.function import FunctionCtx, once_differentiable

from sb3_bae.dynamics.kernels import Kernel, cholesky_with_jitter, squared_distances

__all__ = ["collapsed_bound"]


class _CollapsedBound(th.autograd.Function):
    @staticmethod
    def forward(  # type: ignore[override]
        ctx: FunctionCtx,
        kernel: Kernel,
        jitter: float,
        with_gradient: bool,
        lengthscale: th.Tensor,
        outputscale: th.Tensor,
        inducing: th.Tensor,
        inputs: th.Tensor,
        noise: th.Tensor,
        targets: th.Tensor,
    ) -> th.Tensor:
        # float64 throughout: B's condition number grows with n / tau, and K_uu is factorised with tiny jitter.
        differentiable = (lengthscale, outputscale, inducing, inputs, noise)
        ctx.shapes = [t.shape for t in differentiable]  # type: ignore[attr-defined]
        out_dtype = th.promote_types(th.promote_types(lengthscale.dtype, inducing.dtype), inputs.dtype)
        lengthscale, outputscale, inducing, inputs, noise, targets = (
            t.double() for t in (lengthscale, outputscale, inducing, inputs, noise, targets)
        )
        n_inducing, n = inducing.shape[-2], inputs.shape[-2]
        eye = th.eye(n_inducing, dtype=th.float64, device=inputs.device)
        scale = outputscale[..., None, None]
        # K_uu and K_uf in one evaluation: the inducing points against [inducing points; inputs].
        rows = inducing / lengthscale
        columns = th.cat([rows, (inputs / lengthscale).expand(*rows.shape[:-2], n, -1)], dim=-2)
        sq_dist = squared_distances(rows, columns)
        profile = kernel.profile(sq_dist)
        k_uu = scale * profile[..., :n_inducing] + jitter * eye
        k_uf, trace_k_ff = scale * profile[..., n_inducing:], n * outputscale

        factor = cholesky_with_jitter(k_uu)
        factor_inv = th.linalg.solve_triangular(factor, eye.expand_as(k_uu), upper=False)  # L^{-1}
        projection = factor_inv @ k_uf  # A
        gram = projection @ projection.mT  # A A^T
        tau = noise[..., None, None]
        inner = eye + gram / tau  # B
        inner_factor = cholesky_with_jitter(inner)
        c = th.linalg.solve_triangular(inner_factor, (projection @ targets.unsqueeze(-1)) / tau, upper=False)
        y_sq = targets.pow(2).sum(-1)
        c_sq = c.pow(2).sum((-2, -1))
        trace_q = gram.diagonal(dim1=-2, dim2=-1).sum(-1)
        log_det = inner_factor.diagonal(dim1=-2, dim2=-1).log().sum(-1)
        bound = (
            -0.5 * n * (math.log(2.0 * math.pi) + noise.log())
            - log_det
            - 0.5 * y_sq / noise
            + 0.5 * c_sq
            - 0.5 * (trace_k_ff - trace_q) / noise
        )
        if not with_gradient:
            return bound.to(out_dtype)

        # The bound's gradient with respect to K_uu, K_uf, tr K_ff and tau (module docstring) ...
        e = th.linalg.solve_triangular(inner_factor.mT, c, upper=True)
        inner_inv = th.cholesky_inverse(inner_factor)
        fitted = projection.mT @ e  # A^T e, (..., n, 1)
        grad_k_uu = factor_inv.mT @ (eye - 0.5 * (inner + inner_inv + e @ e.mT)) @ factor_inv
        grad_k_uf = factor_inv.mT @ ((eye - inner_inv) @ projection - e @ (fitted - targets.unsqueeze(-1)).mT) / tau
        grad_trace = -0.5 / noise
        grad_noise = (y_sq + trace_k_ff - trace_q + (inner_inv * gram).sum((-2, -1)) + fitted.pow(2).sum((-2, -1))) / (
            2.0 * noise**2
        ) - (0.5 * n + c_sq) / noise
        # ... then through the kernel: K = s g(r^2) with r^2 = |a - b|^2 on inputs scaled by the lengthscales.
        grad_k = th.cat([grad_k_uu, grad_k_uf], dim=-1)
        grad_outputscale = (grad_k * profile).sum((-2, -1)) + n * grad_trace
        grad_sq_dist = grad_k * scale * kernel.profile_derivative(sq_dist, profile)  # H
        # d/dr_m and d/dc_j of sum_{m,j} H_mj |r_m - c_j|^2: 2 (r_m sum_j H_mj - (H c)_m), 2 (c_j sum_m H_mj - (H^T r)_j).
        grad_rows = 2.0 * (rows * grad_sq_dist.sum(-1, keepdim=True) - grad_sq_dist @ columns)
        grad_columns = 2.0 * (columns * grad_sq_dist.sum(-2).unsqueeze(-1) - grad_sq_dist.mT @ rows)
        grad_lengthscale = -((grad_rows * rows).sum(-2, keepdim=True) + (grad_columns * columns).sum(-2, keepdim=True))
        grads = (
            grad_lengthscale / lengthscale,
            grad_outputscale,
            (grad_rows + grad_columns[..., :n_inducing, :]) / lengthscale,
            grad_columns[..., n_inducing:, :] / lengthscale,
            grad_noise,
        )
        ctx.save_for_backward(*(g.to(t.dtype) for g, t in zip(grads, differentiable, strict=True)))
        return bound.to(out_dtype)

    @staticmethod
    @once_differentiable  # the saved gradients carry no history: a second derivative would be silently wrong
    def backward(ctx: FunctionCtx, grad_bound: th.Tensor):  # type: ignore[override]
        grads = []
        for grad, shape, needed in zip(ctx.saved_tensors, ctx.shapes, ctx.needs_input_grad[3:8], strict=True):  # type: ignore[attr-defined]
            # Per output until weighted by its own incoming gradient, then summed over outputs sharing a tensor.
            weight = grad_bound.reshape(grad_bound.shape + (1,) * (grad.dim() - grad_bound.dim()))
            grads.append((weight * grad).sum_to_size(shape) if needed else None)
        return (None, None, None, *grads, None)


def collapsed_bound(
    kernel: Kernel, inducing: th.Tensor, inputs: th.Tensor, noise: th.Tensor, targets: th.Tensor, jitter: float = 0.0
) -> th.Tensor:
    """
    Titsias' collapsed bound ``log N(y | 0, Q + tau I) - (tr K_ff - tr Q) / (2 tau)`` of a batch of sparse GPs
    with a stationary ``kernel``, differentiable in the kernel's hyperparameters, the inducing points, the inputs
    and the noise (the gradient is computed in closed form in the forward pass, see the module docstring).

    :param kernel: the batched stationary kernel (its lengthscales, outputscale and correlation ``profile``)
    :param inducing: inducing points ``(..., m, input_dim)``
    :param inputs: inputs ``(n, input_dim)`` or ``(..., n, input_dim)``
    :param noise: noise variances ``tau``, ``(...)``
    :param targets: ``(..., n)``, not differentiated (an error if they require a gradient)
    :param jitter: added to the diagonal of ``K_uu``
    :return: the bound, ``(...)``, once differentiable
    """
    if targets.requires_grad:
        raise ValueError("collapsed_bound does not differentiate the targets; pass targets.detach()")
    # Under torch.no_grad() the forward pass skips the gradient (needs_input_grad only reflects requires_grad).
    lengthscale, outputscale = kernel.lengthscale, kernel.outputscale
    with_gradient = th.is_grad_enabled() and any(t.requires_grad for t in (lengthscale, outputscale, inducing, inputs, noise))
    return _CollapsedBound.apply(kernel, jitter, with_gradient, lengthscale, outputscale, inducing, inputs, noise, targets)
