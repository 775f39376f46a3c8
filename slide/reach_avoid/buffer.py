"""The replay buffer: a preallocated ring of transitions, saved whole in a training checkpoint."""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["ReplayBuffer"]


class ReplayBuffer:
    """Preallocated ring buffer of transitions, all fields as tensors with a leading index."""

    def __init__(
        self, capacity: int, spec: dict[str, tuple[tuple[int, ...], torch.dtype]], device: str = "cpu"
    ) -> None:
        self.capacity = int(capacity)
        self.data = {
            k: torch.zeros((self.capacity, *shape), dtype=dt, device=device) for k, (shape, dt) in spec.items()
        }
        self.ptr = 0
        self.size = 0

    def add(self, batch: dict[str, Tensor]) -> None:
        n = next(iter(batch.values())).shape[0]
        if n > self.capacity:
            raise ValueError(f"cannot add {n} transitions to a buffer of {self.capacity}")
        if self.ptr + n <= self.capacity:  # one contiguous block of rows: a slice copy, no index tensor
            for k, buf in self.data.items():
                buf[self.ptr : self.ptr + n] = batch[k]
        else:
            idx = (self.ptr + torch.arange(n, device=self.data[next(iter(self.data))].device)) % self.capacity
            for k, buf in self.data.items():
                buf.index_copy_(0, idx, batch[k].to(buf.dtype))
        self.ptr = (self.ptr + n) % self.capacity
        self.size = min(self.size + n, self.capacity)

    def sample(self, batch_size: int, generator: torch.Generator) -> dict[str, Tensor]:
        return self.take(self.sample_index(batch_size, generator))

    def sample_index(self, batch_size: int, generator: torch.Generator) -> Tensor:
        """Uniform row indices of stored transitions."""
        return torch.randint(self.size, (batch_size,), generator=generator, device=generator.device)

    def take(self, idx: Tensor, keys: tuple[str, ...] | None = None) -> dict[str, Tensor]:
        """The fields (all, or ``keys``) of rows ``idx`` (a 1-D index tensor; `index_select` copies
        the same rows as ``data[k][idx]`` without advanced indexing's overhead)."""
        return {k: self.data[k].index_select(0, idx) for k in (keys or self.data)}

    def rows_after(self, idx: Tensor) -> Tensor:
        """How many rows were written after each row ``idx`` (ring order, oldest first)."""
        return (self.ptr - 1 - idx) % self.capacity

    def state_dict(self) -> dict:
        return {"ptr": self.ptr, "size": self.size, "data": {k: v[: self.size].clone() for k, v in self.data.items()}}

    def load_state_dict(self, sd: dict) -> None:
        self.ptr, self.size = int(sd["ptr"]), int(sd["size"])
        for k, v in sd["data"].items():
            self.data[k][: self.size] = v
