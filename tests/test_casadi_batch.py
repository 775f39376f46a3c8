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


# --- the compile cache ---
def _function(name: str = "cached_f"):
    import casadi as ca

    x, y = ca.SX.sym("x", 3), ca.SX.sym("y", 2)
    return name, [x, y], [ca.vertcat(ca.sin(x[0]) * y[1] + x[2] / (1 + y[0] ** 2), ca.sqrt(x[1] ** 2 + 1))]


def test_a_compiled_function_is_built_once_per_cache_and_equals_the_virtual_machine_bitwise(tmp_path, monkeypatch):
    from slide.casadi_batch import BatchedFunction, build_function

    monkeypatch.setenv("SLIDE_JIT_CACHE", str(tmp_path))
    vm, compiled_flag = build_function(*_function(), jit=False)
    first, compiled = build_function(*_function(), jit=True)
    entries = list(tmp_path.glob("cached_f-*.so"))
    assert compiled and not compiled_flag and len(entries) == 1 and first.is_a("External")
    stamp = entries[0].stat().st_mtime_ns
    second, _ = build_function(*_function(), jit=True)  # loaded, not built again
    assert [p.name for p in tmp_path.iterdir()] == [entries[0].name] and entries[0].stat().st_mtime_ns == stamp
    rng = np.random.default_rng(0)
    x, y = (torch.from_numpy(rng.normal(size=(1000, k)) * 3) for k in (3, 2))
    want = BatchedFunction(vm)(x, y)
    for f in (first, second):
        assert torch.equal(BatchedFunction(f)(x, y), want)
    name, inputs, _ = _function()
    import casadi as ca

    build_function(name, inputs, [ca.vertcat(inputs[0][0] * 2)], jit=True)  # other source: another entry
    assert len(list(tmp_path.glob("cached_f-*.so"))) == 2


def test_a_broken_cache_entry_is_built_again_and_the_cache_can_be_off(tmp_path, monkeypatch):
    from slide.casadi_batch import BatchedFunction, build_function

    good, broken = tmp_path / "good", tmp_path / "broken"
    monkeypatch.setenv("SLIDE_JIT_CACHE", str(good))
    f, _ = build_function(*_function("broken_f"), jit=True)
    (entry,) = good.glob("broken_f-*.so")
    broken.mkdir()
    (broken / entry.name).write_bytes(b"not a shared object")  # the same key, cut short
    monkeypatch.setenv("SLIDE_JIT_CACHE", str(broken))
    again, compiled = build_function(*_function("broken_f"), jit=True)
    x, y = torch.ones(4, 3), torch.ones(4, 2)
    assert compiled and (broken / entry.name).stat().st_size == entry.stat().st_size
    assert torch.equal(BatchedFunction(again)(x, y), BatchedFunction(f)(x, y))
    monkeypatch.setenv("SLIDE_JIT_CACHE", "off")
    build_function(*_function("off_f"), jit=True)
    assert not list(tmp_path.rglob("off_f-*"))
