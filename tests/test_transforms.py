"""The per-axis transforms against scipy.fft and the eigenvectors they are meant to be.

Every check is exact up to float64 round-off (~1e-15 relative for these sizes); the tolerances
leave a factor of ~100.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.fft

import stso_jax as stso
from stso_jax.grid import Grid3D
from stso_jax.operators import second_difference_matrix
from stso_jax.transforms import (
    SpectralBasis,
    dct2,
    dst1,
    idct2,
    irdft,
    rdft,
    second_difference_symbol,
    transform_matrix,
)

SIZES = [2, 3, 8, 9, 16]


@pytest.mark.parametrize("n", SIZES)
def test_sine_and_cosine_transforms_are_scipys_orthonormal_ones(n):
    with jax.enable_x64(True):
        x = np.random.default_rng(n).normal(size=(3, n))
        np.testing.assert_allclose(dst1(x), scipy.fft.dst(x, type=1, norm="ortho"), atol=1e-13)
        np.testing.assert_allclose(dct2(x), scipy.fft.dct(x, type=2, norm="ortho"), atol=1e-13)
        np.testing.assert_allclose(idct2(x), scipy.fft.idct(x, type=2, norm="ortho"), atol=1e-13)
        # along a leading axis too
        np.testing.assert_allclose(
            dst1(x.T, axis=0), scipy.fft.dst(x.T, type=1, norm="ortho", axis=0), atol=1e-13
        )


@pytest.mark.parametrize("n", SIZES)
def test_real_fourier_transform_is_the_orthonormal_cosine_sine_basis(n):
    with jax.enable_x64(True):
        j = np.arange(n)
        rows = [np.ones(n) / np.sqrt(n)]
        for f in range(1, (n - 1) // 2 + 1):
            rows.append(np.sqrt(2 / n) * np.cos(2 * np.pi * f * j / n))
        if n % 2 == 0:
            rows.append(np.cos(np.pi * j) / np.sqrt(n))
        for f in range(1, (n - 1) // 2 + 1):
            rows.append(-np.sqrt(2 / n) * np.sin(2 * np.pi * f * j / n))
        basis = np.array(rows)  # coefficient p = <row p, x>
        x = np.random.default_rng(n).normal(size=(4, n))
        np.testing.assert_allclose(rdft(x), x @ basis.T, atol=1e-13)
        np.testing.assert_allclose(irdft(rdft(x)), x, atol=1e-13)
        np.testing.assert_allclose(basis @ basis.T, np.eye(n), atol=1e-13)


@pytest.mark.parametrize("boundary", ["dirichlet", "neumann", "periodic"])
@pytest.mark.parametrize("n", [3, 8, 9])
def test_each_transform_diagonalises_its_second_difference(boundary, n):
    """transform_matrix is written from the closed forms (sin / cos), independently of the
    FFT code: the two agree, and the matrix is the eigenbasis of the second difference."""
    grid = stso.Grid1D(n, 1.3, boundary)
    matrix = transform_matrix(n, boundary)
    np.testing.assert_allclose(matrix.T @ matrix, np.eye(n), atol=1e-13)
    forward = {"dirichlet": dst1, "neumann": dct2, "periodic": rdft}[boundary]
    with jax.enable_x64(True):
        np.testing.assert_allclose(forward(jnp.eye(n)), matrix, atol=1e-13)
    d2 = second_difference_matrix(grid)
    symbol = second_difference_symbol(n, grid.dx, boundary)
    np.testing.assert_allclose(
        matrix.T @ d2 @ matrix, np.diag(symbol), atol=1e-12 * np.abs(symbol).max()
    )


@pytest.mark.parametrize(
    "grid",
    [
        stso.Grid2D(6, 5, 1.0, 2.0, ("periodic", "dirichlet")),
        Grid3D(4, 5, 3, 1.0, 0.5, 2.0, ("neumann", "periodic", "dirichlet")),
    ],
    ids=["2d-mixed", "3d-mixed"],
)
@pytest.mark.slow
def test_basis_fft_and_matrix_methods_agree_and_invert(grid):
    with jax.enable_x64(True):
        x = jnp.asarray(np.random.default_rng(0).normal(size=(2, *grid.shape)))
        fft, matrix = SpectralBasis(grid, "fft"), SpectralBasis(grid, "matrix")
        assert fft.shape == tuple(grid.shape[k] for k in fft.axis_order)
        np.testing.assert_allclose(fft.forward(x), matrix.forward(x), atol=1e-13)
        np.testing.assert_allclose(fft.inverse(fft.forward(x)), x, atol=1e-13)
        # orthonormal: the norm of every field is kept
        np.testing.assert_allclose(
            jnp.sum(fft.forward(x) ** 2, axis=tuple(range(1, x.ndim))),
            jnp.sum(x**2, axis=tuple(range(1, x.ndim))),
            rtol=1e-13,
        )
        # the Laplacian's symbol in the coefficients' layout
        lap = jax.vmap(lambda u: stso.laplacian(u, grid))(x)
        symbol = fft.laplacian_symbol()
        np.testing.assert_allclose(
            fft.forward(lap), symbol * fft.forward(x), atol=1e-11 * np.abs(symbol).max()
        )


def test_float32_stays_float32():
    grid = stso.Grid2D(5, 4, 1.0, 1.0, ("periodic", "neumann"))
    x = jnp.ones((1, 5, 4), jnp.float32)
    basis = SpectralBasis(grid, "fft")
    assert basis.forward(x).dtype == jnp.float32
    assert basis.inverse(basis.forward(x)).dtype == jnp.float32


def test_bad_method_is_named():
    with pytest.raises(ValueError, match="method"):
        SpectralBasis(stso.Grid1D(8), "chebyshev")
