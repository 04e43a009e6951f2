"""numba kernels of the elastic restoring force and its derivative (MODEL.md sections 3-4).

One mode (scaled): r(x) = x + kappa x^3. Several modes: r_i(x) = Omega_i^2 x_i + c_i(x), where
the beads' cubic load c_i(x) = sum_jkl kappa_ijkl x_j x_k x_l is held in grid form

    c_i(x) = sum_g load_weights[i, g] y_g^3,   y_g = sum_j grid_shapes[g, j] x_j,

the cubes of G linear forms of x. For the beam the forms are the mode shapes at the 2N interior
points of a uniform grid of 2N + 1 intervals, y_g = w(x_g), and the weights the trapezoidal rule:
w^3 Phi_i is a sine-product series of degree <= 4N < 2 (2N + 1), which that rule integrates
exactly, so c_i is the projection integral itself in O(N G) and its Jacobian
3 sum_g load_weights[i, g] y_g^2 grid_shapes[g, j] in O(N^2 G) (``fmu_model.modes.cubic_grid``).

Also here: the small dense LU solve of the N-mode Newton iteration and its tangent map.
Arrays and floats in (STYLE.md practice 1).
"""

from __future__ import annotations

from numba import njit


@njit(cache=True, inline="always")
def restoring(x, kappa):
    """x + kappa x^3: the scaled elastic force of one mode."""
    return x + kappa * x * x * x


@njit(cache=True, inline="always")
def restoring_slope(x, kappa):
    """d/dx restoring(x, kappa) = 1 + 3 kappa x^2."""
    return 1.0 + 3.0 * kappa * x * x


@njit(cache=True, inline="always")
def grid_values(x, grid_shapes, y):
    """y_g = sum_j grid_shapes[g, j] x_j (in place): the linear forms of the cubic load."""
    for g in range(grid_shapes.shape[0]):
        acc = 0.0
        for j in range(x.size):
            acc += grid_shapes[g, j] * x[j]
        y[g] = acc


@njit(cache=True, inline="always")
def modal_restoring(x, stiffness, grid_shapes, load_weights, y, out):
    """out_i = Omega_i^2 x_i + c_i(x) (module docstring); ``y`` (G,) is left holding y_g."""
    grid_values(x, grid_shapes, y)
    for i in range(x.size):
        acc = 0.0
        for g in range(y.size):
            yg = y[g]
            acc += load_weights[i, g] * (yg * yg * yg)
        out[i] = stiffness[i] * x[i] + acc


@njit(cache=True, inline="always")
def cubic_slope(y, grid_shapes, load_weights, scale, out):
    """out_ij = scale_i * d c_i / d x_j = scale_i * 3 sum_g load_weights[i, g] y_g^2 grid_shapes[g, j]
    for the grid values ``y`` of ``grid_values``."""
    n = out.shape[0]
    for i in range(n):
        for j in range(n):
            out[i, j] = 0.0
    for g in range(y.size):
        yg = 3.0 * y[g] * y[g]
        for i in range(n):
            factor = scale[i] * load_weights[i, g] * yg
            for j in range(n):
                out[i, j] += factor * grid_shapes[g, j]


@njit(cache=True)
def modal_restoring_slope(x, stiffness, grid_shapes, load_weights, y, out):
    """out_ij = d r_i / d x_j = Omega_i^2 delta_ij + 3 sum_g load_weights[i, g] y_g^2 grid_shapes[g, j],
    the exact derivative of ``modal_restoring``; ``y`` (G,) is scratch."""
    grid_values(x, grid_shapes, y)
    n = x.size
    for i in range(n):
        for j in range(n):
            out[i, j] = 0.0
    for g in range(y.size):
        yg = 3.0 * y[g] * y[g]
        for i in range(n):
            factor = load_weights[i, g] * yg
            for j in range(n):
                out[i, j] += factor * grid_shapes[g, j]
    for i in range(n):
        out[i, i] += stiffness[i]


@njit(cache=True)
def lu_factor(matrix, pivots):
    """In-place LU factorisation with partial pivoting (rows swapped, ``pivots`` records them).
    Returns False when the matrix is singular."""
    n = matrix.shape[0]
    for col in range(n):
        pivot = col
        for row in range(col + 1, n):
            if abs(matrix[row, col]) > abs(matrix[pivot, col]):
                pivot = row
        pivots[col] = pivot
        if abs(matrix[pivot, col]) < 1e-300:
            return False
        if pivot != col:
            for k in range(n):
                matrix[col, k], matrix[pivot, k] = matrix[pivot, k], matrix[col, k]
        for row in range(col + 1, n):
            factor = matrix[row, col] / matrix[col, col]
            matrix[row, col] = factor
            for k in range(col + 1, n):
                matrix[row, k] -= factor * matrix[col, k]
    return True


@njit(cache=True)
def lu_solve(matrix, pivots, rhs, out):
    """out = A^-1 rhs for A factored by ``lu_factor`` (``rhs`` is overwritten)."""
    n = rhs.size
    for col in range(n):  # the row swaps of the factorisation, in order
        pivot = pivots[col]
        if pivot != col:
            rhs[col], rhs[pivot] = rhs[pivot], rhs[col]
    for col in range(n):
        for row in range(col + 1, n):
            rhs[row] -= matrix[row, col] * rhs[col]
    for row in range(n - 1, -1, -1):
        acc = rhs[row]
        for k in range(row + 1, n):
            acc -= matrix[row, k] * out[k]
        out[row] = acc / matrix[row, row]
