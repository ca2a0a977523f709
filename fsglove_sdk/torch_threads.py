"""Run small torch problems on one thread.

The calibration's and simulator's optimisations are tiny (a few hundred vertices);
torch's intra-op thread pool costs more than it gains there and, on a busy
machine, makes each solve 10–20× slower. The previous setting is restored after.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager


@contextmanager
def single_threaded_torch() -> Iterator[None]:
    """Within the block, torch uses one intra-op thread (torch is imported here, lazily)."""
    import torch

    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(previous)
