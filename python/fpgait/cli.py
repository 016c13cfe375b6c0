"""The `fpgait` console script of the wheel: the Rust CLI's own code path, in process,
plus the Python-only subcommands (`report`, `whiteness`, `telemetry`, `train`,
`identify`, `sweep`), which the Rust command tree lists in `fpgait --help` too."""

import sys

from ._core import run_cli
from ._extras import require_extra
from .exceptions import MissingExtraError

#: The subcommands implemented in Python, and the extra each needs.
PYTHON_COMMANDS = {
    "report": "report",
    "whiteness": None,
    "telemetry": "identify",
    "train": "identify",
    "identify": "identify",
    "sweep": "sweep",
}


def _python_command(args: list[str]) -> int:
    name = args[0]
    extra = PYTHON_COMMANDS[name]
    if extra is not None:
        require_extra(extra, f"fpgait {name}")
    if name == "report":
        from .report import main as report_main

        return report_main(args[1:])
    if name == "sweep":
        from .sweep import main as sweep_main

        return sweep_main(args[1:])
    if name == "whiteness":
        from .identify.whiteness import main as whiteness_main

        return whiteness_main(args[1:])
    from .identify.cli import main as identify_main

    return identify_main(args)


def main() -> int:
    args = sys.argv[1:]
    if args and args[0] in PYTHON_COMMANDS:
        try:
            return _python_command(args)
        except MissingExtraError as e:
            print(f"error: {e}", file=sys.stderr)
            return 1
    return run_cli(["fpgait", *args])


if __name__ == "__main__":
    sys.exit(main())
