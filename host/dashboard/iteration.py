"""Iterative training from the page: the refit half, in a child process.

The tracking run is an ordinary job for the controller node; once its run log
is written, `Refitter` refits the model on it (cellbot.workflow.steps.iterate)
in a separate process, so tens of seconds of GP fitting never hold the
dashboard's loop, its STOP button included, behind the interpreter lock.
"""

from __future__ import annotations

import multiprocessing
from collections.abc import Callable
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass


@dataclass(frozen=True)
class Refit:
    """One refit: the model it starts from, the tracking run it learns from, the model it writes."""

    model_path: str
    log_path: str
    out_path: str
    added: int = 0  # samples the run added
    error: str = ""  # why it failed ("" when it did not)


def refit(model_path: str, log_path: str, out_path: str) -> int:
    """Refit the model on the run's novel samples and save it; the number of samples added."""
    from ..learning.model import CellbotModel
    from ..workflow.runlog import RunLog
    from ..workflow.steps import iterate

    model, added = iterate(CellbotModel.load(model_path), [RunLog.load(log_path)])
    model.save(out_path)
    return added


class Refitter:
    """Runs one refit at a time in a fresh (spawned, not forked: the bus has threads) child process."""

    def __init__(self):
        self._pool = ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn"))
        self.busy = False

    def start(self, job: Refit, done: Callable[[Refit], None]) -> None:
        """Refit in the background; `done(result)` is called on a pool thread when it ends."""
        self.busy = True
        future = self._pool.submit(refit, job.model_path, job.log_path, job.out_path)

        def finished(f: Future) -> None:
            self.busy = False
            try:
                result = Refit(job.model_path, job.log_path, job.out_path, added=f.result())
            except Exception as exc:  # reported to the page: the refit failed, the rig goes on
                result = Refit(
                    job.model_path, job.log_path, job.out_path, error=f"{type(exc).__name__}: {exc}"
                )
            done(result)

        future.add_done_callback(finished)

    def close(self) -> None:
        self._pool.shutdown(wait=False, cancel_futures=True)
