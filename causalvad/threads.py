"""How many CPU threads torch may use: the ``--threads`` option of every command that runs a model.

Why: OpenMP threads spin while they wait for work. Two causalvad processes on a 2-core machine,
each with 2 threads, slow each other about 20x, where with one thread each both run at their
single-thread speed. So a process uses the cores *it* was given, never more, and running several
at once is a matter of ``--threads 1`` each (or ``OMP_NUM_THREADS=1`` in their environment).

The default (``default_threads``), in this order:

1. ``OMP_NUM_THREADS`` when set to a positive integer (its first entry, for OpenMP's nested
   ``4,2`` form): what the user asked the environment for;
2. else the cores available to the process: its CPU affinity (``os.sched_getaffinity(0)``, where
   the platform has it; ``taskset`` and container CPU sets shrink it), else ``os.cpu_count()``,
   lowered to a cgroup v2 CPU quota (``/sys/fs/cgroup/cpu.max``, what ``docker --cpus`` sets) when
   there is one.

``apply_threads`` sets ``torch.set_num_threads`` and, once per process and only while torch
still allows it (it refuses after parallel work has started), ``torch.set_num_interop_threads``.
``cli.main`` applies it before a command that runs torch work (registered with ``torch=True``,
which gives it the ``--threads`` option). ``causalvad train`` then gives the run config's
``train.threads`` precedence when it is non-zero (0, the default, keeps ``--threads``), so a
run folder's recorded value still means what it said.
"""

from __future__ import annotations

import argparse
import math
import os
from pathlib import Path

CGROUP_CPU_MAX = Path("/sys/fs/cgroup/cpu.max")

_interop_set = False


def _omp_threads(environ) -> int | None:
    """OMP_NUM_THREADS as a positive integer, or None when unset, empty or not a count."""
    value = (environ.get("OMP_NUM_THREADS") or "").split(",")[0].strip()
    if value.isdigit() and int(value) > 0:
        return int(value)
    return None


def _cgroup_cpus(path: Path) -> int | None:
    """CPUs a cgroup v2 quota allows (``QUOTA PERIOD``, rounded up), or None without a quota."""
    try:
        quota, period = path.read_text().split()[:2]
        if quota == "max":
            return None
        return max(1, math.ceil(int(quota) / int(period)))
    except (OSError, ValueError):
        return None


def available_cores(cgroup_path: Path | None = None) -> int:
    """Cores this process may run on: its affinity (else os.cpu_count()), capped by a cgroup quota
    (read from ``cgroup_path``, default ``CGROUP_CPU_MAX``)."""
    if hasattr(os, "sched_getaffinity"):
        cores = len(os.sched_getaffinity(0))
    else:
        cores = os.cpu_count() or 1
    quota = _cgroup_cpus(CGROUP_CPU_MAX if cgroup_path is None else cgroup_path)
    return max(1, min(cores, quota) if quota else cores)


def default_threads(environ=None) -> int:
    """``OMP_NUM_THREADS`` when it is a positive integer, else ``available_cores()``."""
    omp = _omp_threads(os.environ if environ is None else environ)
    return omp if omp is not None else available_cores()


def parse_threads(text) -> int:
    """``--threads`` as argparse reads it: a positive integer, else an error naming the option."""
    try:
        value = int(str(text).strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"--threads is {text!r}; expected a positive integer (torch CPU threads)") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"--threads is {value}; expected a positive integer (torch CPU threads)")
    return value


def add_threads_argument(parser) -> None:
    parser.add_argument("--threads", type=parse_threads, default=None, metavar="N",
                        help="torch CPU threads (default: OMP_NUM_THREADS if set, else the cores available to this "
                             "process, from its CPU affinity). Running several jobs on one machine: give each "
                             "--threads 1 (or cores / jobs); more threads than cores make them slow each other many times over")


def apply_threads(threads: int | None = None) -> int:
    """Set torch's intra-op threads to ``threads`` (None: ``default_threads()``) and, if torch
    still allows it, its inter-op threads too. Returns the number set."""
    import torch  # heavy: torch

    global _interop_set
    n = default_threads() if threads is None else threads
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ValueError(f"--threads is {n!r}; expected a positive integer (torch CPU threads)")
    torch.set_num_threads(n)
    if not _interop_set:
        _interop_set = True
        try:
            torch.set_num_interop_threads(n)
        except RuntimeError:
            pass  # parallel work already ran in this process (or it was set before): torch keeps its pool
    return n
