"""The `fpgait` console script of the wheel: the Rust CLI's own code path, in process."""

import sys

from ._core import run_cli


def main() -> int:
    return run_cli(["fpgait", *sys.argv[1:]])


if __name__ == "__main__":
    sys.exit(main())
