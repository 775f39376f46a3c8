"""`BatchedFunction` (one mapped CasADi call for a torch batch) against the Function called per item."""

import casadi as ca
import numpy as np
import pytest
import torch

from slide.casadi_batch import BatchedFunction


def matrix_function() -> ca.Function:
    """Two column-vector inputs, a 3 x 2 output: tests the column-major layout both ways."""
    x, y = ca.SX.sym("x", 3), ca.SX.sym("y", 2)
    return ca.Function("f", [x, y], [ca.horzcat(ca.sin(x) * y[0], ca.vertcat(y, x[0] * x[2]) + 1)])


@pytest.mark.parametrize("n", [1, 2, 7, 128])
def test_the_batched_call_is_the_function_per_item(n):
    f, gen = matrix_function(), torch.Generator().manual_seed(n)
    x = torch.randn(n, 3, generator=gen, dtype=torch.float64)
    y = torch.randn(n, 2, generator=gen, dtype=torch.float32)  # converted to float64 on the way in
    got = BatchedFunction(f)(x, y)
    want = np.stack([np.asarray(f(x[i].numpy(), y[i].double().numpy())) for i in range(n)])
    assert got.shape == (n, 3, 2) and got.dtype == torch.float64
    np.testing.assert_array_equal(got.numpy(), want)


def test_strided_inputs_repeated_calls_and_an_empty_batch():
    f = BatchedFunction(matrix_function())
    base = torch.randn(6, 8, dtype=torch.float64)
    x, y = base[:, 1:7:2], base[:, :2].t().contiguous().t()  # non-contiguous views
    first = f(x, y).clone()
    f(torch.zeros(6, 3), torch.zeros(6, 2))  # the cached buffer of this size, reused with other inputs
    np.testing.assert_array_equal(f(x, y).numpy(), first.numpy())
    want = np.stack([np.asarray(f.function(x[i].numpy(), y[i].numpy())) for i in range(6)])
    np.testing.assert_array_equal(first.numpy(), want)
    assert f(x[:0], y[:0]).shape == (0, 3, 2)


def test_without_function_buffers_the_same_numbers():
    """The path for a CasADi without `Function.buffer` (an entry with no buffer) gives the same answer."""
    from safefilters.casadi_map import MappedFunction

    f, gen = matrix_function(), torch.Generator().manual_seed(3)
    x, y = (torch.randn(4, d, generator=gen, dtype=torch.float64).numpy() for d in (3, 2))
    plain = MappedFunction(f)
    plain._mapped[4] = (f.map(4, "serial"), None, None)
    np.testing.assert_array_equal(plain(x, y), MappedFunction(f)(x, y))
