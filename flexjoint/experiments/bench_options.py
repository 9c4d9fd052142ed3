"""The bench's option sets (``--set`` items), by what each adds to a row: the vocabulary of
the catalogue (:mod:`flexjoint.experiments.bench`) and of its paced rows
(:mod:`flexjoint.experiments.bench_paced`); each with what it was measured to do."""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

from .targets import FORMER_RECOMMENDED, RECOMMENDED

if TYPE_CHECKING:
    from ..config import Config

EVERY = ["mpc.split_phases=true", "mpc.prepare_every_step=true"]  # every step prepared
# + a refresh's rollout on a second thread, beside the gradient step of the same preparation
# (unpaced: on this VM a loop that sleeps to each sample instant, sim.realtime, ran its
# preparations 15-25 % slower, cold caches after each sleep)
THREAD = ["mpc.refresh_thread=true"]
CHAINED = ["mpc.stage_jacobians=chained"]  # the law's Jacobian once per evaluation
BACKGROUND = ["mpc.background_refresh=7"]  # the whole refresh on a worker, 7 periods ahead
PROCESS = ["mpc.background_worker=process"]  # ... its condensing in a worker process
INTERLEAVED = ["mpc.background_worker=interleaved"]  # ... in pieces on the control thread
# ... in pieces on the thread, each only while the paced loop waits for its sample instant
# (control/idle_gate.py; with PACED): the control thread never waits for the GIL behind it
IDLE = ["mpc.background_worker=idle"]
RETRAIN_PROCESS = "scenario.online.retrain_worker=process"  # online retrains in a process
COMPILED = ["mpc.condensing=compiled"]  # a refresh's condensing in C (control/native.py)
# LAPACK's Cholesky (in C with COMPILED) and DAQP given the QP with an identity Hessian: with
# 130 link rows DAQP's own transform of them made the factorisation 0.36-0.54 against 0.25 ms
LAPACK = ["mpc.qp_factorization=lapack"]
# paced on the wall clock as on a robot, waiting for each sample instant by a busy wait
# (sim.realtime_wait: spin: the control thread keeps its CPU and caches, where the sleep's
# wake-up cost the report design 0.015-0.02 ms of latency): a background worker then has its
# L periods of 1 ms, where unpaced ones pass in a few tenths of that each (the N = 100 job,
# 4-5 ms, was waited for 2.3-3.9 ms at its take-up unpaced, not at all paced)
PACED = ["sim.realtime=true", "sim.realtime_wait=spin"]
# + the control thread pinned to its CPU and the helpers (the background worker, a retrain
# process) to the other (sim.pin_threads): a worker woken by the job's submission ran on the
# control thread's CPU first, and the gradient step after it came back 0.3-1 ms late
# (io/affinity.py); rows "..., pinned", the paced rows' twins
PINNED = ["sim.pin_threads=true"]
# + the wait in C with the GIL released (sim.realtime_wait: spin_c): each time.sleep(0) of the
# spin is a clock_nanosleep that sleeps for the timer slack (72-154 us here), and cost the step
# after the wait 0.008-0.069 ms of its median; rows "... paced (spin_c) ...", the pinned rows'
# twins and N = 100 re-solved's (stop 28)
SPIN_C = ["sim.realtime_wait=spin_c"]
# + the control thread at SCHED_FIFO while the loop runs (sim.realtime_priority; stop 41): no
# normal thread or process takes its CPU (on this VM a kernel thread, kdamond.0, took bursts
# of 1.6-4 ms of a CPU twice a second); each recommended row's twin, "<its label>, FIFO"
FIFO = ["sim.realtime_priority=50"]
FIFO_LABEL = "FIFO"


def with_fifo_twins(
    add: Callable[..., None], taken: Callable[[str], bool]
) -> tuple[Callable[..., None], Callable[[str], bool]]:
    """``add`` that follows each recommended row
    (:data:`~flexjoint.experiments.targets.RECOMMENDED`), and each row whose twin is the
    recommended one (N = 100's since stop 41), and each row recommended when the twins came
    that has moved since (:data:`~flexjoint.experiments.targets.FORMER_RECOMMENDED`), with
    its twin: the same config with the
    control thread and its helpers at SCHED_FIFO while the loop runs
    (``sim.realtime_priority``, :data:`FIFO`), labelled "<label>, FIFO", with the same
    duration; and ``taken`` that lets such a row through where its twin is
    wanted (the rows that load a model only where taken)."""

    def twin(label: str) -> str:
        return f"{label}, {FIFO_LABEL}"

    def twinned(label: str) -> bool:  # (a recommended row, or one whose twin is: stop 41,
        # or one that was when the twins came: stop 42)
        return label in RECOMMENDED or twin(label) in RECOMMENDED or label in FORMER_RECOMMENDED

    def both(c: Config, label: str, *dur: float | None) -> None:
        add(c, label, *dur)
        if twinned(label):
            add(c.with_overrides(*FIFO), twin(label), *dur)

    def either(label: str) -> bool:
        mine = taken(label)  # (asked first: the catalogue's listing pass records it)
        return (twinned(label) and taken(twin(label))) or mine

    return both, either


__all__ = [
    "with_fifo_twins",
    "FIFO",
    "FIFO_LABEL",
    "EVERY",
    "THREAD",
    "CHAINED",
    "BACKGROUND",
    "PROCESS",
    "INTERLEAVED",
    "IDLE",
    "RETRAIN_PROCESS",
    "COMPILED",
    "LAPACK",
    "PACED",
    "PINNED",
    "SPIN_C",
]
