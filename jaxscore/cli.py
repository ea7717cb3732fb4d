"""``jaxscore`` command line: ``score | sweep | optimize | refine``.

Each subcommand lives in its own module ``jaxscore/_cli_<name>.py`` exposing
``add_parser(subparsers)`` (which sets ``func`` on its parser) so the pieces stay
independent. Errors are one line on stderr and a non-zero exit, never a traceback.
Run as a program, it keeps compiled programs on disk between runs
(:mod:`jaxscore._compilation_cache`; ``JAXSCORE_CACHE_DIR=off`` turns that off).
"""

from __future__ import annotations

import argparse
import importlib
import sys

SUBCOMMANDS = ("score", "sweep", "optimize", "refine")


class CliError(Exception):
    """A user-facing error: printed as one line, exit status 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, no usage dump
        raise CliError(f"{self.prog}: {message}")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="jaxscore", description=__doc__.splitlines()[0])
    subparsers = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for name in SUBCOMMANDS:
        try:
            module = importlib.import_module(f"jaxscore._cli_{name}")
        except ModuleNotFoundError as error:
            if error.name != f"jaxscore._cli_{name}":
                raise
            continue
        module.add_parser(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    as_program = argv is None
    argv = list(sys.argv[1:] if argv is None else argv)
    import jax

    if as_program:  # in-process callers keep JAX's process-wide cache settings their own
        from ._compilation_cache import cache_directory, enable_compilation_cache

        warning = enable_compilation_cache(cache_directory())
        if warning:
            print(warning, file=sys.stderr)

    # float64 is the CLI's default. Set it before any subcommand module is imported,
    # so nothing is created in the wrong precision at import time (subcommands' own
    # --x64/--x32 flags agree); restored afterwards for in-process callers.
    previous_x64 = jax.config.jax_enable_x64
    jax.config.update("jax_enable_x64", not any(arg in ("--x32", "--no-x64") for arg in argv))
    try:
        args = build_parser().parse_args(argv)
        return int(args.func(args) or 0)
    except CliError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    except (ValueError, OSError) as error:
        print(f"error: {error}".splitlines()[0], file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("error: interrupted", file=sys.stderr)
        return 130
    finally:
        jax.config.update("jax_enable_x64", previous_x64)


if __name__ == "__main__":
    sys.exit(main())
