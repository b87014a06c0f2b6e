"""MkDocs hook: pages generated from the code, so that nothing is written twice.

* ``<!-- genfilter:cli -->`` becomes the help of every ``genfilter`` subcommand, rendered from
  ``genfilter.cli.build_parser()`` (works for ``genfilter/cli.py`` and for a ``genfilter/cli/``
  package alike: both expose ``build_parser``).
* ``<!-- genfilter:params NAME -->`` becomes the settings table of filter NAME, read from its
  ``Params`` dataclass (``Params.describe()``); settings shared by every learned filter
  (``TrainingParams``) are listed once, by ``<!-- genfilter:params-shared -->``, and a filter's row
  for one of them appears only where it changes the shared default.
* ``docs/notes/code-notes.md`` joins the *Notes* section of the navigation once it exists.

A filter that this build does not have yet (``gf.filters.get_class`` raises) gets a short note
instead of a table, so the site builds while filters are being added.
"""
from __future__ import annotations

import argparse
import dataclasses
import logging
import os
import re

log = logging.getLogger("mkdocs.hooks.genfilter_docs")

_PARAMS = re.compile(r"<!--\s*genfilter:params\s+([\w-]+)\s*-->")
_SHARED = "<!-- genfilter:params-shared -->"
_CLI = "<!-- genfilter:cli -->"


# --------------------------------------------------------------------------- navigation
def on_config(config, **kwargs):
    """Add ``notes/code-notes.md`` to the *Notes* section once the file exists."""
    notes = os.path.join(config["docs_dir"], "notes", "code-notes.md")
    nav = config.get("nav")
    if not (nav and os.path.exists(notes)):
        return config
    for entry in nav:
        if isinstance(entry, dict) and "Notes" in entry and isinstance(entry["Notes"], list):
            listed = [v for item in entry["Notes"] for v in (item.values() if isinstance(item, dict) else [item])]
            if "notes/code-notes.md" not in listed:
                entry["Notes"].append({"Notes from the code": "notes/code-notes.md"})
    return config


# --------------------------------------------------------------------------- CLI reference
def _subparsers(parser: argparse.ArgumentParser):
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            helps = {a.dest: a.help for a in action._choices_actions}
            for name, sub in action.choices.items():
                yield name, sub, helps.get(name) or ""


def _render_parser(parser: argparse.ArgumentParser, path: list[str], level: int, out: list[str]) -> None:
    for name, sub, summary in _subparsers(parser):
        words = path + [name]
        out.append(f"{'#' * level} `{' '.join(words)}`\n")
        if summary:
            out.append(f"{summary[0].upper()}{summary[1:]}.\n")
        out.append("```text\n" + sub.format_help().rstrip() + "\n```\n")
        _render_parser(sub, words, level + 1, out)


def cli_reference() -> str:
    """The help of ``genfilter`` and of each subcommand, as Markdown."""
    from genfilter.cli import build_parser

    old = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = "100"  # argparse wraps to the terminal: make the page the same everywhere
    try:
        parser = build_parser()
        out = ["```text\n" + parser.format_help().rstrip() + "\n```\n"]
        _render_parser(parser, ["genfilter"], 2, out)
    finally:
        if old is None:
            os.environ.pop("COLUMNS", None)
        else:
            os.environ["COLUMNS"] = old
    return "\n".join(out)


# --------------------------------------------------------------------------- settings tables
def _cell(value) -> str:
    text = repr(value) if isinstance(value, str) else str(value)
    return text.replace("|", "\\|")


def _doc(text: str) -> str:
    return " ".join(text.split()).replace("|", "\\|")


def _shared_fields() -> dict:
    try:
        from genfilter.filters.learned import TrainingParams
    except Exception:  # pragma: no cover - a layout without it
        return {}
    return {f.name: f.default for f in dataclasses.fields(TrainingParams)}


def _table(rows) -> str:
    lines = ["| setting | default | allowed | what it does |", "|---|---|---|---|"]
    for name, default, allowed, doc in rows:
        lines.append(f"| `{name}` | `{_cell(default)}` | {_doc(allowed)} | {_doc(doc)} |")
    return "\n".join(lines) + "\n"


def params_table(name: str) -> str:
    """The settings table of filter ``name`` (its own settings, and shared ones it retunes)."""
    import genfilter as gf

    try:
        cls = gf.filters.get_class(name)
    except ValueError:
        return (f"!!! note \"Not in this build yet\"\n    The filter `{name}` is not registered in the "
                f"`genfilter` this site was built from; its settings table appears here once it is.\n")
    shared = _shared_fields()
    rows = []
    for row in cls.Params.describe():
        key, default = row[0], row[1]
        if key in shared and shared[key] == default:
            continue  # a shared setting at the shared default: listed once, on the filters page
        rows.append(row)
    if not rows:
        return "This filter has no settings of its own.\n"
    note = ""
    if shared and issubclass(cls.Params, _training_params()):
        note = ("\nThe shared settings of every learned filter (budgets, `members`, `sizing`, `decorrelate`, "
                "…) are on [the filters page](index.md#settings-shared-by-every-learned-filter); a shared "
                "setting appears above only where this filter changes its default. Settings you do not give "
                "follow the problem's size ([size rule](../../notes/size-rule.md)).\n")
    return _table(rows) + note


def _training_params():
    from genfilter.filters.learned import TrainingParams

    return TrainingParams


def shared_table() -> str:
    """The settings every learned filter shares (``TrainingParams``)."""
    try:
        return _table(_training_params().describe())
    except Exception:  # pragma: no cover
        return "The shared settings could not be read from this build.\n"


# --------------------------------------------------------------------------- the page hook
def on_page_markdown(markdown: str, page, config, files, **kwargs) -> str:
    """Replace the ``genfilter:`` markers of a page by the tables generated from the code."""
    if _CLI in markdown:
        markdown = markdown.replace(_CLI, cli_reference())
    if _SHARED in markdown:
        markdown = markdown.replace(_SHARED, shared_table())
    if "genfilter:params" in markdown:
        markdown = _PARAMS.sub(lambda m: params_table(m.group(1)), markdown)
    return markdown
