"""The project's single command-line entry point: ``reranker <subcommand> ...``.

Each concern registers its own subcommands through a ``register(subparsers)``
function in its own module; this file only lists those modules, imported lazily
so that ``reranker --help`` stays fast.
"""

from __future__ import annotations

import argparse
import importlib
import sys

# Modules that define ``register(subparsers: argparse._SubParsersAction) -> None``.
# Each subcommand sets ``func`` (a callable taking the parsed namespace, returning an exit code).
SUBCOMMAND_MODULES = (
    "reranker.commands.demo",
    "reranker.commands.bench",
    "reranker.commands.ablate",
    "reranker.commands.model",
    "reranker.commands.model_ablations",
    "reranker.feasibility.cli",
    "reranker.scorer.cli",
    "reranker.dataset.cli",
    "reranker.lerobot_data.cli",
    "lerobot_policy_reranker.cli",
)


class HelpFormatter(argparse.HelpFormatter):
    """A flag's help ends with its default, unless the text states it already or there is none (a required
    flag, ``None``, an off switch)."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if ("default" in text or action.required or not action.option_strings
                or action.default in (None, False, argparse.SUPPRESS)):
            return text
        return f"{text} (default: %(default)s)"


def build_parser() -> argparse.ArgumentParser:
    """The parser of every subcommand. Each subcommand's one-line ``help`` (the list in ``reranker --help``) is
    also its description (``reranker <subcommand> --help``), and every flag's help ends with its default."""
    parser = argparse.ArgumentParser(prog="reranker", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in SUBCOMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as e:
            if not (e.name and (name == e.name or name.startswith(e.name + "."))):
                raise  # a real missing dependency inside an existing module
            continue
        module.register(sub)
    for choice in sub._choices_actions:  # the (name, help) entries of `reranker --help`
        p = sub.choices[choice.dest]
        p.description = p.description or choice.help
        p.formatter_class = HelpFormatter
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
