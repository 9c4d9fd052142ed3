"""The machine's other tasks (stop 40): the threads of other processes and of the kernel that
ran while a probe or the bench's rows did, from a /proc tree (here a scripted one)."""

from __future__ import annotations

from pathlib import Path

from flexjoint.experiments import machine_tasks as mt


def _task(proc: Path, pid: int, tid: int, name: str, ns: int, ppid: int = 1) -> None:
    d = proc / str(pid) / "task" / str(tid)
    d.mkdir(parents=True, exist_ok=True)
    (d / "schedstat").write_text(f"{ns} 0 0\n")
    (d / "comm").write_text(name + "\n")
    (proc / str(pid) / "stat").write_text(f"{pid} ({name} x) S {ppid} 0 0\n")


def test_the_busiest_other_tasks_are_named_with_their_cpu_time(tmp_path):
    """Between two readings: a kernel thread that ran 86 ms and a process's thread 19 ms are
    named, the busiest first; this process and its child (a retrain worker) are left out, as
    are a task that did not run and one that began meanwhile."""
    proc = tmp_path / "proc"
    me = 4000
    _task(proc, 350, 350, "kdamond.0", 1_000_000_000, ppid=2)
    _task(proc, 1, 7, "tokio-rt-worker", 5_000_000, ppid=0)
    _task(proc, 1, 8, "idle-helper", 9_000_000, ppid=0)
    _task(proc, me, me, "flexjoint", 0)
    _task(proc, 4001, 4001, "python", 0, ppid=me)
    (proc / "self").mkdir()  # (not a pid: skipped)
    before = mt.task_times(proc)
    assert before[(350, 350)] == ("kdamond.0", 1_000_000_000)
    _task(proc, 350, 350, "kdamond.0", 1_086_000_000, ppid=2)
    _task(proc, 1, 7, "tokio-rt-worker", 24_000_000, ppid=0)
    _task(proc, me, me, "flexjoint", 900_000_000)
    _task(proc, 4001, 4001, "python", 300_000_000, ppid=me)
    _task(proc, 5000, 5000, "new", 50_000_000)
    after = mt.task_times(proc)
    ran = mt.busiest_others(before, after, own_pid=me, proc=proc)
    assert [(r["name"], r["pid"], round(r["ms"], 1)) for r in ran] == [
        ("kdamond.0", 350, 86.0), ("tokio-rt-worker", 1, 19.0)]  # fmt: skip
    assert mt.others_text(ran, 20.0) == (
        "kdamond.0 (pid 350) 86.0 ms, tokio-rt-worker (pid 1) 19.0 ms of CPU time in 20.0 s"
    )
    assert mt.others_text([], 1.0) == "none"
    assert mt.busiest_others(before, after, own_pid=me, most=1, proc=proc)[0]["ms"] == 86.0
    # without the child's parent known, the child's 300 ms count as another process's
    assert mt.busiest_others(before, after, own_pid=me, proc=tmp_path)[0]["name"] == "python"


def test_the_children_of_a_process_are_found_by_their_parent(tmp_path):
    proc = tmp_path / "proc"
    _task(proc, 4000, 4000, "flexjoint", 0, ppid=1)
    _task(proc, 4001, 4001, "python (child)", 0, ppid=4000)  # (a name with a space)
    _task(proc, 4002, 4002, "other", 0, ppid=1)
    assert mt._children(4000, proc) == {4001}


def test_without_a_proc_tree_there_are_no_tasks(tmp_path):
    assert mt.task_times(tmp_path / "none") == {}
