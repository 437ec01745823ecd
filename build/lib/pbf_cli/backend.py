"""Taichi start-up, once per command, after the scene is validated; quiet unless asked."""

from __future__ import annotations

import contextlib
import io
import os
import sys


class BackendError(RuntimeError):
    """The requested backend is not available on this machine."""


def init_taichi(arch: str = "cpu", threads: int | None = None, verbose: bool = False) -> str:
    """Initialise Taichi; returns the backend's name. Its banner goes to stderr only if verbose."""
    if not verbose:
        os.environ["ENABLE_TAICHI_HEADER_PRINT"] = "0"
    # Taichi wraps sys.stdout when it is not the real one (CliRunner, pipes); we want plain prints.
    os.environ["TI_ENABLE_PYBUF"] = "0"
    sink = sys.stderr if verbose else io.StringIO()
    with contextlib.redirect_stdout(sink):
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
