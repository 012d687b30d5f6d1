"""The documentation against the code: the README and docs/ name only subcommands and options
the parsers have, their relative links lead somewhere, the README stays short, and the
command-line reference (docs/cli.md) is what docs/gen_cli.py prints from the parsers now."""

from __future__ import annotations

import argparse
import importlib.util
import re
from dataclasses import dataclass
from functools import cache
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"
PAGES = [ROOT / "README.md", *sorted(DOCS.glob("*.md"))]
README_MAX_LINES = 250

FENCE = re.compile(r"^[ \t]*(```|~~~)[^\n]*\n(.*?)^[ \t]*\1[ \t]*$", re.M | re.S)
INLINE = re.compile(r"(`+)(.+?)(?<!`)\1(?!`)", re.S)
#: ``damper-gateway`` (or ``python -m gateway``) where a command starts: at the start of a
#: line or code span, after ``$``, ``(`` or a shell separator; not ``journalctl -u
#: damper-gateway``, ``/opt/damper-gateway/bin/…`` or ``damper-gateway-….mcap``
COMMAND = re.compile(r"(?:^|[(;&|$])\s*(?:damper-gateway|python3? -m gateway)[ \t]+(?=(\S.*))")
#: where a command's words end: a pipe (not a table's escaped ``\|``), ``&&``, ``;``, ``#``
END = re.compile(r"(?<!\\)\||&&|;|\s#")
#: ``--long`` and ``-s`` options, on their own (not inside a path, a range or ``-qq``)
OPTION = re.compile(r"(?<![^\s\[(/|])(--[A-Za-z][\w-]*|-[A-Za-z](?![\w-]))")
LINK = re.compile(r"(?<!!)\[[^\]]*\]\(([^)\s]+)\)")
HEADING = re.compile(r"^(#{1,6})\s+(.*?)\s*#*\s*$", re.M)


def _load_generator():
    spec = importlib.util.spec_from_file_location("gen_cli", DOCS / "gen_cli.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@cache
def generator():
    return _load_generator()


@cache
def parsers() -> tuple[argparse.ArgumentParser, dict[str, argparse.ArgumentParser]]:
    """The real command line, built in this process (every subcommand's module imported)."""
    gen = generator()
    parser = gen.build_parser()
    return parser, gen.subparsers(parser)


@dataclass(frozen=True)
class Page:
    path: Path
    code: tuple[str, ...]  # lines of fenced and indented code blocks
    prose: str  # the rest, code blocks left out


def split(path: Path) -> Page:
    """A Markdown page's code-block lines apart from its prose."""
    code: list[str] = []

    def fenced(m: re.Match) -> str:
        code.extend(m.group(2).splitlines())
        return "\n"

    text = FENCE.sub(fenced, path.read_text(encoding="utf-8"))
    prose: list[str] = []
    blank, in_block = True, False
    for line in text.split("\n"):
        if not line.strip():
            blank = True
            prose.append(line)
            continue
        # an indented code block: four spaces after a blank line, up to the next text line
        in_block = line.startswith("    ") and (in_block or blank)
        (code if in_block else prose).append(line)
        blank = False
    return Page(path, tuple(code), "\n".join(prose))


@cache
def pages() -> tuple[Page, ...]:
    return tuple(split(p) for p in PAGES)


def spans(prose: str) -> list[str]:
    """The inline code spans of the prose, one line each (a span may wrap)."""
    out = []
    for paragraph in re.split(r"\n[ \t]*\n", prose):
        out += [" ".join(m.group(2).split()) for m in INLINE.finditer(paragraph)]
    return out


def commands(page: Page) -> list[tuple[str, str]]:
    """(subcommand or '', the words after it) of each command line the page names.

    ``damper-gateway SUB …`` in code blocks and code spans, and code spans that start with
    a subcommand and name an option (``design --adapt``)."""
    _, subs = parsers()
    found = []
    for text in [*page.code, *spans(page.prose)]:
        text = text.strip()
        for m in COMMAND.finditer(text):
            words = END.split(m.group(1), maxsplit=1)[0].split()
            if words[0].startswith("-"):
                found.append(("", " ".join(words)))
            else:  # "(damper-gateway emulate, …)": the word without its punctuation
                found.append((words[0].rstrip(",.:;)"), " ".join(words[1:])))
        first = text.split(maxsplit=1)
        if first and first[0] in subs and len(first) > 1 and OPTION.search(first[1]):
            found.append((first[0], END.split(first[1], maxsplit=1)[0]))
    return found


def _options(parser: argparse.ArgumentParser) -> set[str]:
    return set(parser._option_string_actions)


def test_the_scan_finds_commands_and_options():
    page = Page(
        Path("example.md"),
        code=("$ damper-gateway simulate sine -o - | damper-gateway estimate - -o x.csv  # a",),
        prose="`journalctl -u damper-gateway -f`, `design --adapt`, `python -m gateway\nrun -i x`",
    )
    assert commands(page) == [
        ("simulate", "sine -o -"),
        ("estimate", "- -o x.csv"),
        ("design", "--adapt"),
        ("run", "-i x"),
    ]
    assert OPTION.findall("-o OUT.csv\\|- [--no-truth] -qq --a-b=1 -i/-c") == [
        "-o",
        "--no-truth",
        "--a-b",
        "-i",
        "-c",
    ]


def test_readme_is_short():
    lines = (ROOT / "README.md").read_text(encoding="utf-8").count("\n")
    assert lines <= README_MAX_LINES, f"README.md has {lines} lines (at most {README_MAX_LINES})"


def test_cli_reference_is_current():
    written = (DOCS / "cli.md").read_text(encoding="utf-8")
    assert written == generator().reference(), (
        "docs/cli.md is not what the parsers give now: python docs/gen_cli.py > docs/cli.md"
    )


def test_commands_and_options_exist():
    parser, subs = parsers()
    seen, wrong = 0, []
    for page in pages():
        where = page.path.relative_to(ROOT)
        for sub, rest in commands(page):
            seen += 1
            if sub and sub not in subs:
                wrong.append(f"{where}: damper-gateway {sub}: no such subcommand")
                continue
            real = _options(subs[sub] if sub else parser)
            for option in OPTION.findall(rest):
                if option not in real:
                    name = f"damper-gateway {sub}".strip()
                    wrong.append(f"{where}: {name} {rest!r}: {name} has no option {option}")
    assert not wrong, "\n".join(wrong)
    assert seen > 50  # the scan finds the command lines at all


def test_every_subcommand_is_documented():
    _, subs = parsers()
    named = {sub for page in pages() if page.path.name != "cli.md" for sub, _ in commands(page)}
    assert set(subs) <= named, f"not in README.md or docs/: {sorted(set(subs) - named)}"


def slug(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation dropped, spaces as hyphens."""
    text = re.sub(r"[^\w\- ]", "", heading.replace("`", "").lower())
    return text.replace(" ", "-")


@cache
def anchors(path: Path) -> frozenset[str]:
    seen: dict[str, int] = {}
    out = set()
    for m in HEADING.finditer(split(path).prose):
        base = slug(m.group(2))
        n = seen.get(base, 0)
        seen[base] = n + 1
        out.add(base if n == 0 else f"{base}-{n}")
    return frozenset(out)


def links(page: Page) -> list[str]:
    prose = INLINE.sub("", page.prose)  # a link's syntax in a code span is not a link
    return [m.group(1) for m in LINK.finditer(prose)]


@pytest.mark.parametrize("path", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_relative_links_lead_somewhere(path: Path):
    page = next(p for p in pages() if p.path == path)
    wrong = []
    for target in links(page):
        if re.match(r"[a-z][a-z0-9+.-]*:", target):  # https:, mailto:
            continue
        file, _, anchor = target.partition("#")
        dest = (path.parent / file).resolve() if file else path
        if not dest.exists():
            wrong.append(f"{target}: no such file")
        elif anchor and dest.suffix == ".md" and anchor not in anchors(dest):
            wrong.append(f"{target}: no heading #{anchor} in {dest.relative_to(ROOT)}")
    assert not wrong, f"{path.relative_to(ROOT)}:\n" + "\n".join(wrong)
