"""The `fpgait` console script of the wheel: the Rust CLI's own code path, in process,
plus the Python-only subcommands (`report`, `whiteness`, `telemetry synth`, `train`,
`identify`)."""

import sys

from ._core import run_cli

PYTHON_COMMANDS = ("report", "whiteness", "telemetry", "train", "identify")


def main() -> int:
    args = sys.argv[1:]
    if args and args[0] == "report":
        from .report import main as report_main

        return report_main(args[1:])
    if args and args[0] == "whiteness":
        from .whiteness import main as whiteness_main

        return whiteness_main(args[1:])
    if args and args[0] in ("telemetry", "train", "identify"):
        from .identify_cli import main as identify_main

        return identify_main(args)
    return run_cli(["fpgait", *args])


if __name__ == "__main__":
    sys.exit(main())
