"""Taichi start-up, once per command, after the scene is validated; quiet unless asked."""

from __future__ import annotations

import contextlib
import io
import os
import sys


@contextlib.contextmanager
def silenced_descriptors(fds: tuple[int, ...] = (1, 2)):
    """Point file descriptors 1 and 2 at /dev/null while the block runs: output that C or C++
    code writes there itself (not through sys.stdout) is dropped; Python's streams are flushed
    first so nothing of ours is lost or reordered."""
    for stream in (sys.stdout, sys.stderr, sys.__stdout__, sys.__stderr__):
        try:
            stream.flush()
        except (AttributeError, ValueError, OSError):
            pass
    try:
        saved = [os.dup(fd) for fd in fds]
    except OSError:  # a descriptor is closed: nothing to protect
        yield
        return
    null = os.open(os.devnull, os.O_WRONLY)
    try:
        for fd in fds:
            os.dup2(null, fd)
        yield
    finally:
        _flush_c_stdio()
        for fd, old in zip(fds, saved):
            os.dup2(old, fd)
            os.close(old)
        os.close(null)


def _flush_c_stdio() -> None:
    """fflush(NULL): C stdio buffers written inside the block go to /dev/null, not out later."""
    try:
        import ctypes

        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError):
        pass


class BackendError(RuntimeError):
    """The requested backend is not available on this machine."""


def init_taichi(arch: str = "cpu", threads: int | None = None, verbose: bool = False) -> str:
    """Initialise Taichi; returns the backend's name. Its banner goes to stderr only if verbose."""
    if not verbose:
        os.environ["ENABLE_TAICHI_HEADER_PRINT"] = "0"
    # Taichi wraps sys.stdout when it is not the real one (CliRunner, pipes); we want plain prints.
    os.environ["TI_ENABLE_PYBUF"] = "0"
    sink = sys.stderr if verbose else io.StringIO()
    # Taichi's C++ side (the Vulkan probe's "RHI Error: Can not create Vulkan instance" where a
    # Vulkan loader but no GPU is installed) writes to the real descriptors 1 and 2.
    with contextlib.redirect_stdout(sink), (contextlib.nullcontext() if verbose else
                                            silenced_descriptors()):
        import taichi as ti

        kwargs = dict(default_fp=ti.f32, default_ip=ti.i32, random_seed=0,
                      log_level=ti.INFO if verbose else ti.ERROR)
        if threads:
            kwargs["cpu_max_num_threads"] = int(threads)
        # Not ti.gpu: it also probes OpenGL/GLES, which segfaults on a headless machine.
        gpus = [ti.cuda, ti.metal, ti.vulkan]
        if not verbose:
            ti.set_logging_level(ti.ERROR)  # the probes' "libcuda.so not found" warnings
        ti.init(arch=gpus if arch == "gpu" else ti.cpu, **kwargs)
        chosen = ti.lang.impl.current_cfg().arch
    name = str(chosen).split(".")[-1]
    if arch == "gpu" and chosen in (ti.x64, ti.arm64):
        raise BackendError("--arch gpu: no GPU backend (CUDA, Vulkan, Metal) is available on "
                           "this machine; use --arch cpu")
    return name
