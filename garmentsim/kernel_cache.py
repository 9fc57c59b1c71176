"""Warp's kernel modules, compiled once per machine: say so before a module compiles, so no minute passes silent.

Warp compiles a kernel module on its first launch on a device and keeps the binary in its kernel cache
(``wp.config.kernel_cache_dir``). :func:`ensure_loaded` loads a module ahead of its first launch and, when its binary
for this device is not in the cache, announces the compile on one line first (:func:`patterns.progress.announce`).

Cold compile times on the 2-core CPU (Warp 1.20.1, 2026-12-24; ``docs/benchmarks.md``), without backward passes
(each module sets ``enable_backward`` off; with them: 1.2, 4.2 and 1.5 s): the body kernels 1.1 s, the cloth kernels
1.7 s, the render kernels 0.7 s.
"""

from __future__ import annotations

import os
import types

import warp as wp

from patterns.progress import announce

#: What each of our kernel modules is, for the announcement, and its cold CPU compile time here
MODULES = {
    "garmentsim.body.kernels": ("body", "about 1 s"),
    "garmentsim.cloth.kernels": ("cloth", "about 2 s"),
    "garmentsim.render.kernels": ("render", "about 1 s"),
}
_LOADED: set[tuple[str, str]] = set()


def is_cached(module: types.ModuleType, device) -> bool | None:
    """Whether ``module``'s binary for ``device`` is in Warp's kernel cache (None when Warp's layout is unknown)."""
    try:
        from warp._src.context import _resolve_module

        m = _resolve_module(module)
        dev = wp.get_device(device)
        block_dim = 1 if dev.is_cpu else m.options["block_dim"]
        ident = m.get_module_identifier(block_dim=block_dim)
        if dev.is_cpu:
            name = m._get_compile_output_name(dev, block_dim=block_dim)
            return os.path.isfile(os.path.join(wp.config.kernel_cache_dir, ident, name))
        folder = os.path.join(wp.config.kernel_cache_dir, ident)
        return os.path.isdir(folder) and any(f.endswith((".cubin", ".ptx")) for f in os.listdir(folder))
    except Exception:  # noqa: BLE001 (a Warp release with another cache layout: we cannot tell)
        return None


def ensure_loaded(module: types.ModuleType, device) -> None:
    """Load ``module`` on ``device`` now, announcing the compile when its binary is not cached yet."""
    key = (module.__name__, str(device))
    if key in _LOADED:
        return
    what, seconds = MODULES.get(module.__name__, (module.__name__, "seconds"))
    if is_cached(module, device) is not True:
        announce(f"compiling the {what} kernels for {wp.get_device(device)} (once per machine and Warp version, "
                 f"{seconds})")
    wp.load_module(module, device=device)
    _LOADED.add(key)
