"""How many CPU threads torch runs the training with (``Config.threads``; 0 = chosen here).

torch's default is one thread per core of the machine. Where the cores are shared, that is the slow
choice: torch's threads wait for each other at every operation, so one thread that is descheduled stalls
them all. Measured on a loaded 2-core machine (issue 21): one DepthNet step took 1.6 s with one thread
and 4.2-7.9 s with two. So with ``threads: 0`` the trainer takes the CPUs the process may use
(:func:`usable_cpus`: its affinity mask, capped by a cgroup CPU quota), shares them between the training
processes of this machine, and leaves out what other processes keep busy (the 1-minute load average).
"""

from __future__ import annotations

import logging
import os

from selfodom_data.cpus import usable_cpus

__all__ = ["choose_threads", "usable_cpus", "machine_load", "set_torch_threads"]

logger = logging.getLogger(__name__)


def machine_load() -> float:
    """The 1-minute load average (runnable processes, all of the machine); 0 where there is none."""
    try:
        return float(os.getloadavg()[0])
    except (AttributeError, OSError):
        return 0.0


def choose_threads(requested: int, cpus: int, load: float = 0.0, local_processes: int = 1) -> int:
    """torch's CPU thread count for one training process.

    ``requested`` > 0 (``threads=N``) is taken as it is. Otherwise: the ``cpus`` the process may use,
    shared between the ``local_processes`` training processes of this machine (torchrun's
    ``LOCAL_WORLD_SIZE``), less the CPUs that other work keeps busy (``load``, rounded), at least 1.
    """
    if requested > 0:
        return int(requested)
    procs = max(1, int(local_processes))
    share = max(1, int(cpus) // procs)
    idle = round(max(0.0, float(cpus) - max(0.0, float(load))))
    return max(1, min(share, idle // procs))


def set_torch_threads(requested: int = 0, local_processes: int = 1) -> int:
    """Set torch's CPU threads to ``requested`` or, with 0, to :func:`choose_threads` of this machine (an
    ``OMP_NUM_THREADS`` in the environment is then kept: the user chose). Logs the choice; returns it."""
    import torch

    if requested <= 0 and os.environ.get("OMP_NUM_THREADS"):
        n = torch.get_num_threads()
        logger.info("CPU threads: %d (OMP_NUM_THREADS)", n)
        return n
    if requested > 0:
        n = int(requested)
    else:
        cpus, load = usable_cpus(), machine_load()
        n = choose_threads(0, cpus, load, local_processes)
        logger.info(
            "CPU threads: %d (%d usable CPUs, load %.1f%s; threads=N sets it)",
            n,
            cpus,
            load,
            f", {local_processes} training processes" if local_processes > 1 else "",
        )
    torch.set_num_threads(n)
    return n
