"""The `fpgait` console script of the wheel: the Rust CLI's own code path, in process,
plus the Python-only subcommands (`report`, `whiteness`)."""

import sys

from ._core import run_cli

PYTHON_COMMANDS = ("report", "whiteness")


def main() -> int:
    args = sys.argv[1:]
    if args and args[0] == "report":
        from .report import main as report_main

        return report_main(args[1:])
    if args and args[0] == "whiteness":
        from .whiteness import main as whiteness_main

        return whiteness_main(args[1:])
    return run_cli(["fpgait", *args])


if __name__ == "__main__":
    sys.exit(main())
