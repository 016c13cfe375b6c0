"""What a pip user without the optional extras sees, and the command tree of the wheel:
a missing extra is one line naming the extra (no traceback), and `fpgait --help` lists
every subcommand, the Python ones included."""

import subprocess
import sys

import pytest

# Run the wheel's console script with some modules made unimportable (as after a plain
# `pip install .`, which does not install the extras).
HIDE = """
import sys
for name in {hidden!r}:
    sys.modules[name] = None
from fpgait.cli import main
sys.argv = ["fpgait", *{argv!r}]
sys.exit(main())
"""


def run(argv, hidden=()):
    code = HIDE.format(hidden=list(hidden), argv=list(argv))
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize(
    "argv, hidden, extra",
    [
        (["report", "some_dir"], ["matplotlib"], "report"),
        (["telemetry", "check", "x.csv"], ["scipy"], "identify"),
        (["train", "x.toml", "--out", "o"], ["torch"], "identify"),
    ],
)
def test_missing_extra_is_one_line_naming_the_extra(argv, hidden, extra):
    r = run(argv, hidden)
    assert r.returncode == 1
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert f"pip install 'fpgait[{extra}]'" in lines[0]
    assert f"fpgait {argv[0]}" in lines[0]
    assert "Traceback" not in r.stderr


def test_library_import_of_a_missing_extra_raises_missing_extra_error():
    code = (
        "import sys; sys.modules['torch'] = None\n"
        "import fpgait\n"
        "try:\n"
        "    import fpgait.identify.neural_sde\n"
        "except fpgait.MissingExtraError as e:\n"
        "    assert isinstance(e, ImportError) and isinstance(e, fpgait.FpError)\n"
        "    print(e)\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == (
        "fpgait.identify.neural_sde needs torch, which is not installed: pip install 'fpgait[identify]'"
    )


def test_help_lists_every_subcommand():
    r = run(["--help"])
    assert r.returncode == 0
    for name in (
        "check",
        "solve",
        "converge",
        "mc",
        "spectrum",
        "report",
        "whiteness",
        "telemetry",
        "train",
        "identify",
    ):
        assert f"\n  {name} " in r.stdout, name
