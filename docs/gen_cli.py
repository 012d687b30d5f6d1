"""Print the command-line reference (docs/cli.md) from the real argparse parsers.

    python docs/gen_cli.py > docs/cli.md

Every subcommand and option comes from ``gateway.cli.build_parser``; ``tests/test_docs.py``
checks that docs/cli.md is what this prints, so the reference follows the code.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:  # the parsers of this checkout
    sys.path.insert(0, str(ROOT))

from gateway.cli import build_parser  # noqa: E402

PROG = "damper-gateway"
#: the options every subcommand has (``gateway.cli._add_common``), listed once
COMMON = ("-h", "--debug", "--log-level", "-v", "-q")


def subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    """The subcommands' parsers by name, in the order ``--help`` lists them."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return dict(action.choices)
    raise LookupError("the parser has no subcommands")


def summaries(parser: argparse.ArgumentParser) -> dict[str, str]:
    """Each subcommand's one-line help."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return {a.dest: a.help or "" for a in action._choices_actions}
    return {}


def _one_line(text: str | None) -> str:
    return " ".join((text or "").split())


def _cell(text: str) -> str:
    """Text for a table cell: pipes escaped, and backticks that do not pair up."""
    if text.count("`") % 2:
        text = text.replace("`", "\\`")
    return text.replace("|", "\\|")


def expand_help(action: argparse.Action, prog: str) -> str:
    """The help text as ``--help`` prints it (``%(default)s``, ``%%`` expanded)."""
    if not action.help or action.help is argparse.SUPPRESS:
        return ""
    params = {k: v for k, v in dict(vars(action), prog=prog).items() if v is not argparse.SUPPRESS}
    for name, value in list(params.items()):
        if hasattr(value, "__name__"):
            params[name] = value.__name__
    if params.get("choices") is not None:
        params["choices"] = ", ".join(map(str, params["choices"]))
    return _one_line(action.help % params)


def value_of(action: argparse.Action) -> str:
    """What follows the option: its metavar, as ``--help`` writes it."""
    if action.nargs == 0:
        return ""
    if action.metavar is not None:
        name = str(action.metavar)
    elif action.choices is not None:
        name = "{" + ",".join(map(str, action.choices)) + "}"
    else:
        name = action.dest.upper() if action.option_strings else action.dest
    if action.nargs == "?":
        return f"[{name}]"
    if action.nargs == "*":
        return f"[{name} …]"
    if action.nargs == "+":
        return f"{name} [{name} …]"
    return name


def usage(name: str, parser: argparse.ArgumentParser) -> str:
    """``damper-gateway NAME`` with its positionals and required options, then [options]."""
    words = [PROG, name]
    for action in parser._actions:
        if not action.option_strings:
            words.append(value_of(action))
        elif action.required:
            words.append(f"{action.option_strings[-1]} {value_of(action)}".strip())
    words.append("[options]")
    return " ".join(words)


def _option_row(action: argparse.Action, prog: str) -> str:
    if not action.option_strings:
        return f"| {_cell(f'`{value_of(action)}`')} | {_cell(expand_help(action, prog))} |"
    names = ", ".join(f"`{o}`" for o in action.option_strings) or f"`{value_of(action)}`"
    value = value_of(action) if action.option_strings else ""
    text = expand_help(action, prog)
    if action.required and action.option_strings:
        text = f"(required) {text}".strip()
    if action.choices is not None and action.metavar is not None:
        text = f"{text} (one of: {', '.join(map(str, action.choices))})".strip()
    return f"| {_cell(names)} | {_cell(f'`{value}`' if value else '')} | {_cell(text)} |"


def section(name: str, summary: str, parser: argparse.ArgumentParser) -> list[str]:
    prog = f"{PROG} {name}"
    lines = [f"## {name}", "", f"{summary}." if summary else "", ""]
    lines += [_one_line(parser.description), ""] if parser.description else []
    lines += ["```", usage(name, parser), "```", ""]
    for group in parser._action_groups:
        actions = [
            a
            for a in group._group_actions
            if not (set(a.option_strings) & set(COMMON)) and a.help is not argparse.SUPPRESS
        ]
        if not actions:
            continue
        if any(a.option_strings for a in actions):
            head = ["| option | value | |", "| --- | --- | --- |"]
        else:
            head = ["| argument | |", "| --- | --- |"]
        lines += [f"{group.title}:", "", *head]
        lines += [_option_row(a, prog) for a in actions]
        lines.append("")
    for group in parser._mutually_exclusive_groups:
        names = " and ".join(f"`{a.option_strings[-1]}`" for a in group._group_actions)
        lines += [f"{names}: one or the other.", ""]
    return lines


def reference() -> str:
    """docs/cli.md."""
    parser = build_parser()
    lines = [
        "# Command-line reference",
        "",
        "<!-- generated from the argparse parsers by docs/gen_cli.py: "
        "python docs/gen_cli.py > docs/cli.md -->",
        "",
        f"One console script, `{PROG}` (also `python -m gateway`), with a subcommand. "
        "What the commands are for, their exit statuses and outputs: [commands.md](commands.md).",
        "",
        "| subcommand | |",
        "| --- | --- |",
    ]
    helps = summaries(parser)
    lines += [f"| [`{n}`](#{n}) | {_cell(helps.get(n, ''))} |" for n in subparsers(parser)]
    lines += [
        "",
        f"Options of `{PROG}` and of every subcommand (`--version`: of `{PROG}` alone):",
        "",
    ]
    lines += ["| option | value | |", "| --- | --- | --- |"]
    lines += [
        _option_row(a, PROG)
        for a in parser._actions
        if a.option_strings
        and (set(a.option_strings) & set(COMMON) or "--version" in a.option_strings)
    ]
    lines += ["", _one_line(parser.epilog) + ".", ""]
    for name, sub in subparsers(parser).items():
        lines += section(name, helps.get(name, ""), sub)
    while lines and not lines[-1]:
        lines.pop()
    return "\n".join(line for i, line in enumerate(lines) if line or lines[i - 1]) + "\n"


def main() -> int:
    sys.stdout.write(reference())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
