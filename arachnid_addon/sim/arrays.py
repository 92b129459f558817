"""numpy on the per-frame path's small arrays without numpy's Python wrappers (their per-call cost is most of
the time of a call on a few dozen numbers): the same C functions, so the same numbers."""

from __future__ import annotations

try:  # numpy 2
    from numpy._core.multiarray import c_einsum
except ImportError:  # numpy 1
    from numpy.core.multiarray import c_einsum

#: ``np.einsum(subscripts, *operands)`` with its default ``optimize=False``: numpy's wrapper then only calls this.
einsum = c_einsum


def flatnonzero(a):
    """``np.flatnonzero(a)`` (the indices of the nonzero entries of ``a`` flattened), without its two wrappers."""
    return a.ravel().nonzero()[0]
