"""The machine's other tasks (issue 13): which threads of other processes, and of the kernel,
ran while a probe or the bench's rows did, and for how long (their CPU time from
``/proc/<pid>/task/<tid>/schedstat``, Linux). A controller's thread preempted by one of them
misses its period however fast its own work is: on the 2-core VM of stop 40 a kernel thread
(``kdamond.0``, the kernel's memory-access monitor DAMON) took 1.6-4 ms bursts of a CPU about
twice a second (86 ms in 20 s), the size of the gaps the bench's rows called *preempted*.
"""

from __future__ import annotations

import os
from pathlib import Path

PROC = Path("/proc")


def task_times(proc: Path = PROC) -> dict[tuple[int, int], tuple[str, int]]:
    """Every task's (thread's) CPU time so far: {(pid, tid): (name, ns)} from
    ``/proc/<pid>/task/<tid>/schedstat`` (its first field, the time on a CPU [ns]) and
    ``comm``; empty where there is no such file (not Linux). Tasks that end meanwhile are
    skipped. A few ms for a machine's hundred tasks."""
    out: dict[tuple[int, int], tuple[str, int]] = {}
    try:
        pids = [int(p.name) for p in proc.iterdir() if p.name.isdigit()]
    except OSError:
        return out
    for pid in pids:
        try:
            tids = [int(t.name) for t in (proc / str(pid) / "task").iterdir()]
        except OSError:
            continue
        for tid in tids:
            task = proc / str(pid) / "task" / str(tid)
            try:
                ns = int((task / "schedstat").read_text().split()[0])
                name = (task / "comm").read_text().strip()
            except (OSError, ValueError, IndexError):
                continue
            out[(pid, tid)] = (name, ns)
    return out


def busiest_others(
    before: dict, after: dict, own_pid: int | None = None, most: int = 5, proc: Path = PROC
) -> list[dict]:
    """The tasks of other processes (not ``own_pid``'s, default this one's, nor its
    children's: a task whose process's parent is it, in ``proc``) that ran between two
    :func:`task_times`, the busiest first: [{name, pid, tid, ms}] (their CPU time between
    the two [ms]), at most ``most`` of them. A task that began between the two is left out
    (its time before is not known)."""
    own = os.getpid() if own_pid is None else own_pid
    ours = {own} | _children(own, proc)
    ran = []
    for key, (name, ns) in after.items():
        pid, tid = key
        if pid in ours or key not in before:
            continue
        d = ns - before[key][1]
        if d > 0:
            ran.append({"name": name, "pid": pid, "tid": tid, "ms": d / 1e6})
    ran.sort(key=lambda r: -r["ms"])
    return ran[: max(0, int(most))]


def _children(pid: int, proc: Path = PROC) -> set[int]:
    """The processes whose parent is ``pid`` (its worker processes: a retrain child)."""
    out: set[int] = set()
    try:
        entries = [p for p in proc.iterdir() if p.name.isdigit()]
    except OSError:
        return out
    for p in entries:
        try:
            stat = (p / "stat").read_text()
            ppid = int(stat.rsplit(")", 1)[1].split()[1])
        except (OSError, ValueError, IndexError):
            continue
        if ppid == pid:
            out.add(int(p.name))
    return out


def others_text(ran: list[dict], seconds: float) -> str:
    """One line's words for :func:`busiest_others` over ``seconds`` [s]: 'kdamond.0 (pid
    350) 86.2 ms, ...', or 'none'."""
    if not ran:
        return "none"
    return ", ".join(f"{r['name']} (pid {r['pid']}) {r['ms']:.1f} ms" for r in ran) + (
        f" of CPU time in {seconds:.1f} s"
    )


__all__ = ["task_times", "busiest_others", "others_text"]
