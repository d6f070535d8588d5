"""`vmorals train` under torchrun: the process group, each process's share of a batch, and rank 0's decisions.

``torchrun --nproc-per-node N -m vmorals_cli train ...`` starts N processes and sets ``RANK``, ``WORLD_SIZE`` and
``LOCAL_RANK`` (and the rendezvous address) in each; :func:`start` reads them and joins the process group (gloo on
the CPU, nccl on CUDA). Nothing here needs a package beyond torch (``torch.distributed`` ships with it).

* :class:`Dist` is one process's view: its rank, the world size, and the collectives the trainer needs --
  :meth:`Dist.agree` (rank 0's value on every rank: the decisions that must never diverge), :meth:`Dist.on_main`
  (run a step on rank 0 only, every rank gets its result or its error), :meth:`Dist.all_sum`.
  :data:`SINGLE` is the single-process one: every method is the identity and no collective runs.
* ``model.BatchShard`` (:meth:`Dist.shard`) is what ``model.pair_losses`` needs to compute the loss of the
  *global* batch from one process's rows: the latents of all rows (its ``gather``: the contrastive loss is over
  pairs of rows) and this process's rows of the global batch's noise (its ``randn_like``).

torch is imported inside the functions: importing this module costs nothing.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any, Callable, TypeVar

from .errors import UsageError, VmoralsError

__all__ = ["ENV_VARS", "BACKENDS", "launched", "env_rank", "env_world_size", "local_world_size", "requested",
           "check_batch", "start", "Dist", "SINGLE"]

#: What torchrun sets in every process it starts (all three: launched by torchrun).
ENV_VARS = ("RANK", "WORLD_SIZE", "LOCAL_RANK")
BACKENDS = ("auto", "gloo", "nccl")
LAUNCH = "launch it with `torchrun --nproc-per-node N -m vmorals_cli train ...`"

T = TypeVar("T")


def launched() -> bool:
    """Whether this process was started by torchrun (RANK, WORLD_SIZE and LOCAL_RANK are all set)."""
    return all(os.environ.get(v, "") != "" for v in ENV_VARS)


def _env_int(name: str, default: int) -> int:
    try:
        return int(os.environ.get(name, default))
    except ValueError:
        raise UsageError(f"the environment variable {name}={os.environ.get(name)!r} is not a number: {LAUNCH}")


def env_rank() -> int:
    """This process's rank under torchrun, 0 otherwise."""
    return _env_int("RANK", 0) if launched() else 0


def env_world_size() -> int:
    """The number of processes under torchrun, 1 otherwise."""
    return _env_int("WORLD_SIZE", 1) if launched() else 1


def local_world_size() -> int:
    """The processes torchrun started on this node (they share its cores), 1 otherwise."""
    return max(1, _env_int("LOCAL_WORLD_SIZE", env_world_size())) if launched() else 1


def requested(ddp: bool) -> bool:
    """Whether this train runs distributed: under torchrun always (``--ddp`` or not); ``--ddp`` without torchrun is a
    one-line UsageError."""
    if launched():
        return True
    if ddp:
        raise UsageError(f"--ddp: this process was not started by torchrun (RANK, WORLD_SIZE, LOCAL_RANK unset): "
                         f"{LAUNCH}")
    return False


def check_batch(batch_size: int, world: int) -> int:
    """The rows per process of a global batch of ``batch_size``; a one-line UsageError when it does not divide."""
    if batch_size % world:
        raise UsageError(f"--batch-size {batch_size} is the global batch: it must be divisible by the {world} "
                         f"processes (each takes batch/{world}); use a multiple of {world}")
    return batch_size // world


def start(backend: str, device: str) -> "Dist":
    """Join torchrun's process group: ``backend`` auto (nccl when ``device`` is cuda, gloo on the CPU), gloo or
    nccl; on CUDA this process takes the GPU ``LOCAL_RANK``. Bad combinations are one-line UsageErrors, raised
    before anything waits for the other processes."""
    import torch
    import torch.distributed as dist

    if backend not in BACKENDS:
        raise UsageError(f"--ddp-backend must be auto, gloo or nccl, got {backend!r}")
    chosen = ("nccl" if device == "cuda" else "gloo") if backend == "auto" else backend
    if chosen == "nccl" and device != "cuda":
        raise UsageError("--ddp-backend nccl needs CUDA, and this run is on the CPU (no CUDA device, or --device "
                         "cpu): use --ddp-backend gloo (or auto)")
    rank, world, local = env_rank(), env_world_size(), _env_int("LOCAL_RANK", 0)
    if device == "cuda":
        n_gpu = torch.cuda.device_count()
        if local >= n_gpu:
            raise UsageError(f"LOCAL_RANK {local} but this node has {n_gpu} CUDA device(s): start at most {n_gpu} "
                             "processes per node (torchrun --nproc-per-node)")
        torch.cuda.set_device(local)
    if not dist.is_initialized():
        dist.init_process_group(chosen, rank=rank, world_size=world)
    return Dist(rank=rank, world=world, local_rank=local, backend=chosen, device=device)


@dataclass(frozen=True)
class Dist:
    """One process of a distributed train (``backend`` "" = the single process, :data:`SINGLE`)."""

    rank: int = 0
    world: int = 1
    local_rank: int = 0
    backend: str = ""
    device: str = "cpu"

    @property
    def active(self) -> bool:
        return self.backend != ""

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    def describe(self, batch_size: int) -> dict[str, Any]:
        """What the record and the checkpoint say about the engine."""
        return {"backend": self.backend, "world_size": self.world, "global_batch": batch_size,
                "batch_per_process": batch_size // self.world}

    def shard(self) -> Any:
        """This process's share of every batch, a ``model.BatchShard`` (None in a single process: the batch is
        whole)."""
        if not self.active:
            return None
        from .model import BatchShard

        return BatchShard(self.rank, self.world)

    def agree(self, value: T) -> T:
        """Rank 0's ``value`` (any picklable object) on every rank."""
        if not self.active:
            return value
        import torch.distributed as dist

        box = [value]
        dist.broadcast_object_list(box, src=0)
        return box[0]

    def on_main(self, step: Callable[[], T]) -> T:
        """Run ``step`` on rank 0 only; every rank returns its result, or raises when it raised there (the error
        itself on rank 0, a VmoralsError with its message and exit code on the others), so that no rank waits for
        one that failed."""
        if not self.active:
            return step()
        result: Any = None
        failure: tuple[str, int] | None = None
        error: BaseException | None = None
        if self.is_main:
            try:
                result = step()
            except Exception as exc:  # shared below, then raised again here
                error = exc
                failure = (str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__,
                           getattr(exc, "exit_code", 1))
        result, failure = self.agree((result if failure is None else None, failure))
        if error is not None:
            raise error
        if failure is not None:
            exc = VmoralsError(f"rank 0 failed: {failure[0]}")
            exc.exit_code = failure[1]
            raise exc
        return result

    def all_sum(self, values: Any) -> list[float]:
        """The sum over ranks of a 1-D tensor (float64, on the collective's device), as floats."""
        if not self.active:
            return [float(v) for v in values]
        import torch.distributed as dist

        t = values.detach().double().to("cuda" if self.backend == "nccl" else "cpu")
        dist.all_reduce(t)
        return t.tolist()

    def close(self) -> None:
        """Leave the process group after the last collective, every rank together (a barrier first: a rank that
        left while another still finished a broadcast aborted it with SIGABRT); idempotent."""
        if not self.active:
            return
        import torch.distributed as dist

        if dist.is_initialized():
            dist.barrier()
            dist.destroy_process_group()


def leave(code: int = 0) -> None:
    """End a torchrun process that has finished its work (files written, group left): flush stdio and exit at once.
    The interpreter's teardown is skipped on purpose: under load, gloo's C++ threads were seen to abort one rank at
    exit ("terminate called without an active exception", SIGABRT) after a successful run, which torchrun then
    reports as a failure of the whole job."""
    import sys

    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    os._exit(code)


#: The single process: no process group, every collective is the identity.
SINGLE = Dist()
