"""Register Warp tests per device, Warp-style: ``test_x_cpu`` always, ``test_x_cuda_0`` where a GPU exists."""

from __future__ import annotations

import inspect

import warp as wp


def devices() -> list[str]:
    wp.config.log_level = wp.LOG_ERROR
    out = ["cpu"]
    if wp.get_cuda_device_count() > 0:
        out.append("cuda:0")
    return out


def add_device_tests(namespace: dict, func, name: str | None = None) -> None:
    """Add ``<name>_<device>`` test functions calling ``func(device, ...)`` to a test module's namespace."""
    name = name or func.__name__
    params = [p for p in inspect.signature(func).parameters.values() if p.name != "device"]
    for dev in devices():
        def test(*args, _dev=dev, **kw):
            return func(_dev, *args, **kw)

        test.__signature__ = inspect.Signature(params)
        test.__name__ = f"{name}_{dev.replace(':', '_')}"
        namespace[test.__name__] = test
