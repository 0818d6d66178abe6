"""The ``lfdbench`` command.

``lfdbench [hydra overrides]`` runs a job (``-m`` for a sweep); the
sub-commands ``list``, ``check-method NAME``, ``check-task NAME``, ``report DIR``,
``index DIR`` and ``cite DIR`` do the rest.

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

SUBCOMMANDS = ("list", "check-method", "check-task", "report", "index", "cite")
#: OSErrors that mean "the outputs cannot be written here" (exit code 6)
OUTPUT_ERRNOS = (errno.ENOTDIR, errno.EEXIST, errno.EACCES, errno.EPERM, errno.EROFS, errno.ENOSPC,
                 errno.EDQUOT, errno.EISDIR, errno.ENOENT)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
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

    hydra_callbacks.reset_sweep_exit_code()
    try:
        hydra_app()
    except SystemExit as exc:
        return int(exc.code or 0) if not isinstance(exc.code, str) else 1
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


def _report_hydra_error(exc: Exception) -> int:
    """One line for an error Hydra or a launcher raised; re-raise anything unexpected."""
    from hydra.errors import CompactHydraException

    from .records import output_error

    if isinstance(exc, CompactHydraException):  # composition errors, as Hydra prints them
        print(str(exc), file=sys.stderr)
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
    p = sub.add_parser("index", help="write DIR/README.md linking every experiment's pages")
    p.add_argument("dir")
    p = sub.add_parser("cite", help="BibTeX of everything the run records under DIR used")
    p.add_argument("dir")
    args = parser.parse_args(argv)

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
        for path in write_report(folder, out_dir=Path(args.out) if args.out else None):
            print(f"wrote {path}")
        return 0
    if args.command == "index":
        from pathlib import Path

        from .report import write_index

        print(f"wrote {write_index(Path(args.dir))}")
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
                version, doc, ref = "?", f"cannot be loaded: {exc}", "?"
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
