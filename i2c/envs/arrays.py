"""Array helpers of the environments: read-only arrays, the array namespace (numpy or autograd's), and
stacking and clipping that complex steps and autograd see through."""

from __future__ import annotations

import numpy as np

__all__ = ["array_namespace", "complex_safe_clip", "frozen", "stack_last", "traced"]


def frozen(a) -> np.ndarray:
    """A read-only float copy of ``a``."""
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


def array_namespace(*arrays):
    """``autograd.numpy`` when autograd traces any argument, else numpy."""
    for a in arrays:
        if type(a).__module__.startswith("autograd"):
            import autograd.numpy as anp

            return anp
    return np


def stack_last(xp, arrays):
    """Stack arrays along a new last axis after broadcasting them to a common shape."""
    shape = np.broadcast_shapes(*(np.shape(a) for a in arrays))
    if xp is np:  # filling a preallocated array broadcasts for free
        out = np.empty(shape + (len(arrays),), dtype=np.result_type(*arrays))
        for i, a in enumerate(arrays):
            out[..., i] = a
        return out
    return xp.stack([xp.broadcast_to(a, shape) for a in arrays], axis=-1)


def traced(a) -> bool:
    """Whether autograd is tracing ``a`` (its box type lives in the ``autograd`` package)."""
    return type(a).__module__.startswith("autograd")


def complex_safe_clip(u, low, high, xp=np):
    """Clip ``u`` to ``[low, high]`` so that complex steps and autograd see it right.

    ``np.clip`` compares complex numbers lexicographically; this compares real parts only. The derivative is
    1 strictly inside the interval and 0 at or beyond a bound (as autograd's ``clip`` gives).

    Examples
    --------
    >>> import numpy as np
    >>> complex_safe_clip(np.array([-3.0, 0.5, 2.0]), -2.0, 2.0)
    array([-2. ,  0.5,  2. ])
    >>> complex_safe_clip(np.array([0.5 + 1e-20j, 3.0 + 1e-20j]), -2.0, 2.0).imag
    array([1.e-20, 0.e+00])
    """
    if xp is np and not np.iscomplexobj(u):
        return np.clip(u, low, high)
    re = xp.real(u)
    return xp.where(re >= high, high + 0.0 * re, xp.where(re <= low, low + 0.0 * re, u))
