"""Write docs/cli.md, the command-line reference, from the Typer app itself (`make docs`)."""

from __future__ import annotations

import sys
from pathlib import Path

import typer

from dockxai.cli import app


def _option_row(parameter) -> str:
    names = ", ".join(f"`{name}`" for name in (*parameter.opts, *parameter.secondary_opts))
    if getattr(parameter, "is_flag", False):
        default = "off" if not parameter.default else "on"
    elif parameter.default is None or callable(parameter.default):
        default = ""
    else:
        default = f"`{parameter.default}`"
    envvar = f" (env `{parameter.envvar}`)" if parameter.envvar else ""
    help_text = (parameter.help or "").replace("|", "\\|") + envvar
    return f"| {names} | {default} | {help_text} |"


def _section(title: str, command, usage: str) -> list[str]:
    lines = [f"## {title}", "", (command.help or "").strip(), "", f"```\n{usage}\n```", ""]
    options = [p for p in command.params
               if p.param_type_name == "option" and p.name != "help" and not getattr(p, "hidden", False)]
    if options:
        lines += ["| option | default | meaning |", "|---|---|---|", *(_option_row(p) for p in options), ""]
    return lines


def reference() -> str:
    """The Markdown text of the reference."""
    group = typer.main.get_command(app)
    lines = ["# dockxai command-line reference", "",
             "Generated from the Typer app by `docs/generate_cli_reference.py` (`make docs`); do not edit by hand.", ""]
    lines += _section("dockxai (global options)", group, "dockxai [GLOBAL OPTIONS] COMMAND [OPTIONS]")
    for name in sorted(group.commands):
        lines += _section(f"dockxai {name}", group.commands[name], f"dockxai [GLOBAL OPTIONS] {name} [OPTIONS]")
    return "\n".join(lines).rstrip() + "\n"


if __name__ == "__main__":
    target = Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).with_name("cli.md")
    target.write_text(reference())
    print(f"wrote {target}")
