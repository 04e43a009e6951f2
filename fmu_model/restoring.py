"""numba kernels of the elastic restoring force and its derivative (docs/model.md sections 3-4).

One mode (scaled): r(x) = x + kappa x^3. Several modes: r_i(x) = Omega_i^2 x_i + c_i(x), where
the beads' cubic load c_i(x) = sum_jkl kappa_ijkl x_j x_k x_l is held in grid form

    c_i(x) = sum_g load_weights[i, g] y_g^3,   y_g = sum_j grid_shapes[g, j] x_j,

the cubes of G linear forms of x. For the beam the forms are the mode shapes at the 2N interior
points of a uniform grid of 2N + 1 intervals, y_g = w(x_g), and the weights the trapezoidal rule:
w^3 Phi_i is a sine-product series of degree <= 4N < 2 (2N + 1), which that rule integrates
exactly, so c_i is the projection integral itself in O(N G) and its Jacobian
R_ij - Omega_i^2 delta_ij = 3 sum_g load_weights[i, g] y_g^2 grid_shapes[g, j] in O(N^2 G)
(``granbeam.fmu_model.modes.cubic_grid``). The N-mode step loop (``oscillator_kernels.run_fast_modes``, with its
tangent map) writes these sums out in place, with a small dense LU factorisation with partial
pivoting for the Newton and tangent systems. Arrays and floats in,
no dataclasses (docs/architecture.md).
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
