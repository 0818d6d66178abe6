"""Progress while jobs run: stages, the sweep bar, and a bar for long plugin steps.

How it travels: a job runs in a forked child (see :mod:`lfdbench.runner`); its
stage callback writes a small status file per running job in the sweep's folder
(``.lfdbench_status/<job id>.json``), and each finished job appends one JSON
line to ``.lfdbench_progress``. In the process that started the sweep a
:class:`SweepMonitor` thread reads both, whichever launcher ran the jobs (the
basic one in this process, or joblib workers), and draws a live display with
``rich`` on a terminal: a line per running job with its stage, and a sweep bar
with done / failed / running counts and an ETA. Without a terminal (CI logs)
it stays quiet and each job prints one plain line when it finishes.

Plugins use :func:`progress_bar` (exported from ``lfdbench``) for a long step
such as building a cache: inside a job it shows as the job's stage, elsewhere
as a rich bar on a terminal or a few plain lines.
"""

from __future__ import annotations

import json
import os
import sys
import threading
import time
from pathlib import Path
from typing import Callable, Iterable, Iterator, TypeVar

T = TypeVar("T")

STATUS_DIR = ".lfdbench_status"
PROGRESS_FILE = ".lfdbench_progress"
#: set in the sweep's environment while a live display draws the finished lines itself
LIVE_ENV = "LFDBENCH_LIVE"


# -- in a job: who hears about stages --------------------------------------------------
class _Reporter:
    """Where this process's stage and note texts go (set by the job's caller)."""

    stage: Callable[[str], None] | None = None
    note: Callable[[str], None] | None = None


_reporter = _Reporter()


def set_reporter(stage: Callable[[str], None] | None, note: Callable[[str], None] | None = None):
    """Route :func:`report_stage` / :func:`report_note` (and progress bars) to these callbacks."""
    _reporter.stage, _reporter.note = stage, note


def report_stage(text: str):
    if _reporter.stage is not None:
        _reporter.stage(text)


def report_note(text: str):
    """A one-off message (what a long step does, where its output goes)."""
    if _reporter.note is not None:
        _reporter.note(text)
    else:
        print(text, file=sys.stderr, flush=True)


def _fmt_s(seconds: float | None) -> str:
    if seconds is None or seconds != seconds or seconds == float("inf"):
        return "?"
    seconds = int(round(max(seconds, 0)))
    if seconds < 60:
        return f"{seconds} s"
    m, s = divmod(seconds, 60)
    if m < 60:
        return f"{m}m{s:02d}s"
    h, m = divmod(m, 60)
    return f"{h}h{m:02d}m"


def progress_bar(iterable: Iterable[T], total: int | None = None, description: str = "working",
                 note: str | None = None) -> Iterator[T]:
    """Iterate ``iterable`` and show how far along it is and how long is left.

    Inside a job the progress shows as the job's stage (in a sweep's live display
    or a single run's stage line); elsewhere as a ``rich`` bar when stderr is a
    terminal, or as a plain line every 10 % otherwise. ``note`` is printed once
    first (say what the step does, how long it takes, where its output goes).
    """
    if total is None:
        try:
            total = len(iterable)  # type: ignore[arg-type]
        except TypeError:
            total = None
    if note:
        report_note(note)
    t0 = time.time()
    if _reporter.stage is None and sys.stderr.isatty():
        try:
            from rich.progress import (BarColumn, MofNCompleteColumn, Progress, TextColumn,
                                       TimeElapsedColumn, TimeRemainingColumn)
        except ImportError:  # pragma: no cover - rich is a dependency
            pass
        else:
            with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                          TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn(),
                          transient=True, console=_stderr_console()) as bar:
                task = bar.add_task(description, total=total)
                for item in iterable:
                    yield item
                    bar.advance(task)
            print(f"{description}: done in {_fmt_s(time.time() - t0)}", file=sys.stderr)
            return
    last_shown = -1
    for i, item in enumerate(iterable, 1):
        yield item
        if not total:
            continue
        pct = int(100 * i / total)
        elapsed = time.time() - t0
        eta = elapsed / i * (total - i)
        if _reporter.stage is not None:
            if pct != last_shown:
                report_stage(f"{description} {pct}% (ETA {_fmt_s(eta)})")
                last_shown = pct
        elif pct // 10 != last_shown // 10 or i == total:
            print(f"{description}: {i}/{total} ({pct}%), ETA {_fmt_s(eta)}", file=sys.stderr,
                  flush=True)
            last_shown = pct


def _stderr_console():
    from rich.console import Console

    return Console(file=sys.stderr)


# -- status files --------------------------------------------------------------------------
def status_file(sweep_dir: Path, job_id: str) -> Path:
    return Path(sweep_dir) / STATUS_DIR / f"{job_id}.json"


def write_status(path: Path, **fields):
    """Replace the status file (tiny; written to a temp file and renamed)."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        tmp.write_text(json.dumps(fields))
        os.replace(tmp, path)
    except OSError:
        pass  # progress never fails a job


def clear_status(path: Path):
    try:
        path.unlink(missing_ok=True)
    except OSError:
        pass


def append_finished(sweep_dir: Path, entry: dict) -> int:
    """Append a finished job's line to the progress file; return the jobs finished so far.

    One short ``O_APPEND`` write per job is atomic, so parallel workers do not
    lose lines; the sweep's start empties the file.
    """
    path = Path(sweep_dir) / PROGRESS_FILE
    line = json.dumps(entry, separators=(",", ":")) + "\n"
    try:
        fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        try:
            os.write(fd, line.encode())
        finally:
            os.close(fd)
        return len({e.get("job") for e in read_finished(sweep_dir)})
    except OSError:
        return sum(1 for _ in Path(sweep_dir).glob("*/run.json"))


def read_finished(sweep_dir: Path) -> list[dict]:
    try:
        text = (Path(sweep_dir) / PROGRESS_FILE).read_text()
    except OSError:
        return []
    out = []
    for line in text.splitlines():
        try:
            entry = json.loads(line)
        except ValueError:
            continue
        if isinstance(entry, dict):
            out.append(entry)
    return out


def read_running(sweep_dir: Path) -> list[dict]:
    out = []
    for path in sorted((Path(sweep_dir) / STATUS_DIR).glob("*.json")):
        try:
            out.append(json.loads(path.read_text()))
        except (OSError, ValueError):
            continue
    return out


def reset(sweep_dir: Path):
    """Forget the progress of an earlier sweep in this folder."""
    import shutil

    try:
        (Path(sweep_dir) / PROGRESS_FILE).unlink(missing_ok=True)
        shutil.rmtree(Path(sweep_dir) / STATUS_DIR, ignore_errors=True)
    except OSError:
        pass


def finished_line(entry: dict, total: int | None, done: int) -> str:
    """``[3 of 10] dmp on lasa/Angle-v2: ok, 1.2 s`` (a failed job: its kind)."""
    prefix = f"[{done} of {total}] " if total else f"[{done}] "
    status = entry["status"] + (f" ({entry.get('kind')})" if entry["status"] != "ok" else "")
    if entry.get("reused"):
        status += ", reused"
    return f"{prefix}{entry.get('label')}: {status}, {entry.get('seconds', 0):.1f} s"


# -- the sweep's display, in the process that started it ----------------------------------------
class SweepMonitor:
    """Draws the sweep's progress from its folder until :meth:`stop`.

    ``live``: a rich display on stderr (the default when stderr is a terminal);
    otherwise nothing is drawn and the jobs print their own lines.
    """

    def __init__(self, sweep_dir: Path, n_jobs: int | None, name: str = "sweep",
                 workers: int = 1, live: bool | None = None):
        self.sweep_dir = Path(sweep_dir)
        self.n_jobs = n_jobs
        self.name = name
        self.workers = max(1, int(workers or 1))
        self.live = sys.stderr.isatty() if live is None else live
        self.started = time.time()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._printed = 0
        self._notes_seen: set[str] = set()
        self._live = None

    # counts from the folder
    def finished(self) -> list[dict]:
        seen, out = set(), []
        for e in read_finished(self.sweep_dir):
            if e.get("job") not in seen:
                seen.add(e.get("job"))
                out.append(e)
        return out

    def counts(self) -> dict:
        done = self.finished()
        return {"done": len(done), "ok": sum(e["status"] == "ok" for e in done),
                "failed": sum(e["status"] == "failed" for e in done),
                "skipped": sum(e["status"] == "skipped" for e in done),
                "reused": sum(bool(e.get("reused")) for e in done),
                "running": len(read_running(self.sweep_dir))}

    def eta(self) -> float | None:
        if not self.n_jobs:
            return None
        done = self.finished()
        fresh = [e.get("seconds", 0.0) for e in done if not e.get("reused")]
        left = self.n_jobs - len(done)
        if left <= 0:
            return 0.0
        if not fresh:
            return None
        per_job = sum(fresh) / len(fresh)
        running = read_running(self.sweep_dir)
        now = time.time()
        credit = sum(min(per_job, now - r.get("started", now)) for r in running)
        return max(0.0, (left * per_job - credit) / self.workers)

    # drawing
    def _renderable(self):
        from rich.console import Group
        from rich.progress_bar import ProgressBar
        from rich.table import Table
        from rich.text import Text

        c = self.counts()
        total = self.n_jobs or max(c["done"], 1)
        head = Table.grid(padding=(0, 1))
        head.add_row(Text(self.name, style="bold"),
                     ProgressBar(total=total, completed=c["done"], width=30),
                     Text(f"{c['done']}/{self.n_jobs or '?'} done"),
                     Text(f"ok {c['ok']}", style="green"),
                     Text(f"failed {c['failed']}", style="red" if c["failed"] else ""),
                     Text(f"running {c['running']}", style="cyan"),
                     Text(f"{_fmt_s(time.time() - self.started)} elapsed, "
                          f"ETA {_fmt_s(self.eta())}"))
        rows = [head]
        now = time.time()
        for r in read_running(self.sweep_dir):
            rows.append(Text(f"  {r.get('label', r.get('job'))}: {r.get('stage', '...')} "
                             f"({_fmt_s(now - r.get('started', now))})", style="dim"))
        return Group(*rows)

    def _new_lines(self) -> list[str]:
        done = self.finished()
        lines = []
        for i, e in enumerate(done[self._printed:], self._printed + 1):
            lines.append(finished_line(e, self.n_jobs, i))
            if e["status"] == "failed" and e.get("error"):
                lines.append(f"  reason: {e['error']}")
        self._printed = len(done)
        for r in read_running(self.sweep_dir):
            for note in r.get("notes") or []:
                if note not in self._notes_seen:
                    self._notes_seen.add(note)
                    lines.append(f"  {r.get('label')}: {note}")
        return lines

    def _loop(self):
        from rich.live import Live

        console = _stderr_console()
        with Live(self._renderable(), console=console, refresh_per_second=4,
                  transient=True, redirect_stdout=False, redirect_stderr=False) as live:
            self._live = live
            while not self._stop.wait(0.25):
                for line in self._new_lines():
                    live.console.print(line, markup=False, highlight=False)
                live.update(self._renderable())
            for line in self._new_lines():
                live.console.print(line, markup=False, highlight=False)

    def start(self) -> "SweepMonitor":
        if self.live:
            import logging

            os.environ[LIVE_ENV] = "1"
            # Hydra's per-job "#k : overrides" lines would break the live display (it shows them)
            self._levels = {}
            for name in ("hydra", "hydra_plugins"):
                logger = logging.getLogger(name)
                self._levels[name] = logger.level
                logger.setLevel(logging.WARNING)
            self._thread = threading.Thread(target=self._loop, name="lfdbench-progress",
                                            daemon=True)
            self._thread.start()
        return self

    def stop(self):
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5)
            self._thread = None
        os.environ.pop(LIVE_ENV, None)
        import logging

        for name, level in getattr(self, "_levels", {}).items():
            logging.getLogger(name).setLevel(level)
        self._levels = {}

    def summary(self, tables: Path | None = None) -> str:
        c = self.counts()
        parts = [f"ok {c['ok']}", f"failed {c['failed']}"]
        if c["skipped"]:
            parts.append(f"skipped {c['skipped']}")
        if c["reused"]:
            parts.append(f"{c['reused']} kept from earlier runs")
        line = (f"sweep {self.name}: {c['done']} of {self.n_jobs or c['done']} jobs finished "
                f"({', '.join(parts)}) in {_fmt_s(time.time() - self.started)} wall")
        if tables is not None:
            line += f"; tables in {tables}/ (index.html, runs.csv)"
        return line


#: the monitor of the sweep this process started (one at a time)
current: SweepMonitor | None = None
