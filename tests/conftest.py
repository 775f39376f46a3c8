"""Shared test set-up: one thread (CI has 2 cores), deterministic torch."""
import pytest
import torch

torch.set_num_threads(1)


@pytest.fixture(scope="session")
def scene():
    from slide.scene import Scene

    return Scene()
