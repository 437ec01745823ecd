"""Will a scene fit this machine? The particle count planned before any lattice is built, and the
memory it needs against what this process may use (the machine's, or a cgroup's limit: Slurm's
--mem, Docker's --memory). Refused with a SceneError naming the key."""

from __future__ import annotations

import os
from pathlib import Path

from ..errors import SceneError
from ..geometry.seeding import MAX_PARTICLES, Layout, plan_layout
from ..scene.schema import Scene
from ..solver.model import estimate_memory


def machine_memory(cgroup_root: Path = Path("/sys/fs/cgroup"),
                   proc_cgroup: Path = Path("/proc/self/cgroup")) -> int:
    """The memory this process may use: the machine's, or less where a cgroup limits it (Slurm's
    --mem, Docker's --memory), read from cgroup v2 memory.max or v1 memory.limit_in_bytes of
    this process's cgroup and every cgroup above it."""
    try:
        total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        total = 8 * 2**30
    limit = cgroup_memory_limit(cgroup_root, proc_cgroup)
    return min(total, limit) if limit else total


def cgroup_memory_limit(cgroup_root: Path, proc_cgroup: Path) -> int | None:
    """The tightest memory limit on this process's cgroups [bytes], None if there is none."""
    try:
        lines = Path(proc_cgroup).read_text().splitlines()
    except OSError:
        lines = []
    places = []  # (folder, limit file name)
    for line in lines:
        parts = line.split(":", 2)
        if len(parts) != 3:
            continue
        rel = parts[2].strip().lstrip("/")
        if parts[0] == "0" and parts[1] == "":
            places.append((Path(cgroup_root) / rel, "memory.max"))
        elif "memory" in parts[1].split(","):
            places.append((Path(cgroup_root) / "memory" / rel, "memory.limit_in_bytes"))
    if not places:  # no /proc: the root of a namespaced cgroup view, as in a container
        places = [(Path(cgroup_root), "memory.max"),
                  (Path(cgroup_root) / "memory", "memory.limit_in_bytes")]
    limits = []
    for folder, name in places:
        for d in (folder, *folder.parents):
            if d == Path(cgroup_root).parent:
                break
            try:
                text = (d / name).read_text().strip()
            except OSError:
                continue
            if text.isdigit() and int(text) < 2**60:  # "max", or v1's "unlimited" 2^63 - page
                limits.append(int(text))
    return min(limits) if limits else None


def check_capacity(scene: Scene, layout: Layout | None = None) -> tuple[Layout, int]:
    """Plans the layout and refuses a scene that would not fit this machine's memory."""
    key = "fluid.spacing" if scene.fluid.spacing is not None else "fluid.particles"
    if scene.fluid.spacing is not None:
        # Count before building the lattice: a tiny spacing must not exhaust memory to find out.
        approx = sum(_lattice_estimate(b.size, scene.fluid.spacing) for b in scene.fluid.blocks)
        if approx > MAX_PARTICLES:
            raise SceneError(scene.source, key, f"about {approx:.3g} particles would need more "
                             f"memory than this machine has; use a larger spacing")
    layout = layout or plan_layout(scene)
    if layout.particles < 1 and not (scene.emitters and not scene.fluid.blocks):
        raise SceneError(scene.source, key, "the blocks hold no particle at this spacing; "
                                            "use a smaller spacing or larger blocks")
    count = layout.particles
    if scene.has_flow:  # the fields hold the budget (sim/flow.py)
        from .flow import plan_flow

        count = plan_flow(scene, layout.particles, layout.spacing).capacity
        key = "fluid.max_particles"
    need = estimate_memory(scene.dim, count, layout.spacing, scene.solver.kernel_ratio,
                           scene.domain.size, scene.solver.vorticity is not None)
    if scene.obstacles:
        from ..geometry.solids import obstacle_memory

        need += obstacle_memory(scene, layout.spacing, scene.solver.kernel_ratio * layout.spacing)
    have = machine_memory()
    if need > 0.8 * have:
        raise SceneError(scene.source, key, f"{count} particles need about "
                         f"{need / 2**30:.1f} GiB, more than this machine's "
                         f"{have / 2**30:.1f} GiB (or its memory limit) allows")
    return layout, need


def _lattice_estimate(size, spacing) -> float:
    n = 1.0
    for s in size:
        n *= max(s / spacing, 0.0)
    return n
