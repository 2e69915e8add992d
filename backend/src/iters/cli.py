"""The ``iters`` command. Subcommands live next to what they drive and register themselves here."""
from __future__ import annotations

import argparse
import importlib
import sys

# module -> it defines ``register(subparsers)``; imported lazily so ``iters --help`` stays fast.
SUBCOMMAND_MODULES = (
    "iters.core.reproduce",  # iters reproduce ...   (headless ITERS with simulated users, plots)
    "iters.core.reproduce_report",  # iters reproduce-report (docs/reproduction.md from the results files)
    "iters.core.run_archive",  # iters run-archive pack|unpack (carry a stopped run to another machine)
    "iters.client.simulate",  # iters simulate --run ID (scripted feedback over REST)
    "iters.serve",  # iters serve / iters migrate
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="iters", description="ITERS Studio command line")
    sub = parser.add_subparsers(dest="command", required=True)
    for name in SUBCOMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:  # a part not installed (e.g. no torch in the API image)
            if exc.name and name.startswith(exc.name):
                continue
            raise
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    from iters.core.envs.plugins import PluginError
    from iters.core.envs.registry import load_plugins

    try:  # every subcommand sees the same environments as the API and the worker
        load_plugins()
    except PluginError as exc:
        print(f"iters: {exc}", file=sys.stderr)
        return 2
    args = build_parser().parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
