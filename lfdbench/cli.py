"""The ``lfdbench`` command.

``lfdbench [hydra overrides]`` runs a job (``-m`` for a sweep); the
sub-commands ``list``, ``check-method NAME``, ``check-task NAME``, ``report DIR``,
``index DIR``, ``cite DIR`` and ``publish OUTPUT_DIR results/NAME`` do the rest;
``lfdbench help`` (or ``--help``) lists them with the config groups, ``--hydra-help`` is
Hydra's own help. The same runner is behind the Python API (:mod:`lfdbench.api`).

Exit codes: 0 success; 1 a run failed or an unexpected error; 2 bad
configuration or usage; 3 invalid demonstrations; 4 a plugin breaks the
contract; 5 a fit failed; 6 outputs cannot be written.
"""

from __future__ import annotations

import argparse
import errno
import os
import sys

from .errors import ConfigError, LfdBenchError

SUBCOMMANDS = ("list", "check-method", "check-task", "report", "index", "cite", "publish")
#: exit code of a command stopped by Ctrl-C (128 + SIGINT)
INTERRUPTED = 130
#: OSErrors that mean "the outputs cannot be written here" (exit code 6)
OUTPUT_ERRNOS = (errno.ENOTDIR, errno.EEXIST, errno.EACCES, errno.EPERM, errno.EROFS, errno.ENOSPC,
                 errno.EDQUOT, errno.EISDIR, errno.ENOENT)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in ("help", "-h", "--help"):
        try:
            print(help_text(), flush=True)
        except BrokenPipeError:  # lfdbench help | head
            sys.stdout = open(os.devnull, "w")
        return 0
    if argv and argv[0] in SUBCOMMANDS:
        try:
            return _subcommand(argv)
        except LfdBenchError as exc:
            print(f"lfdbench: error: {exc}", file=sys.stderr)
            return exc.exit_code
    return _run_hydra(argv)


def _run_hydra(argv: list[str]) -> int:
    from . import registry

    extra = [f"pkg://{p}" for p in registry.config_packages() if p != "lfdbench.conf"]
    if extra and not any(a.startswith(("hydra.searchpath=", "+hydra.searchpath=")) for a in argv):
        # third-party plugins' configs (entry-point group lfdbench.configs)
        argv = argv + [f"hydra.searchpath=[{','.join(extra)}]"]
    sys.argv = [sys.argv[0] if sys.argv else "lfdbench"] + argv
    from .app import hydra_app

    # Hydra prints a traceback for any error outside the job function (its own folder and
    # log-file creation, a launcher worker's death) and exits 1; with HYDRA_FULL_ERROR it
    # raises instead, so the errors below get one clear line and their exit code.
    user_full_error = os.environ.get("HYDRA_FULL_ERROR") == "1"
    os.environ["HYDRA_FULL_ERROR"] = "1"
    from . import hydra_callbacks
    from .validate import Abort, InvalidJobsError

    hydra_callbacks.reset_sweep_exit_code()
    try:
        try:
            hydra_app()
        except Abort as abort:  # raised by a callback, through Hydra
            raise abort.error from None
    except KeyboardInterrupt:
        return _interrupted()
    except SystemExit as exc:
        return int(exc.code or 0) if not isinstance(exc.code, str) else 1
    except InvalidJobsError as exc:
        n = f"any of the {exc.n_jobs} jobs" if exc.n_jobs > 1 else "the job"
        if len(exc.problems) == 1:  # one problem, one line
            print(f"lfdbench: error: {exc.problems[0]} (nothing was run or written: checked "
                  f"before starting {n})", file=sys.stderr)
            return exc.exit_code
        for line in exc.problems:
            print(f"lfdbench: error: {line}", file=sys.stderr)
        print(f"lfdbench: nothing was run or written; fix the above and run again "
              f"(checked before starting {n})", file=sys.stderr)
        return exc.exit_code
    except LfdBenchError as exc:
        print(f"lfdbench: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except Exception as exc:
        cause = _lfdbench_cause(exc)  # e.g. a bad name, found while Hydra resolves its folders
        if cause is not None:
            print(f"lfdbench: error: {cause}", file=sys.stderr)
            return cause.exit_code
        if user_full_error:
            raise
        return _report_hydra_error(exc)
    finally:
        if not user_full_error:
            os.environ.pop("HYDRA_FULL_ERROR", None)
    return hydra_callbacks.sweep_exit_code()  # 6 if a job's outputs could not be written, ...


def _lfdbench_cause(exc: BaseException) -> LfdBenchError | None:
    seen = 0
    while exc is not None and seen < 20:
        if isinstance(exc, LfdBenchError):
            return exc
        exc, seen = exc.__cause__ or exc.__context__, seen + 1
    return None


def _interrupted() -> int:
    """One line for Ctrl-C: how far the sweep got, and that running it again resumes."""
    import signal

    from . import progress

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # a second Ctrl-C while we tidy up
    try:
        monitor, progress.current = progress.current, None
        if monitor is not None:
            monitor.stop()
            c = monitor.counts()
            for status in (monitor.sweep_dir / progress.STATUS_DIR).glob("*"):
                progress.clear_status(status)
            try:
                (monitor.sweep_dir / progress.STATUS_DIR).rmdir()
            except OSError:
                pass
            print(f"\ninterrupted: {c['done']} of {monitor.n_jobs or '?'} jobs finished; run the "
                  "same command again to resume", file=sys.stderr, flush=True)
        else:
            print("\ninterrupted: the run was stopped before it finished; run the same "
                  "command again to redo it", file=sys.stderr, flush=True)
    finally:
        signal.signal(signal.SIGINT, signal.SIG_DFL)
    return INTERRUPTED


def help_text() -> str:
    """``lfdbench help``: the sub-commands, the config groups with every plugin, Hydra's help."""
    from . import registry

    methods = list(registry.available("method")) or ["METHOD"]
    m1, m2 = methods[0], methods[-1]
    t1 = next(iter(registry.available("task")), "TASK")
    lines = [
        "usage: lfdbench [OVERRIDE ...]            run one job (Hydra overrides, key=value)",
        "       lfdbench -m [OVERRIDE ...]         run a sweep (comma-separated values, glob(*))",
        "       lfdbench COMMAND [ARGS]",
        "",
        "examples:",
        f"  lfdbench method={m1} task={t1}",
        f"  lfdbench -m method={m1},{m2} seed=0,1 name=my_grid",
        "  lfdbench -m 'method=glob(*)' hydra/launcher=local_parallel",
        "  lfdbench +experiment=NAME                (an overlay in conf/experiment/)",
        "",
        "commands:",
        "  list                          every method and task with its source and version",
        "  check-method NAME [NAME ...]  check a method plugin against the contract",
        "  check-task NAME [NAME ...]    check a task plugin against the contract",
        "  report DIR [--out OUT]        tables and index.html from the run records under DIR",
        "  index DIR                     DIR/README.md and DIR/index.html linking every folder",
        "  cite DIR                      BibTeX of everything the run records under DIR used",
        "  publish OUTPUT_DIR results/NAME  copy a finished sweep into results/ and report it",
        "  help                          this text",
        "",
        "config groups (choose with method=NAME, task=NAME; set parameters with method.KEY=VALUE):",
    ]
    for kind in ("method", "task"):
        lines.append(f"  {kind}:")
        for name, info in registry.available(kind).items():
            try:
                cls = info.load()
                doc = (cls.__doc__ or "").strip().splitlines()[0] if cls.__doc__ else ""
            except LfdBenchError as exc:
                doc = f"({_load_problem(exc)})"
            where = "" if info.source == "built-in" else f" [{info.source}]"
            lines.append(f"    {name:<12} {doc}{where}")
    lines += [
        "  experiment (+experiment=NAME): overlays in conf/experiment/ and plugin packages",
        "  hydra/launcher: local_parallel (joblib, 2 workers), slurm, submitit_local_exec",
        "",
        "settings: seed, integrator.*, name, output_root, force, retry_failed, timeout_s, figures,",
        "  save_rollouts, progress (see conf/config.yaml; a job's parameters: lfdbench list,",
        "  or lfdbench method=NAME --cfg job)",
        "",
        "Hydra's own help (its flags, --cfg, --info, shell completion): lfdbench --hydra-help",
        "Python API: import lfdbench.api (run, sweep, load_run, records, report); see README.md",
        "exit codes: 0 ok; 1 a run failed; 2 bad configuration; 3 invalid demonstrations;",
        "  4 a plugin breaks the contract; 5 a fit failed; 6 outputs cannot be written; 130 Ctrl-C",
    ]
    return "\n".join(lines)


def _load_problem(exc: Exception) -> str:
    """Why a listed plugin cannot be loaded, in one line: a missing optional extra says
    ``unavailable: ...`` with its install command, anything else ``cannot be loaded: ...``."""
    message = str(exc).splitlines()[0]
    if "unavailable: " in message:
        return message[message.index("unavailable: "):]
    return f"cannot be loaded: {message}"


def _report_hydra_error(exc: Exception) -> int:
    """One line for an error Hydra or a launcher raised; re-raise anything unexpected."""
    from hydra.errors import CompactHydraException

    from .records import output_error

    if isinstance(exc, CompactHydraException) and "Could not override" in str(exc):
        # a misspelled key on the command line: one line with a hint, a usage error
        from .validate import _composition_problem

        print(f"lfdbench: error: {_composition_problem(exc, [], {})}", file=sys.stderr)
        return 2
    if isinstance(exc, CompactHydraException):  # composition errors, as Hydra prints them
        import re

        from . import registry

        print(str(exc), file=sys.stderr)
        m = re.search(r"Could not find '(method|task)/([^']+)'", str(exc))
        if m:
            hint = registry.did_you_mean(m.group(2), registry.available(m.group(1)))
            if hint:
                print(f"lfdbench: {hint[2:]}", file=sys.stderr)
        if exc.__cause__ is not None:
            print(str(exc.__cause__), file=sys.stderr)
        return 1
    if isinstance(exc, OSError) and exc.errno in OUTPUT_ERRNOS:
        err = output_error(exc.filename or "the output folder", exc)
        print(f"lfdbench: error: {err}", file=sys.stderr)
        return err.exit_code
    if type(exc).__name__ == "TerminatedWorkerError":  # joblib/loky: a worker was killed
        codes = [ln.strip() for ln in str(exc).splitlines() if "exit codes" in ln]
        print("lfdbench: error: a worker process of the parallel launcher died"
              + (f" ({codes[0].rstrip('.')})" if codes else "") + "; the sweep stopped. Finished "
              "jobs are kept: run the same command again to do the missing ones.", file=sys.stderr)
        return 1
    raise exc


def _subcommand(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="lfdbench", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    sub.add_parser("list", help="every registered method and task, with its source and version")
    p = sub.add_parser("check-method", help="check a method plugin against the contract")
    p.add_argument("names", nargs="+", metavar="NAME")
    p = sub.add_parser("check-task", help="check a task plugin against the contract")
    p.add_argument("names", nargs="+", metavar="NAME")
    p = sub.add_parser("report", help="tables from the run records under DIR")
    p.add_argument("dir")
    p.add_argument("--out", default=None, help="output folder (default: DIR)")
    p.add_argument("--plot", default="", metavar="METRICS",
                   help="comma-separated metrics to draw per variant in a family summary, "
                        "besides those the task draws (e.g. SweptErrorArea)")
    p = sub.add_parser("index", help="write DIR/README.md and DIR/index.html linking every "
                                     "experiment's pages")
    p.add_argument("dir")
    p = sub.add_parser("cite", help="BibTeX of everything the run records under DIR used")
    p.add_argument("dir")
    p = sub.add_parser("publish", help="copy the finished runs of OUTPUT_DIR into results/NAME, "
                                       "then report it and rewrite the index")
    p.add_argument("source", metavar="OUTPUT_DIR")
    p.add_argument("dest", metavar="results/NAME")
    p.add_argument("--replace", action="store_true",
                   help="remove run folders in the destination that OUTPUT_DIR does not have")
    args = parser.parse_args(argv)

    if args.command == "publish":
        from pathlib import Path

        from .publish import publish

        for line in publish(Path(args.source), Path(args.dest), replace=args.replace):
            print(line)
        return 0

    if args.command == "list":
        return _list()
    if args.command in ("check-method", "check-task"):
        from .checks import check_method, check_task, format_checks

        kind = args.command.split("-")[1]
        check = check_method if kind == "method" else check_task
        failed = 0
        for name in args.names:
            results = check(name)
            print(format_checks(name, results, kind))
            failed += sum(not r.passed for r in results)
        return 4 if failed else 0
    if args.command == "report":
        from pathlib import Path

        from .report import write_report

        folder = Path(args.dir)
        if not folder.is_dir():
            raise ConfigError(f"no such folder: {folder}")
        if not any(folder.rglob("run.json")):
            raise ConfigError(f"no run records (run.json) under {folder}; nothing to report")
        plot = tuple(m.strip() for m in args.plot.split(",") if m.strip())
        for path in write_report(folder, out_dir=Path(args.out) if args.out else None,
                                 plot=plot):
            print(f"wrote {path}")
        return 0
    if args.command == "index":
        from pathlib import Path

        from .report import write_index

        folder = Path(args.dir)
        if not folder.is_dir():
            raise ConfigError(f"no such folder: {folder}")
        readme = write_index(folder)
        print(f"wrote {readme}")
        print(f"wrote {folder / 'index.html'}")
        return 0
    if args.command == "cite":
        from pathlib import Path

        from .citations import cite_folder

        if not Path(args.dir).is_dir():
            raise ConfigError(f"no such folder: {args.dir}")
        print(cite_folder(Path(args.dir)), end="")
        return 0
    return 2


def _list() -> int:
    """Every plugin with its source, version and reference (a task also its data's licence);
    one that cannot be imported says why."""
    from . import registry
    from .citations import short_reference

    rows, licences = [], {}
    for kind in ("method", "task"):
        for name, info in registry.available(kind).items():
            try:
                cls = info.load()
                version = str(cls.version)
                doc = (cls.__doc__ or "").strip().splitlines()[0] if cls.__doc__ else ""
                ref = short_reference(cls) or "none declared"
                if kind == "task":
                    licences[name] = getattr(cls, "data_licence", "") or "not stated"
            except LfdBenchError as exc:
                version, doc, ref = "?", _load_problem(exc), "?"
            rows.append((kind, name, version, info.source, ref, doc))
    widths = [max(len(r[i]) for r in rows + [("kind", "name", "version", "source", "reference", "")])
              for i in range(5)]
    head = ("kind", "name", "version", "source", "reference", "description")
    for r in [head] + rows:
        print("  ".join(str(c).ljust(w) for c, w in zip(r[:5], widths)) + "  " + r[5])
        if r[0] == "task" and r[1] in licences:
            print(" " * 4 + f"data licence: {licences[r[1]]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
