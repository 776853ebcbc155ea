"""Jacobians of batched vector functions: complex step, central differences, autograd.

The one Jacobian module of the toolkit: the nonlinear node (:class:`fgraph.Nonlinear`), ``kalman``'s extended
smoothers and ``i2c``'s linearisations all differentiate here. Functions ``f(x, *args)`` broadcast over leading
batch dimensions: ``x`` has shape ``(..., n)``, ``f`` returns ``(..., m)`` and the Jacobian has shape
``(..., m, n)``; a function written for one vector ``(n,) -> (m,)`` is differentiated with
``vectorized=False`` (one call per perturbation). The extra arguments
broadcast with ``x`` the way numpy broadcasts (trailing dimensions aligned), so a time-varying linearisation
``linearize(f, xs, us)`` with ``xs (H, dx)`` and ``us (H, du)`` is one vectorised call.

Methods
-------
``"complex"`` (default)
    The complex step ``J[:, j] = Im f(x + i h e_j) / h`` with ``h = 1e-20``: no subtractive cancellation, so
    it is exact to machine precision for analytic code written with numpy ufuncs (``sin``, ``exp``, ``*``,
    ``/``, ``**`` with real exponents, ``where``, ``stack``). Non-analytic operations need complex-safe
    rewrites, because numpy orders complex numbers lexicographically and ``abs`` is the modulus:
    ``np.clip(u, lo, hi)`` -> ``np.where(u.real >= hi, hi, np.where(u.real <= lo, lo, u))`` (this also gives
    derivative 0 at the bound, as autograd's ``clip`` does); ``np.abs(x)`` -> ``np.where(x.real < 0, -x, x)``;
    ``np.maximum(a, b)`` -> ``np.where(a.real >= b.real, a, b)``; and comparisons must read ``.real``. A
    function that calls ``.astype(float)``, ``np.real`` or ``float()`` on its input silently returns zero
    derivatives. The environments of ``i2c.envs`` are written this way.
``"fd"``
    Central finite differences with the step ``eps * max(1, |x_j|)``, ``eps = cbrt(machine epsilon)``
    (about ``6e-6``) unless given; the error is ``O(eps^2)`` times the third derivative, about 1e-10 relative
    for smooth functions of unit scale. Works for any real function.
``"autograd"``
    Reverse-mode autograd (optional dependency ``autograd``), for functions written with ``autograd.numpy``.
    The batch elements must not interact (the Jacobian of the batch sum is taken).

Examples
--------
>>> import numpy as np
>>> from fgraph.jacobians import jacobian, linearize
>>> f = lambda x: np.stack([np.sin(x[..., 0]) * x[..., 1], x[..., 1] ** 2], axis=-1)
>>> jacobian(f, np.array([0.0, 3.0]))
array([[3., 0.],
       [0., 6.]])
>>> A, B, c = linearize(lambda x, u: 2.0 * x + u, np.zeros((5, 1)), np.ones((5, 1)))
>>> A.shape, B.shape, c.shape, float(c[0, 0])
((5, 1, 1), (5, 1, 1), (5, 1), 0.0)
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from fgraph.validate import real_array
from fgraph.exceptions import DimensionError, ParameterError

__all__ = ["COMPLEX_STEP", "METHODS", "jacobian", "linearize"]

#: The methods :func:`jacobian` knows.
METHODS = ("complex", "fd", "autograd")

#: Default complex step ``h``.
COMPLEX_STEP = 1e-20

_FD_EPS = np.finfo(float).eps ** (1.0 / 3.0)


def _output(f, x, args, what) -> np.ndarray:
    out = np.asarray(f(x, *args))
    if out.ndim == 0:
        raise DimensionError(f"{what}: f must return an array of shape (..., m), got a scalar")
    return out


def _looped(f: Callable) -> Callable:
    """``f`` for one vector ``(n,) -> (m,)`` applied over the leading axes of its first argument."""

    def batched(z, *args):
        z = np.asarray(z)
        flat = z.reshape(-1, z.shape[-1])
        rows = [np.atleast_1d(np.asarray(f(v, *args))) for v in flat]
        return np.stack(rows).reshape(z.shape[:-1] + rows[0].shape[-1:])

    return batched


def jacobian(f: Callable, x, *args, method: str = "complex", eps: float | None = None,
             vectorized: bool = True) -> np.ndarray:
    """Jacobian of a batched vector function ``f(x, *args)``.

    Parameters
    ----------
    f : callable
        ``f(x, *args) -> (..., m)`` broadcasting over leading batch dimensions; real-valued for real input.
    x : array_like, shape (..., n)
        Where to differentiate.
    *args : array_like
        Further arguments of ``f``, held fixed; they broadcast with ``x``.
    method : {"complex", "fd", "autograd"}
        Complex step (default; exact for complex-safe analytic code), central finite differences, or
        autograd (needs the optional package and a function written with ``autograd.numpy``).
    eps : float, optional
        Step: ``1e-20`` for the complex step; relative step for finite differences (default
        ``cbrt(machine epsilon)``). Not used by autograd.
    vectorized : bool
        Whether ``f`` broadcasts over leading axes of ``x``; with False, ``f`` takes one vector ``(n,)``
        and is called once per perturbation.

    Returns
    -------
    J : ndarray, shape (..., m, n)
        ``J[..., i, j] = d f_i / d x_j``; the batch shape is that of ``f(x, *args)``.

    Raises
    ------
    ParameterError
        Unknown method, bad ``eps``, non-finite or complex ``x``; autograd requested but not installed.
    DimensionError
        ``x`` is a scalar or ``f`` returns a scalar.

    Examples
    --------
    >>> import numpy as np
    >>> f = lambda x, a: a * np.exp(x)
    >>> jacobian(f, np.zeros((4, 2)), 3.0).shape
    (4, 2, 2)
    >>> float(jacobian(f, np.zeros(1), 3.0, method="fd")[0, 0].round(8))
    3.0
    """
    if method not in METHODS:
        raise ParameterError(f"jacobian: unknown method {method!r}; expected one of {METHODS}")
    x = real_array(x, "jacobian: x")
    if x.ndim == 0:
        raise DimensionError("jacobian: x must have shape (..., n), got a scalar")
    if eps is not None and not (np.isfinite(eps) and eps > 0):
        raise ParameterError(f"jacobian: eps must be a positive finite number, got {eps!r}")
    n = x.shape[-1]
    if not vectorized:
        if method == "autograd":
            return _autograd_jacobian(f, x, args) if x.ndim == 1 else _looped_autograd(f, x, args)
        f = _looped(f)
    if method == "autograd":
        return _autograd_jacobian(f, x, args)
    f0 = _output(f, x, args, "jacobian")
    batch = np.broadcast_shapes(f0.shape[:-1], x.shape[:-1])
    xb = np.broadcast_to(x, batch + (n,))
    # Perturbations along a new LEADING axis, so that args broadcast with the batch unchanged.
    eye = np.eye(n).reshape((n,) + (1,) * len(batch) + (n,))
    if method == "complex":
        h = COMPLEX_STEP if eps is None else eps
        out = np.asarray(f(xb[None] + 1j * h * eye, *args))
        if not np.iscomplexobj(out):
            raise ParameterError(
                "jacobian: f returned a real array for complex input, so it is not complex-step safe "
                "(it drops the imaginary part); use method='fd' or rewrite it (see the module docstring)"
            )
        jac = out.imag / h
    else:
        step = (_FD_EPS if eps is None else eps) * np.maximum(1.0, np.abs(xb))  # (..., n)
        d = eye * step[None]
        out_p = np.asarray(f(xb[None] + d, *args))
        out_m = np.asarray(f(xb[None] - d, *args))
        jac = (out_p - out_m) / (2.0 * np.moveaxis(step, -1, 0)[..., None])
    jac = np.broadcast_to(jac, (n,) + batch + (f0.shape[-1],))
    return np.ascontiguousarray(np.moveaxis(jac, 0, -1))


def _looped_autograd(f, x, args) -> np.ndarray:
    flat = x.reshape(-1, x.shape[-1])
    jacs = [_autograd_jacobian(f, v, args) for v in flat]
    return np.stack(jacs).reshape(x.shape[:-1] + jacs[0].shape)


def _autograd_jacobian(f, x, args) -> np.ndarray:
    try:
        import autograd
    except ImportError:
        raise ParameterError(
            "jacobian: method='autograd' needs the optional package 'autograd' (pip install autograd); "
            "use method='complex' or method='fd' instead"
        ) from None
    f0 = _output(f, x, args, "jacobian")
    batch = np.broadcast_shapes(f0.shape[:-1], x.shape[:-1])
    n, m = x.shape[-1], f0.shape[-1]
    xb = np.array(np.broadcast_to(x, batch + (n,)))

    def summed(z):  # batch elements are independent: d(sum_b f_b)/d z_b = d f_b / d z_b
        return autograd.numpy.reshape(f(z, *args), (-1, m)).sum(axis=0)

    jac = np.asarray(autograd.jacobian(summed)(xb))  # (m, *batch, n)
    return np.ascontiguousarray(np.moveaxis(jac, 0, -2))


def linearize(f: Callable, x, u, method: str = "complex", eps: float | None = None):
    """Affine approximation ``f(x, u) ~ A x + B u + c`` about ``(x, u)``.

    Parameters
    ----------
    f : callable
        ``f(x, u) -> (..., m)`` broadcasting over leading batch dimensions (e.g. time).
    x : array_like, shape (..., dx)
        State linearisation points.
    u : array_like, shape (..., du)
        Input linearisation points; broadcasts with ``x``.
    method, eps
        As for :func:`jacobian`.

    Returns
    -------
    A : ndarray, shape (..., m, dx)
    B : ndarray, shape (..., m, du)
    c : ndarray, shape (..., m)
        ``c = f(x, u) - A x - B u``, so the approximation is exact at the linearisation point.

    Examples
    --------
    >>> import numpy as np
    >>> A, B, c = linearize(lambda x, u: np.sin(x) + u ** 2, np.zeros((3, 1)), np.ones((3, 1)))
    >>> float(A[0, 0, 0]), float(B[0, 0, 0]), float(c[0, 0])
    (1.0, 2.0, -1.0)
    """
    x = real_array(x, "linearize: x")
    u = real_array(u, "linearize: u")
    if x.ndim == 0 or u.ndim == 0:
        raise DimensionError("linearize: x and u must have shapes (..., dx) and (..., du)")
    dx = x.shape[-1]
    try:
        batch = np.broadcast_shapes(x.shape[:-1], u.shape[:-1])
    except ValueError:
        raise DimensionError(
            f"linearize: batch shapes of x {x.shape} and u {u.shape} do not broadcast"
        ) from None
    s = np.concatenate(
        [np.broadcast_to(x, batch + x.shape[-1:]), np.broadcast_to(u, batch + u.shape[-1:])], axis=-1
    )

    def joint(z):
        return f(z[..., :dx], z[..., dx:])

    jac = jacobian(joint, s, method=method, eps=eps)
    A, B = jac[..., :dx], jac[..., dx:]
    fx = np.asarray(f(x, u))
    c = fx - np.einsum("...ij,...j->...i", A, s[..., :dx]) - np.einsum("...ij,...j->...i", B, s[..., dx:])
    return np.ascontiguousarray(A), np.ascontiguousarray(B), c
