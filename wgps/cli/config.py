"""Print the configuration reference: every key, its type and range, its default and meaning.

    wgps config [--markdown]

Read from the config dataclasses (their field docstrings), so it is always the code's. Every key can be
set in a TOML config file (``[section]`` tables) or on the command line of the commands that take a
config (``--section.key VALUE``). ``--markdown`` prints the same as Markdown, one table per section:
what ``docs/config.md`` holds (``wgps config --markdown > docs/config.md``).
"""

from __future__ import annotations

from wgps.config import config_help, config_markdown

USES_WARP = False


def add_arguments(p) -> None:
    p.add_argument("--markdown", action="store_true", help="print the reference as Markdown (docs/config.md)")


def run(args) -> int:
    print(config_markdown() if args.markdown else config_help(), end="" if args.markdown else "\n")
    return 0
