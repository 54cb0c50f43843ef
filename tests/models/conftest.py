"""The network tests run small forward and backward passes: torch on one thread, as in tests/train."""

from tests.train.conftest import _one_torch_thread  # noqa: F401  (the autouse fixture, shared)
