"""Register Warp tests per device, Warp-style: ``test_x_cpu`` and ``test_x_cuda_0``; on a machine without a GPU the
CUDA variant is still collected and reports itself skipped, so a run says what it did not test."""

from __future__ import annotations

import inspect

import pytest
import warp as wp

DEVICES = ("cpu", "cuda:0")


def has_device(dev: str) -> bool:
    wp.config.log_level = wp.LOG_ERROR
    return dev == "cpu" or wp.get_cuda_device_count() > 0


def devices() -> list[str]:
    """The devices of :data:`DEVICES` this machine has."""
    return [d for d in DEVICES if has_device(d)]


def add_device_tests(namespace: dict, func, name: str | None = None) -> None:
    """Add ``<name>_<device>`` test functions calling ``func(device, ...)`` to a test module's namespace, one per
    device of :data:`DEVICES` (skipped where the device is missing)."""
    name = name or func.__name__
    params = [p for p in inspect.signature(func).parameters.values() if p.name != "device"]
    for dev in DEVICES:
        def test(*args, _dev=dev, **kw):
            if not has_device(_dev):
                pytest.skip(f"no {_dev} device on this machine")
            return func(_dev, *args, **kw)

        test.__signature__ = inspect.Signature(params)
        test.__name__ = f"{name}_{dev.replace(':', '_')}"
        namespace[test.__name__] = test
