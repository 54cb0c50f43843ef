"""One device rule for every command."""

import pytest
import torch

from prism.core.errors import InputError
from prism.core.devices import resolve_device


def test_auto_and_cpu_resolve_on_any_machine():
    assert resolve_device("cpu") == torch.device("cpu")
    assert resolve_device("auto").type == ("cuda" if torch.cuda.is_available() else "cpu")


@pytest.mark.parametrize("name, message", [("tpu", "is not a device"), ("meta", "not a device prism runs on")])
def test_unknown_or_unsupported_devices_name_the_option(name, message):
    with pytest.raises(InputError, match=f"--device: .*{message}"):
        resolve_device(name)


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has CUDA")
def test_cuda_without_a_cuda_device_is_a_clear_error():
    with pytest.raises(InputError, match="cuda:1 asked for, but no CUDA device is available"):
        resolve_device("cuda:1")
