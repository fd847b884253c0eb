"""Structured linear algebra for covariance matrices made of symmetric Toeplitz blocks.

Never build an ``n x n`` matrix where structure will do: a block is stored by its first column;
``matvec`` by FFT (:func:`scipy.linalg.matmul_toeplitz`); a single block is solved by Levinson
recursion (:func:`scipy.linalg.solve_toeplitz`) and a system of ``k x k`` blocks by preconditioned
conjugate gradients with a block-circulant preconditioner (T. Chan's optimal circulant of every block,
inverted frequency by frequency; Chan & Olkin 1994); dense Cholesky only below a size threshold
(``method="auto"``).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import linalg as sla
from scipy.sparse.linalg import LinearOperator, cg

from ..errors import TlsnoiseError

__all__ = ["DENSE_MAX", "BlockToeplitz", "toeplitz_logdet", "toeplitz_matvec", "toeplitz_solve"]

DENSE_MAX = 2000  # 'auto': dense Cholesky up to this total size


def toeplitz_matvec(c: ArrayLike, x: ArrayLike) -> NDArray[np.float64]:
    """``T x`` for the symmetric Toeplitz matrix with first column ``c`` (FFT, O(n log n))."""
    c = np.asarray(c, float)
    return sla.matmul_toeplitz((c, c), np.asarray(x, float), check_finite=False)


def toeplitz_solve(c: ArrayLike, b: ArrayLike, method: str = "auto") -> NDArray[np.float64]:
    """Solve ``T x = b`` for symmetric positive definite Toeplitz ``T`` (first column ``c``).

    ``method``: ``"levinson"`` (O(n^2), no matrix), ``"dense"`` (Cholesky) or ``"auto"`` (dense up to
    :data:`DENSE_MAX`, Levinson above).
    """
    c = np.asarray(c, float)
    b = np.asarray(b, float)
    if method == "auto":
        method = "dense" if c.size <= DENSE_MAX else "levinson"
    if method == "dense":
        try:
            return sla.cho_solve(sla.cho_factor(sla.toeplitz(c)), b)
        except np.linalg.LinAlgError:
            raise TlsnoiseError("the covariance block is not positive definite", field="covariance") from None
    if method == "levinson":
        return sla.solve_toeplitz((c, c), b, check_finite=False)
    raise TlsnoiseError(f"method must be 'auto', 'dense' or 'levinson', got {method!r}", field="method")


def toeplitz_logdet(c: ArrayLike, method: str = "auto") -> float:
    """``log det T`` of a symmetric positive definite Toeplitz matrix.

    Dense Cholesky up to :data:`DENSE_MAX`; above, the Durbin recursion (``log det = sum_k log v_k``
    with the prediction-error variances ``v_k``), O(n^2) without forming ``T``.
    """
    c = np.asarray(c, float)
    n = c.size
    if method == "auto":
        method = "dense" if n <= DENSE_MAX else "durbin"
    if method == "dense":
        try:
            L = np.linalg.cholesky(sla.toeplitz(c))
        except np.linalg.LinAlgError:
            raise TlsnoiseError("the covariance block is not positive definite", field="covariance") from None
        return float(2.0 * np.log(np.diag(L)).sum())
    if method != "durbin":
        raise TlsnoiseError(f"method must be 'auto', 'dense' or 'durbin', got {method!r}", field="method")
    r = c / c[0]
    phi = np.zeros(0)
    sig2 = 1.0
    logdet = n * np.log(c[0])
    for k in range(1, n):
        a = (r[k] - phi @ r[k - 1 : 0 : -1]) / sig2 if k > 1 else r[1]
        phi = np.concatenate([phi - a * phi[::-1], [a]])
        sig2 *= 1.0 - a * a
        if not sig2 > 0:
            raise TlsnoiseError("the covariance block is not positive definite", field="covariance")
        logdet += np.log(sig2)
    return float(logdet)


class BlockToeplitz:
    """A symmetric matrix of ``k x k`` blocks, each symmetric Toeplitz of size ``n`` (first columns).

    Parameters
    ----------
    blocks
        ``(k, k, n)`` first columns; ``blocks[i, j]`` must equal ``blocks[j, i]``.

    Vectors are ordered by block (channel): ``x = (x_0[0..n), x_1[0..n), ...)``.
    """

    def __init__(self, blocks: ArrayLike) -> None:
        b = np.asarray(blocks, float)
        if b.ndim != 3 or b.shape[0] != b.shape[1]:
            raise TlsnoiseError(f"blocks must have shape (k, k, n), got {b.shape}", field="blocks")
        if not np.allclose(b, b.transpose(1, 0, 2)):
            raise TlsnoiseError("the block matrix is not symmetric", field="blocks")
        self.blocks = b
        self.k, self.n = b.shape[0], b.shape[2]
        self._pre = None

    @property
    def size(self) -> int:
        return self.k * self.n

    def dense(self) -> NDArray[np.float64]:
        """The full matrix (only for small sizes)."""
        k, n = self.k, self.n
        out = np.empty((k * n, k * n))
        for i in range(k):
            for j in range(k):
                out[i * n : (i + 1) * n, j * n : (j + 1) * n] = sla.toeplitz(self.blocks[i, j])
        return out

    def matvec(self, x: ArrayLike) -> NDArray[np.float64]:
        """``S x`` by FFT: one forward transform per block row of ``x``, ``k^2`` spectral products."""
        k, n = self.k, self.n
        x = np.asarray(x, float).reshape(k, n, -1)
        m = 1 << int(np.ceil(np.log2(2 * n)))
        # circulant embedding of each symmetric Toeplitz block: (c_0..c_{n-1}, 0, c_{n-1}..c_1)
        emb = np.zeros((k, k, m))
        emb[:, :, :n] = self.blocks
        emb[:, :, m - n + 1 :] = self.blocks[:, :, :0:-1]
        fe = np.fft.rfft(emb, axis=-1)  # (k, k, m//2+1)
        fx = np.fft.rfft(x, m, axis=1)  # (k, m//2+1, r)
        fy = np.einsum("ijf,jfr->ifr", fe, fx)
        y = np.fft.irfft(fy, m, axis=1)[:, :n, :]
        return y.reshape(k * n, -1).squeeze(-1) if y.shape[-1] == 1 else y.reshape(k * n, -1)

    def _preconditioner(self) -> tuple[int, NDArray[np.complex128]]:
        if self._pre is None:
            n = self.n
            t = np.arange(n)
            # T. Chan's optimal circulant: c_j = ((n - j) t_j + j t_{n-j}) / n
            circ = (
                (n - t) * self.blocks
                + t * np.concatenate([self.blocks[:, :, :1], self.blocks[:, :, :0:-1]], axis=2)
            ) / n
            ev = np.fft.fft(circ, axis=-1).real  # (k, k, n), symmetric per frequency
            ev = np.moveaxis(ev, -1, 0)  # (n, k, k)
            try:
                inv = np.linalg.inv(ev)
            except np.linalg.LinAlgError:
                inv = np.linalg.pinv(ev)
            self._pre = (n, inv)
        return self._pre

    def precondition(self, r: NDArray[np.float64]) -> NDArray[np.float64]:
        """Apply the block-diagonal (lag-0) preconditioner to ``x``."""
        n, inv = self._preconditioner()
        k = self.k
        fr = np.fft.fft(r.reshape(k, n), axis=1)  # (k, n)
        fz = np.einsum("fij,jf->if", inv, fr)
        return np.fft.ifft(fz, axis=1).real.reshape(-1)

    def solve(
        self, b: ArrayLike, method: str = "auto", rtol: float = 1e-10, maxiter: int | None = None
    ) -> NDArray[np.float64]:
        """Solve ``S x = b``: ``"dense"`` (Cholesky), ``"pcg"`` or ``"auto"`` (dense up to DENSE_MAX)."""
        b = np.asarray(b, float)
        if method == "auto":
            method = "dense" if self.size <= DENSE_MAX else "pcg"
        if method == "dense":
            try:
                return sla.cho_solve(sla.cho_factor(self.dense()), b)
            except np.linalg.LinAlgError:
                raise TlsnoiseError(
                    "the covariance matrix is not positive definite", field="covariance"
                ) from None
        if method != "pcg":
            raise TlsnoiseError(f"method must be 'auto', 'dense' or 'pcg', got {method!r}", field="method")
        N = self.size
        A = LinearOperator((N, N), matvec=lambda v: self.matvec(v), dtype=float)
        M = LinearOperator((N, N), matvec=self.precondition, dtype=float)
        cols = b.reshape(N, -1)
        out = np.empty_like(cols)
        self.last_iterations = []
        for j in range(cols.shape[1]):
            its = [0]

            def count(_xk, its=its):
                its[0] += 1

            x, info = cg(A, cols[:, j], rtol=rtol, atol=0.0, M=M, maxiter=maxiter or 10 * N, callback=count)
            if info != 0:
                raise TlsnoiseError(f"conjugate gradients did not converge ({info})", field="covariance")
            out[:, j] = x
            self.last_iterations.append(its[0])
        return out.reshape(b.shape)
