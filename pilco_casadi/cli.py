"""The ``pilco-casadi`` command.

Each subcommand lives in a function ``_add_<name>(subparsers)`` that defines its arguments and sets
``func`` (a callable ``(argparse.Namespace) -> int``) as its default; :data:`SUBCOMMANDS` lists them
in the order they appear in ``--help``. Adding a subcommand means writing one such function and
appending it there.

Subcommands
-----------
``build-fmus [--force] [NAME ...]``
    Build the plant FMUs (all registered models when no name is given) into
    :func:`pilco_casadi.fmu_build.fmu_dir` and print what was built, with times.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable, Sequence

__all__ = ["build_parser", "main", "SUBCOMMANDS"]


def _cmd_build_fmus(args: argparse.Namespace) -> int:
    from pilco_casadi.fmu_build import build_fmu, fmu_dir, fmu_is_current
    from pilco_casadi.models import MODELS

    names = list(args.names) or list(MODELS)
    unknown = [n for n in names if n not in MODELS]
    if unknown:
        print(f"unknown model(s): {', '.join(unknown)}; known: {', '.join(MODELS)}", file=sys.stderr)
        return 2
    folder = fmu_dir()
    print(f"FMU folder: {folder}")
    total = time.perf_counter()
    for name in names:
        model = MODELS[name]()
        path = folder / f"{name}.fmu"
        if not args.force and fmu_is_current(path, model):
            print(f"  {name:16s} up to date          {path}")
            continue
        start = time.perf_counter()
        build_fmu(model, path, force=True)
        print(f"  {name:16s} built in {time.perf_counter() - start:6.2f} s  {path}")
    print(f"done in {time.perf_counter() - total:.2f} s")
    return 0


def _add_build_fmus(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "build-fmus",
        help="export the plant models as FMI 3.0 model-exchange FMUs",
        description="Build fmus/<name>.fmu for the given models (all when none is given). "
        "Up-to-date FMUs (same build hash) are kept unless --force is given.",
    )
    p.add_argument("names", nargs="*", metavar="NAME", help="model names (default: all registered models)")
    p.add_argument("--force", action="store_true", help="rebuild even when the FMU is up to date")
    p.set_defaults(func=_cmd_build_fmus)


#: Functions adding one subcommand each to the parser, in the order of ``--help``.
SUBCOMMANDS: list[Callable[[argparse._SubParsersAction], None]] = [_add_build_fmus]


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``pilco-casadi`` with every subcommand of :data:`SUBCOMMANDS`.

    Returns
    -------
    argparse.ArgumentParser
    """
    from pilco_casadi import __version__

    parser = argparse.ArgumentParser(prog="pilco-casadi", description="PILCO policy search with CasADi and FMU plants.")
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for add in SUBCOMMANDS:
        add(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``pilco-casadi`` with ``argv`` (default: ``sys.argv[1:]``) and return the exit status.

    Parameters
    ----------
    argv : sequence of str, optional
        Command-line arguments without the program name.

    Returns
    -------
    int
        0 on success, 2 on a usage error.
    """
    parser = build_parser()
    args = parser.parse_args(None if argv is None else list(argv))
    if getattr(args, "func", None) is None:
        parser.print_help()
        return 2
    return int(args.func(args))


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
