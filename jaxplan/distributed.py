"""Several devices and several hosts: the 1-D data mesh, placing host values on it, multi-host start-up.

One process drives all the devices of its host; with several hosts, each runs the same script
with ``--coordinator-address HOST:PORT --num-processes N --process-id I`` and
``initialize`` starts ``jax.distributed`` before anything touches a device. Meshes then span
every process's devices (``jax.devices()``), so the same jitted program (GSPMD, no pmap)
splits episodes or training batches over all of them, and replicated results (parameters,
returned metrics) are readable on every process.
"""

from __future__ import annotations

import argparse
from typing import Any, Optional, Sequence

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

__all__ = [
    "add_distributed_flags",
    "initialize",
    "initialize_from_args",
    "is_main_process",
    "data_mesh",
    "replicated",
    "batch_sharded",
    "put",
    "check_divisible",
    "spans_processes",
]


def add_distributed_flags(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Adds ``--coordinator-address``, ``--num-processes`` and ``--process-id`` (multi-host runs) to ``parser``."""
    g = parser.add_argument_group("several hosts (jax.distributed; leave out on one host)")
    g.add_argument("--coordinator-address", help="HOST:PORT of process 0, the same on every host")
    g.add_argument("--num-processes", type=int, help="number of processes (hosts) in the run")
    g.add_argument("--process-id", type=int, help="this process's index, 0 .. num-processes - 1")
    return parser


def initialize(
    coordinator_address: Optional[str] = None, num_processes: Optional[int] = None, process_id: Optional[int] = None
) -> bool:
    """Starts ``jax.distributed`` when any argument is given (call before any JAX computation).

    With none given it does nothing and returns False (one host). Arguments left out are for
    ``jax.distributed.initialize`` to detect (e.g. under SLURM); returns True once started.
    """
    if coordinator_address is None and num_processes is None and process_id is None:
        return False
    if num_processes is not None and num_processes < 1:
        raise ValueError(f"num_processes must be >= 1, got {num_processes}")
    if process_id is not None and (process_id < 0 or (num_processes is not None and process_id >= num_processes)):
        raise ValueError(f"process_id must be in [0, num_processes), got {process_id} of {num_processes}")
    jax.distributed.initialize(
        coordinator_address=coordinator_address, num_processes=num_processes, process_id=process_id
    )
    return True


def initialize_from_args(args: argparse.Namespace) -> bool:
    """``initialize`` with the flags of ``add_distributed_flags``."""
    return initialize(args.coordinator_address, args.num_processes, args.process_id)


def is_main_process() -> bool:
    """True on process 0 (the one that writes logs and result files)."""
    return jax.process_index() == 0


def data_mesh(devices: Optional[Sequence[Any]] = None, axis: str = "batch") -> Mesh:
    """A 1-D mesh over ``devices`` (default every device of every process) with one axis ``axis``."""
    devices = list(jax.devices() if devices is None else devices)
    if not devices:
        raise ValueError("need at least one device")
    return Mesh(np.array(devices), (axis,))


def replicated(mesh: Mesh) -> NamedSharding:
    """The sharding that keeps a full copy on every device of ``mesh``."""
    return NamedSharding(mesh, PartitionSpec())


def batch_sharded(mesh: Mesh) -> NamedSharding:
    """The sharding that splits the leading axis over ``mesh``'s one axis."""
    return NamedSharding(mesh, PartitionSpec(mesh.axis_names[0]))


def spans_processes(mesh: Mesh) -> bool:
    """True when ``mesh`` holds devices of other processes (a multi-host mesh)."""
    return any(d.process_index != jax.process_index() for d in mesh.devices.flat)


def put(tree: Any, sharding: NamedSharding) -> Any:
    """``jax.device_put(tree, sharding)``, also for a mesh over several processes.

    Every process must pass the same values; across processes they go through host memory.
    """
    if spans_processes(sharding.mesh):
        tree = jax.tree.map(np.asarray, tree)
    return jax.device_put(tree, sharding)


def check_divisible(batch: int, num_devices: int, what: str) -> None:
    """ValueError unless a batch of ``batch`` rows splits evenly over ``num_devices`` devices."""
    if batch % num_devices:
        raise ValueError(
            f"{what} is {batch}, which does not split evenly over {num_devices} devices: "
            f"use a multiple of {num_devices}, or fewer devices"
        )
